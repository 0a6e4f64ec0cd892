"""The fitted reward on the training world or a new one, and the bound's terms at a fit."""

from __future__ import annotations

import copy
import functools
import weakref
from typing import Any

import jax
import numpy as np
from numpyro.handlers import block, condition, seed, substitute, trace
from numpyro.primitives import Messenger

from ...models.common import check_features, check_transfer_features
from ...models.structure import structure_of
from ..engine._compiled import NEEDS_CONCRETE
from ..engine.result import FitResult
from ..variational.bound import PaperBound
from ..variational.guides import PaperGuide

__all__ = ["predict_reward", "point_values", "bound_terms", "global_latents"]


class _LocalMeans(Messenger):
    """Set the state-indexed latent sites (inside the state plate) to their means."""

    def __init__(self, fn, plate: str):
        self.plate = plate
        super().__init__(fn)

    def process_message(self, msg):
        if msg["type"] != "sample" or msg.get("is_observed"):
            return
        if _in_plate(msg, self.plate):
            msg["value"] = msg["fn"].mean


def at_point(model: Any, params: dict, values: dict, plate: str) -> Any:
    """``model`` with ``params`` substituted, the latent sites of ``values`` conditioned
    on them, and every other latent site inside ``plate`` at its conditional mean."""
    return _LocalMeans(condition(substitute(model, data=params), data=values), plate)


def _in_plate(site, plate: str) -> bool:
    return any(f.name == plate for f in site["cond_indep_stack"])


def _params(fit: FitResult) -> dict:
    """A fit's parameters as JAX arrays (a restored fit keeps numpy ones)."""
    return {k: jax.numpy.asarray(v) for k, v in fit.params.items()}


def point_values(guide: Any, params: Any = None, *args: Any, **kwargs: Any) -> dict:
    """The guide's point estimate of each latent site that does not depend on the states.

    PaperGuide: v~, f~ and, on the world of ``args``, D* = A* v~ (its q(D)).
    Autoguides: their ``median`` of the global sites (V, f, u, w, hyperparameters);
    the state-indexed sites (B, D) are left to the model's conditional means.
    ``point_values(result)`` takes them at a :class:`~dgpirl_ppl.inference.FitResult`
    on its training world; ``point_values(result, features, mdp)`` on another.

    Args:
        guide: a fitted :class:`PaperGuide` or NumPyro autoguide (it must know
            its model), or a ``FitResult`` (then the world's arguments follow).
        params: the fitted parameters (``FitResult.params``).
        *args: the model's positional arguments, ``(features, mdp, demos)``, on
            the world to evaluate (PaperGuide's D* is computed there).
        **kwargs: the model's options.

    Returns:
        dict: site name -> point value (e.g. ``"V"`` (m1, K), ``"f"`` (K,),
        PaperGuide's ``"D"`` (S, m1)).
    """
    if isinstance(guide, FitResult):
        fit = guide
        world = (params, *args) if params is not None else tuple(fit.model_args or ())
        kwargs = {**(fit.model_kwargs or {}), **kwargs}
        guide, args, params = fit.guide, world, _params(fit)
    if isinstance(guide, PaperGuide):
        return guide.median(params, *args, **kwargs)
    med = guide.median(params)
    return {k: v for k, v in med.items() if k in _global_sites(guide, params, args, kwargs)}


def _global_sites(guide, params, args, kwargs) -> set[str]:
    model = getattr(guide, "model", None)
    if model is None:
        raise TypeError(
            "predict_reward needs a guide that knows its model (an AutoGuide or PaperGuide)"
        )
    return set(global_latents(model, params, args, kwargs))


def global_latents(model: Any, params: dict, args: tuple, kwargs: dict) -> list[str]:
    """The model's latent sample sites outside its state plate, in trace order.

    Args:
        model: the program.
        params: param values to substitute (e.g. a fit's: frozen inputs keep
            their fitted shapes).
        args: the program's positional arguments (a tuple).
        kwargs: the program's keyword arguments (a dict).
    """
    plate = structure_of(model, *args, params=params, **kwargs).state_plate
    with block():
        tr = trace(seed(substitute(model, data=params), 0)).get_trace(*args, **kwargs)
    return [
        k
        for k, s in tr.items()
        if s["type"] == "sample" and not s["is_observed"] and not _in_plate(s, plate)
    ]


def predict_reward(
    fit_or_params: Any,
    features: Any,
    mdp: Any = None,
    *,
    model: Any = None,
    guide: Any = None,
    **model_kwargs: Any,
) -> jax.Array:
    """The reward the fitted model assigns to the states of ``features``.

    For DGP-IRL with :class:`PaperGuide` this is the paper's transfer
    predictor ``r* = K_{D*Z} K_ZZ^-1 f~`` with ``D* = K_{X*W} K_WW^-1 v~``:
    the guide's point values on the new features, then the model run
    conditioned on them. For other guides: the guide's median of the global
    sites, and the state-indexed sites (B, D) at their conditional means under
    the model -- the same plug-in estimate.

    With a PaperGuide (and a model that predicts without the MDP) the
    prediction is one compiled program, kept for the guide and these options,
    so that every later world of the same shape (a fit's transfer worlds)
    reuses it; its values are the eager run's up to roundoff (last bits). A
    model that needs concrete values (e.g. numpy checks of its features) is
    run eagerly instead.

    Args:
        fit_or_params: a fit result (with ``params``, ``model``, ``guide`` and
            the training ``model_kwargs``) or a params dict (then pass
            ``model`` and ``guide``).
        features: (S*, F) features of the states to predict, or (S*, A, F)
            state-action features for a model fitted on state-action
            features (the same A and F; a ``ValueError`` naming ``features``
            otherwise, and for (S*, F) features after a state-action fit or
            the other way round).
        mdp: their MDP (S* states), optional. A reward is a function of the
            features alone: the library's models run without one (no
            demonstrations are simulated); when given, the features' row
            count is checked against it. A user's model is passed it (and
            may need it) unless its :class:`~dgpirl_ppl.models.Structure`
            says ``predicts_without_mdp=True``, as the library's models' do.
        model: the model, overriding the fit's (needed with a params dict).
        guide: the guide, overriding the fit's (needed with a params dict).
        **model_kwargs: override the training keyword arguments.

    Returns:
        (S*,) array, or (S*, A) for state-action features.
    """
    params = getattr(fit_or_params, "params", fit_or_params)
    model = model or getattr(fit_or_params, "model", None)
    guide = guide or getattr(fit_or_params, "guide", None)
    if model is None or guide is None:
        raise TypeError("predict_reward needs model= and guide= when given bare params")
    kwargs = dict(getattr(fit_or_params, "model_kwargs", None) or {})
    kwargs.update(model_kwargs)
    kwargs.pop("demos", None)
    train_args = getattr(fit_or_params, "model_args", None) or (features, mdp, None)
    check_transfer_features(train_args[0], features)  # the kind of features it was fitted on
    sites = structure_of(model, *train_args, params=params, **kwargs)
    for name in sites.init_options - set(model_kwargs):  # the fitted params hold their choice
        kwargs.pop(name, None)
    if mdp is not None:
        check_features(features, mdp)
        if sites.predicts_without_mdp:
            mdp = None  # nothing to simulate: the reward is all we want
    elif isinstance(features, str | bytes) or np.ndim(features) in (2, 3):
        check_features(features, None)  # values, kind and rows (a user's may be no array)

    if isinstance(guide, PaperGuide) and mdp is None:
        # PaperGuide's prediction as one compiled program, kept for the guide's
        # later calls with these options (a fit's transfer worlds of one shape
        # reuse it); an AutoGuide's median reads its prototype trace, and a
        # user's model may need the MDP, so those run eagerly.
        compiled_reward = _compiled_reward(model, guide, sites, kwargs)
        if compiled_reward is not None:
            try:
                return compiled_reward(params, jax.numpy.asarray(features))
            except NEEDS_CONCRETE:  # e.g. numpy checks of the features: eager from now on
                _COMPILED[guide][_key(model, kwargs)] = None
    return _reward(model, guide, sites, mdp, kwargs, params, features)


def _reward(model, guide, sites, mdp, kwargs, params, features) -> jax.Array:
    """The reward site of ``model`` run at the guide's point values."""
    values = point_values(guide, params, features, mdp, None, **kwargs)
    run = at_point(model, params, values, sites.state_plate)
    with block():
        tr = trace(seed(run, 0)).get_trace(features, mdp, None, **kwargs)
    if sites.reward not in tr:
        raise ValueError(
            f"predict_reward: the model records no reward site "
            f"(numpyro.deterministic({sites.reward!r}, r))"
        )
    return tr[sites.reward]["value"]


#: Each PaperGuide's compiled predictors (``jax.jit`` of :func:`_reward`), one per
#: model and options; ``None`` where the model could not be traced.
_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _key(model, kwargs):
    return (model, tuple(sorted(kwargs.items())))


def _compiled_reward(model, guide, sites, kwargs):
    """The compiled predictor of ``guide`` with ``model`` and these options (None:
    run eagerly, for options that cannot be hashed or a model that could not be
    traced). It closes over a copy of the guide, so that the cache does not keep
    the guide alive."""
    try:
        key = _key(model, kwargs)
        hash(key)
    except TypeError:
        return None
    per_guide = _COMPILED.setdefault(guide, {})
    if key not in per_guide:
        per_guide[key] = jax.jit(
            functools.partial(_reward, model, copy.copy(guide), sites, None, dict(kwargs))
        )
    return per_guide[key]


def bound_terms(
    rng_key: Any,
    param_map: dict | None = None,
    model: Any = None,
    guide: Any = None,
    *args: Any,
    **kwargs: Any,
) -> dict[str, jax.Array]:
    """The bound's terms by site, positive (adds to the bound): ``-PaperBound(sum_sites=False)``.

    ``bound_terms(result)`` takes them at a :class:`~dgpirl_ppl.inference.FitResult`
    (its parameters, model, guide and training arguments).

    Args:
        rng_key: a PRNG key (the bound is deterministic; NumPyro's loss
            signature wants one), or a ``FitResult`` (then nothing else).
        param_map: the parameters of model and guide (e.g. ``FitResult.params``).
        model: the model, e.g. :func:`~dgpirl_ppl.models.dgpirl`.
        guide: its :class:`PaperGuide` (or a guide of point masses).
        *args: the model's positional arguments (features, mdp, demos).
        **kwargs: its keyword options.

    Returns:
        dict site name -> () array; their sum is the bound. For the two-layer
        model: ``"demos"`` = L_M, ``"f"`` = L_G, ``"V"`` = -L_KL, ``"D"`` =
        L_B - (n m1 / 2) log(2 pi / lambda), ``"B"`` = 0.
    """
    if isinstance(rng_key, FitResult):
        if param_map is not None or model is not None or guide is not None or args or kwargs:
            raise TypeError("bound_terms(result) takes the FitResult alone")
        fit = rng_key
        rng_key, param_map, model, guide = jax.random.PRNGKey(0), _params(fit), fit.model, fit.guide
        args, kwargs = tuple(fit.model_args or ()), dict(fit.model_kwargs or {})
    loss = PaperBound(sum_sites=False).loss(rng_key, param_map, model, guide, *args, **kwargs)
    return {name: -value for name, value in loss.items()}
