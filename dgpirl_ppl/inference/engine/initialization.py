"""Where inference starts on a program made of the blocks: the starts they declare.

:func:`init_to_declared` is an init strategy in NumPyro's sense (an
autoguide's ``init_loc_fn``, NUTS's ``init_strategy``): each site a block made
starts where the block declares (a latent layer's V, B and D: the PCA
coordinates of its inputs, as :class:`~dgpirl_ppl.inference.PaperGuide`
starts), every other site where ``fallback`` says. :func:`fit` and
:func:`~dgpirl_ppl.experiments.run_method` give it to an autoguide that was
left at NumPyro's default strategy, on a model with declared starts.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
from numpyro.infer import init_to_median, init_to_uniform
from numpyro.infer.autoguide import AutoGuide

from ...models.starts import declared_start, mark_of, starts_trace
from ...models.structure import declared_structure

__all__ = ["init_to_declared", "has_declared_starts", "with_declared_starts"]

#: NumPyro's defaults of its autoguides' ``init_loc_fn``.
NUMPYRO_DEFAULTS = (init_to_uniform, init_to_median)


def init_to_declared(site: dict | None = None, fallback: Callable | None = None) -> Any:
    """Initialise each site at the start its block declares, else by ``fallback``.

    Use as any autoguide's ``init_loc_fn`` or as NUTS's ``init_strategy``::

        AutoNormal(model, init_loc_fn=init_to_declared)
        run_nuts(model, ..., init_strategy=init_to_declared(fallback=init_to_median))

    A block computes its start from the values its inputs have in that run,
    which are the starts of the blocks below it when they were initialised the
    same way (a layer on a layer starts at the PCA of the lower layer's start).

    Args:
        site: the site (NumPyro calls the strategy with it); ``None`` returns
            the strategy with ``fallback`` bound.
        fallback: the strategy for sites without a declared start (default
            NumPyro's ``init_to_median``).

    Returns:
        the site's initial value (an array of the site's shape), or, for
        ``site=None``, the strategy itself.
    """
    if site is None:
        return functools.partial(init_to_declared, fallback=fallback)
    if site["type"] == "sample" and not site["is_observed"]:
        start = declared_start(site)
        if start is not None:
            return jnp.asarray(start)
    return (fallback or init_to_median)(site)


def has_declared_starts(model: Callable, args: tuple, kwargs: dict) -> bool:
    """Whether a model's sites declare starts: a deep-GP model it declares, or a
    program whose blocks mark starts (read off one run at its starts)."""
    declared = declared_structure(model, **kwargs)
    if declared is not None:
        return declared.deep_gp
    tr = starts_trace(model, tuple(args), dict(kwargs), values=False)
    return any(mark_of(site).get("start") is not None for site in tr.values())


def with_declared_starts(guide: Any, model: Callable, args: tuple, kwargs: dict) -> Any:
    """``guide``, set to start at the model's declared starts (:func:`init_to_declared`)
    if it is an autoguide not yet initialised and left at NumPyro's default strategy
    (``init_to_uniform`` or ``init_to_median``, the functions themselves: a strategy
    with arguments, e.g. ``init_to_median(num_samples=15)``, is kept)."""
    if not isinstance(guide, AutoGuide) or guide.init_loc_fn not in NUMPYRO_DEFAULTS:
        return guide
    if getattr(guide, "prototype_trace", None) is not None or not has_declared_starts(
        model, args, kwargs
    ):
        return guide
    guide.init_loc_fn = init_to_declared
    return guide
