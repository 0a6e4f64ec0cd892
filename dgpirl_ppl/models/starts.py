"""Where a program's latent sites start, and the one run that computes it.

The blocks (:func:`~dgpirl_ppl.models.latent_layer`,
:func:`~dgpirl_ppl.models.reward_gp`,
:func:`~dgpirl_ppl.models.observe_demonstrations`) mark the sites they make in
the site's ``infer`` dict, under the key :data:`MARK`: the site's role (a
layer's inducing outputs V, its conditional B, its latent D, the reward GP's
inducing outputs, the demonstrations), its layer, and its *declared start* --
where inference should begin (a latent layer: the PCA coordinates of its
inputs). :func:`~dgpirl_ppl.models.structure_of` reads the roles off a trace;
:func:`~dgpirl_ppl.inference.init_to_declared` and
:class:`~dgpirl_ppl.inference.PaperGuide` read the starts.

A block computes its start and its parameters' data-driven defaults (the
inducing inputs, kernel hyperparameters, lambda) from the values its inputs
have when they are created. So that a layer on top of another starts from the
start of the one below (and a reward GP on ``concat(D, X)`` from the start of
D), every parameter of a program is created in one *starts run*
(:func:`starts_run`): the program run once, eagerly and hidden, with every
latent site at its declared start (another site at its prior's median, or
mean). Blocks see that they are in a starts run (:func:`in_starts_run`) and
skip their GP algebra there: the run costs a few small numpy computations.
Every inference scheme of the library creates a program's parameters this
way before it starts (:func:`create_at_starts`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from numpyro.handlers import block, seed, substitute, trace
from numpyro.primitives import Messenger, apply_stack

__all__ = [
    "MARK",
    "mark_of",
    "declared_start",
    "prior_point",
    "in_starts_run",
    "starts_run",
    "starts_trace",
    "Starts",
    "create_at_starts",
]

#: The key of a site's ``infer`` dict under which the blocks describe the site.
MARK = "dgpirl_ppl"

_QUERY = "dgpirl_ppl_starts_run"


def mark_of(site: dict) -> dict:
    """The block's description of a trace site (``{}`` for a site no block made)."""
    infer = site.get("infer") or {}
    return infer.get(MARK) or {}


def declared_start(site: dict) -> Any:
    """The start a block declared for this site (``None`` if none).

    A block declares it as a function of no arguments (computed only when
    asked, from the values the block's inputs have in that run).
    """
    start = mark_of(site).get("start")
    if start is None:
        return None
    return start() if callable(start) else start


def _unwrap(fn):
    while isinstance(fn, (dist.Independent, dist.ExpandedDistribution, dist.MaskedDistribution)):
        fn = fn.base_dist
    return fn


def prior_point(fn: Any) -> jax.Array:
    """A deterministic point of a prior: its median for the (log-)normal
    families, else its mean, broadcast to the site's shape, in a floating dtype
    (``dist.Normal(0, 1)`` keeps integer parameters, and a start is a parameter's
    first value: an integer one could not be differentiated)."""
    base = _unwrap(fn)
    if isinstance(base, dist.LogNormal):
        value = jnp.exp(base.loc)
    elif isinstance(base, (dist.Normal, dist.MultivariateNormal, dist.Cauchy, dist.Laplace)):
        value = base.loc
    elif isinstance(base, (dist.HalfCauchy, dist.HalfNormal)):
        # the medians: scale for the half-Cauchy, 0.674 scale for the half-normal
        factor = 1.0 if isinstance(base, dist.HalfCauchy) else 0.6744897501960817
        value = factor * base.scale
    else:
        value = fn.mean
    value = jnp.asarray(value)
    if not jnp.issubdtype(value.dtype, jnp.inexact):
        value = value.astype(jnp.result_type(float))
    return jnp.broadcast_to(value, fn.shape())


def in_starts_run() -> bool:
    """Whether the program is being run by :func:`starts_run` (blocks skip their
    algebra there and return their declared starts)."""
    msg = {"type": _QUERY, "fn": lambda: False, "args": (), "kwargs": {}, "value": None}
    apply_stack(msg)
    return bool(msg["value"])


class _AtStarts(Messenger):
    """Every latent sample site at its declared start (else :func:`prior_point`);
    with ``values=False`` the blocks still skip their algebra, but no start is
    computed (a trace read for its marks)."""

    def __init__(self, fn=None, values: bool = True):
        self.values = values
        super().__init__(fn)

    def process_message(self, msg):
        if msg["type"] == _QUERY:
            msg["value"] = True
        elif not self.values:
            return
        elif msg["type"] == "sample" and not msg["is_observed"] and msg["value"] is None:
            start = declared_start(msg)
            if start is None and not msg["fn"].support.is_discrete:
                start = prior_point(msg["fn"])
            if start is not None:
                msg["value"] = jnp.asarray(start)


@dataclasses.dataclass(frozen=True)
class Starts:
    """The outcome of :func:`starts_run`.

    Attributes:
        params: ``{name: value}`` every parameter the program created
            (constrained values, as ``numpyro.param`` returns them).
        values: ``{site: value}`` every latent sample site's start.
        frozen: the names of the parameters declared ``frozen=True``.
    """

    params: dict[str, jax.Array]
    values: dict[str, jax.Array]
    frozen: frozenset[str]


def starts_trace(
    model: Callable, args: tuple, kwargs: dict, params: dict | None = None, values: bool = True
) -> dict:
    """The trace of one run of ``model`` at its declared starts (:func:`starts_run`),
    with ``params`` substituted where given (``values=False``: the blocks' sites at
    placeholders, for the marks alone)."""
    program = _AtStarts(model if params is None else substitute(model, data=params), values)
    with jax.ensure_compile_time_eval(), block():
        return trace(seed(program, 0)).get_trace(*args, **kwargs)


def starts_run(model: Callable, *args: Any, **kwargs: Any) -> Starts:
    """Run ``model(*args, **kwargs)`` once at its declared starts; see the module docstring.

    Runs eagerly even inside ``jax.jit`` (``jax.ensure_compile_time_eval``),
    hidden from any handler outside it, so its parameters are concrete arrays
    computed as numpy computes them.

    Args:
        model: the program.
        *args: its positional arguments (features, mdp, demos).
        **kwargs: its keyword options.

    Returns:
        :class:`Starts`: the parameters created, every latent site's start.
    """
    tr = starts_trace(model, args, kwargs)
    params = {n: s["value"] for n, s in tr.items() if s["type"] == "param"}
    values = {
        n: s["value"] for n, s in tr.items() if s["type"] == "sample" and not s["is_observed"]
    }
    frozen = frozenset(
        n for n, s in tr.items() if s["type"] == "param" and s["kwargs"].get("frozen")
    )
    return Starts(params, values, frozen)


class create_at_starts(Messenger):
    """Create a program's parameters from its :func:`starts_run`, whatever this run's values.

    ``create_at_starts(model)`` is ``model`` whose parameters, when one of them
    is created (its lazy initial value is asked for, i.e. no handler outside
    supplies it), take their values from one starts run of the program with
    the same arguments. Wrap a program with it where its parameters are
    created in a run whose latent values are not the starts (an autoguide's
    draws, a guide's q(D) = A ṽ). Parameters supplied from outside (a fit's
    values) are used as given; nothing is rerun then.
    """

    def __init__(self, fn: Callable | None = None):
        self._starts: Starts | None = None
        self._call: tuple | None = None
        super().__init__(fn)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        """Run the program on these arguments, its parameters created at their starts."""
        self._starts, self._call = None, (args, kwargs)
        try:
            return super().__call__(*args, **kwargs)
        finally:
            self._starts, self._call = None, None

    def starts(self) -> Starts:
        """The :class:`Starts` of this call's arguments, from one starts run (kept for the call)."""
        if self._starts is None:
            args, kwargs = self._call
            self._starts = starts_run(self.fn, *args, **kwargs)
        return self._starts

    def process_message(self, msg):
        """Make a parameter's lazy initial value its value in the starts run."""
        if msg["type"] != "param" or msg["args"] or self._call is None:
            return  # only a lazy initial value (numpyro.param with a callable init)
        name = msg["name"]

        def from_starts(*_args, **_kwargs):
            if in_starts_run():  # this run is at the starts: the initial value is right
                return init(*_args, **_kwargs)
            params = self.starts().params
            if name not in params:  # created only outside a starts run
                return init(*_args, **_kwargs)
            return params[name]

        init = msg["fn"]
        msg["fn"] = from_starts
