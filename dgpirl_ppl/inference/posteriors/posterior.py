"""Posterior draws of the reward (and any other site) from a fitted guide.

:func:`sample_posterior` reruns the fitted model and guide through
:class:`numpyro.infer.Predictive` on the features and MDP it is given -- the
training world, or a transfer world with its own number of states S'.

Transfer and site shapes: a latent site keeps the shape it had in training
unless the guide builds it from the features. For the library's models the
latents (weights, inducing outputs ``V``, ``f``, ...) do not depend on S; the
``reward`` (and per-state latents such as ``B``/``D`` of the deep model) do.
Deterministic sites are always recomputed from the new features. A guide
that stores per-state sites (an AutoGuide fitted on a model with a per-state
latent) cannot transfer to a world of another size; this is checked for
AutoGuides and reported as a ``ValueError`` naming the site. Guides that
derive such sites from the features (the library's ``PaperGuide``, which
sets ``q(B) = p(B | V, X)``) transfer.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
import numpyro.distributions as dist
from numpyro import handlers
from numpyro.infer import Predictive
from numpyro.infer.autoguide import AutoContinuous, AutoGuide

from ...models.common import check_features
from ...models.structure import structure_of
from .predict import global_latents

__all__ = ["sample_posterior", "model_sites", "call_arguments"]


def model_sites(model: Callable, args: Sequence[Any], kwargs: dict[str, Any]) -> dict[str, dict]:
    """Describe a model's sites without running it (``jax.eval_shape`` of one trace).

    Returns:
        ``{name: {"type", "observed", "factor", "shape"}}`` in trace order, for
        sample and deterministic sites (``factor``: a ``numpyro.factor`` term).
    """
    found: dict[str, dict] = {}

    def run(key):
        tr = handlers.trace(handlers.seed(model, key)).get_trace(*args, **kwargs)
        for name, site in tr.items():
            if site["type"] in ("sample", "deterministic"):
                found[name] = {
                    "type": site["type"],
                    "observed": bool(site.get("is_observed", False)),
                    "factor": isinstance(site.get("fn"), dist.Unit),
                    "shape": tuple(np.shape(site["value"])),
                }
        return 0

    jax.eval_shape(run, jax.random.PRNGKey(0))
    return found


def call_arguments(
    model_args: Sequence[Any] | None,
    model_kwargs: dict[str, Any] | None,
    features: Any,
    mdp: Any,
    demos: Any,
    overrides: dict[str, Any],
) -> tuple[tuple, dict[str, Any]]:
    """The model's arguments for a new world: ``(features, mdp, demos, *rest), kwargs``.

    The training call's positional arguments after ``(features, mdp, demos)``
    and its keyword options are kept (``overrides`` win); ``demos`` replaces
    the training demonstrations (``None``: none).
    """
    args = tuple(model_args or ())
    kwargs = {k: v for k, v in (model_kwargs or {}).items() if k != "demos"}
    kwargs.update(overrides)
    rest = args[3:]
    if rest:
        return (features, mdp, demos, *rest), kwargs
    return (features, mdp), {**kwargs, "demos": demos}


def _simulation_defaults(model: Callable, kwargs: dict[str, Any]) -> dict[str, Any]:
    """With ``demos=None`` a model simulates: ask for the cheapest simulation it allows."""
    try:
        params = inspect.signature(model).parameters
    except (TypeError, ValueError):
        return kwargs
    out = dict(kwargs)
    for name in ("num_demos", "length"):
        if name in params and name not in out:
            out[name] = 1
    return out


def _check_transfer(guide: Any, sites: dict[str, dict]) -> None:
    """An AutoGuide's latents have their training shapes; they must fit the new world."""
    proto = getattr(guide, "prototype_trace", None)
    if not isinstance(guide, AutoGuide) or proto is None:
        return
    for name, site in proto.items():
        if site["type"] != "sample" or site.get("is_observed") or name not in sites:
            continue
        old, new = tuple(np.shape(site["value"])), sites[name]["shape"]
        if old != new:
            raise ValueError(
                f"site {name!r} has shape {old} in the fitted {type(guide).__name__} but {new} "
                "in the new world: this guide cannot transfer a site whose shape depends on "
                "the number of states; use a guide that builds it from the features "
                "(e.g. PaperGuide)"
            )


def _local_sites(guide, fit_result, features, model, params, args, kwargs) -> set[str]:
    """The latent sites on the states that an AutoGuide fitted on another world holds
    (its per-state latents belong to the training world's states); empty on the
    training world, for other guides, or without the training call."""
    proto = getattr(guide, "prototype_trace", None)
    train = fit_result.model_args
    if not isinstance(guide, AutoGuide) or proto is None or not train:
        return set()
    if np.shape(train[0]) == np.shape(features) and np.array_equal(train[0], features):
        return set()  # the training world's states: the guide's own values
    kept = set(global_latents(model, params, args, kwargs))
    return {
        name
        for name, site in proto.items()
        if site["type"] == "sample" and not site.get("is_observed") and name not in kept
    }


def sample_posterior(
    fit_result: Any,
    features: Any,
    mdp: Any,
    num_samples: int = 100,
    seed: int = 0,
    *,
    demos: Any = None,
    return_sites: Sequence[str] | None = None,
    parallel: bool = False,
    **model_kwargs: Any,
) -> dict[str, jax.Array]:
    """Draw from the fitted guide and run the model on ``features`` and ``mdp``.

    Args:
        fit_result: a :class:`~dgpirl_ppl.inference.engine.fit.FitResult` with its
            ``model`` and ``guide`` attached.
        features: (S', F) features of the world to predict on (training or transfer).
        mdp: that world's MDP (S' states).
        num_samples: draws.
        seed: seed of the draws.
        demos: demonstrations in that world to condition the model's
            likelihood site on (optional; guides that look at the demos use
            them). Without demos (and ``"demos"`` not asked for), a model
            whose :class:`~dgpirl_ppl.models.Structure` says
            ``predicts_without_mdp`` runs with ``mdp=None`` (the features'
            rows are still checked against ``mdp``); any other model is
            asked for the cheapest simulation (``num_demos=1, length=1`` when
            it takes those options and they are not given) and the simulated
            ``"demos"`` site is not returned unless asked for.
        return_sites: sites to return; default every latent sample site and
            every deterministic site (so ``"reward"`` is always there).
        parallel: vectorise over draws (``vmap``) instead of a sequential map.
        **model_kwargs: model options overriding the fitted ones.

    Returns:
        ``{site: (num_samples, ...) array}``; ``"reward"`` is (num_samples, S').
    """
    model, guide = getattr(fit_result, "model", None), getattr(fit_result, "guide", None)
    if model is None or guide is None:
        raise ValueError(
            "fit_result has no model/guide attached (a loaded result? use "
            "FitResult.load(path, model=..., guide=...))"
        )
    if isinstance(num_samples, bool) or int(num_samples) != num_samples or num_samples < 1:
        raise ValueError(f"num_samples must be a positive integer; got {num_samples!r}")
    sites = structure_of(
        model,
        *(fit_result.model_args or (features, mdp, demos)),
        params={k: jax.numpy.asarray(v) for k, v in fit_result.params.items()},
        **{**(fit_result.model_kwargs or {}), **model_kwargs},
    )
    if demos is None and (return_sites is None or "demos" not in return_sites):
        if mdp is not None and sites.predicts_without_mdp:
            check_features(features, mdp)
            mdp = None  # no demonstrations wanted: the model runs without simulating any
    args, kwargs = call_arguments(
        fit_result.model_args, fit_result.model_kwargs, features, mdp, demos, model_kwargs
    )
    for name in sites.init_options - set(model_kwargs):
        kwargs.pop(name, None)  # the fitted params hold what these chose
    if demos is None:
        kwargs = _simulation_defaults(model, kwargs)
    if getattr(guide, "prototype_trace", False) is None and fit_result.model_args is not None:
        # A fresh AutoGuide (e.g. after FitResult.load): set it up on the training call.
        train = handlers.block(handlers.seed(handlers.substitute(guide, fit_result.params), 0))
        train(*fit_result.model_args, **(fit_result.model_kwargs or {}))
    params = {k: jax.numpy.asarray(v) for k, v in fit_result.params.items()}
    # With the fitted params: frozen data-driven values (e.g. the inducing inputs,
    # chosen from the training demonstrations) keep their training shapes.
    sites = model_sites(handlers.substitute(model, data=params), args, kwargs)
    local = _local_sites(guide, fit_result, features, model, params, args, kwargs)
    _check_transfer(guide, {k: v for k, v in sites.items() if k not in local})
    if return_sites is None:
        return_sites = [
            n
            for n, s in sites.items()
            if s["type"] == "deterministic" or not (s["observed"] or n == "demos")
        ]
    key_guide, key_model = jax.random.split(jax.random.PRNGKey(int(seed)))
    if local or isinstance(guide, AutoContinuous):
        if isinstance(guide, AutoContinuous):
            # These guides do not look at the arguments, and AutoLaplaceApproximation
            # would rebuild its Hessian for every draw inside Predictive: draw once.
            draw = jax.jit(guide.sample_posterior, static_argnames="sample_shape")
            latents = draw(key_guide, params, sample_shape=(int(num_samples),))
        else:  # drawn on the training call, where its latents have their shapes
            latents = Predictive(guide, params=params, num_samples=int(num_samples))(
                key_guide, *fit_result.model_args, **(fit_result.model_kwargs or {})
            )
        # On another world the latents on the states are drawn by the model from
        # their conditionals given the guide's global ones.
        latents = {k: v for k, v in latents.items() if k not in local}
        predictive = Predictive(model, posterior_samples=latents, params=params,
                                return_sites=list(return_sites), parallel=parallel)  # fmt: skip
        out = predictive(key_model, *args, **kwargs)
        out.update({k: v for k, v in latents.items() if k in return_sites and k not in out})
        return out
    predictive = Predictive(
        model,
        guide=guide,
        params=params,
        num_samples=int(num_samples),
        return_sites=list(return_sites),
        parallel=parallel,
    )
    return predictive(key_model, *args, **kwargs)
