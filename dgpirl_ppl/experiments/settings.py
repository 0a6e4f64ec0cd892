"""The recommended settings of each method, and how ``run_method`` resolves its options.

:data:`METHODS` holds the probabilistic methods' recommended model, guide,
steps and learning rate; :func:`recommended_options` adjusts DGP-IRL's to the
kind of features (all 0/1, mixed, continuous). :func:`_svi_plan` resolves a
call's options against them into the settings of one SVI fit: the SVI
settings (:data:`SVI_OPTIONS`) are taken out, ``model_seed`` becomes the
model's ``seed``, and every other option must be one of the model's own
keyword parameters, or ``run_method`` refuses it with the list of known ones.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
import optax
from numpyro.infer import Trace_ELBO
from numpyro.infer.autoguide import AutoDelta, AutoNormal

from .. import baselines, models
from ..inference import PaperBound, PaperGuide
from ..inference.engine.fit import positive_int
from ..models.common import keyword_options, takes_any_option
from ..models.deepgp import MIXED_REWARD_VARIANCE_FACTOR, mixed_features
from ..models.structure import structure_of

__all__ = [
    "BINARY_FEATURES_DGPIRL",
    "GPIRL_STARTS",
    "GUIDES",
    "METHODS",
    "MIXED_FEATURES_CANDIDATES",
    "MIXED_FEATURES_DGPIRL",
    "POSTERIORS",
    "SVI_OPTIONS",
    "binary_features",
    "check_options",
    "recommended_options",
]


#: Recommended settings of the probabilistic methods: model, guide, loss, optimiser.
#: GPIRL is fitted as the toolkit fits it (:func:`~dgpirl_ppl.inference.fit_gpirl`);
#: its data-driven variant (``hyperparameters="data"``) by SVI with these settings.
METHODS: dict[str, dict[str, Any]] = {
    # world_inputs: one compiled program for every world of one size; warm_start=0: each
    # step's soft solve starts from the last step's on worlds of any size, where it can
    # (fit's docstring; DESIGN-NOTES.md, "MaxEnt: one program per world size,
    # warm-started")
    "maxent": dict(
        model=models.maxent,
        guide="autodelta",
        steps=300,
        lr=0.05,
        world_inputs=True,
        warm_start=0,
    ),
    "gpirl": dict(model=models.gpirl, guide="autodelta", steps=500, lr=0.05),
    "dgpirl": dict(
        model=models.dgpirl, guide="paper", steps=500, lr=0.05, layers=(2,), input_connected=True
    ),
}

#: DGP-IRL's recommended structure where every feature is 0 or 1 (binary world's
#: cells): the DGP-IRL authors' own for binary world, 6 latent dimensions and the
#: reward GP on D alone. With the input connection the reward kernel is a product
#: of D's part and X's; on 0/1 features X's part (10 / range^2) correlates two
#: configurations that differ in one cell by e^-5, so the reward cannot carry what
#: D learned from one configuration to the next. DESIGN-NOTES.md, "DGP-IRL's
#: recommended settings": 5.9% better on binary tuning worlds, 31% worse on object
#: world's continuous features, where the recommendation stays METHODS["dgpirl"].
BINARY_FEATURES_DGPIRL: dict[str, Any] = dict(layers=(6,), input_connected=False)

#: DGP-IRL's recommended reward GP on mixed features (:func:`mixed_features`: some
#: columns 0/1, others not, as tiles next to a cell's row and column): its kernel's
#: variance a thousandth of the authors' (the largest variance of its initial inputs,
#: there the latent layer's PCA start, about 2), a prior standard deviation of the
#: reward about 3% of theirs. It is :func:`~dgpirl_ppl.models.dgpirl`'s own default on such
#: features (``reward_variance_factor=None``), so a batch of problems of several
#: kinds gives each its own. DESIGN-NOTES.md, "Mixed features: a tighter reward
#: prior": with the authors' variance the reward GP fits the visitation noise of
#: weak demonstrations (a better likelihood than the true reward's) and its greedy
#: policy misses the goal; neither the paper's object world nor binary world has
#: mixed features, so their recommendation is unchanged.
MIXED_FEATURES_DGPIRL: dict[str, Any] = dict(reward_variance_factor=MIXED_REWARD_VARIANCE_FACTOR)

#: The reward priors :func:`~dgpirl_ppl.experiments.run_method` fits DGP-IRL with on
#: mixed features when the call sets neither ``reward_variance_factor`` nor
#: ``init_params`` (and the guide is PaperGuide), keeping the fit whose loss ends
#: lower -- the better bound on the demonstrations' evidence, so an empirical-Bayes
#: choice of the reward's prior scale between two candidates. Each is
#: ``(reward_variance_factor, start of the reward GP's inducing outputs f~)``:
#: :data:`MIXED_FEATURES_DGPIRL`'s tight prior from the prior's start (f~ = 0), and
#: the authors' prior started at MaxEnt's reward at the inducing states (from
#: f~ = 0 the authors' prior stops in a worse optimum there). DESIGN-NOTES.md,
#: "Mixed features: the reward prior chosen by the bound": the tight prior is
#: what weak (soft) experts need, the authors' what near-deterministic ones need.
MIXED_FEATURES_CANDIDATES: tuple[tuple[float, str], ...] = (
    (MIXED_REWARD_VARIANCE_FACTOR, "prior"),
    (1.0, "maxent"),
)

#: run_method's ``posterior`` choices.
POSTERIORS = (None, "auto", "nuts")

#: Guide names for the command line.
GUIDES: dict[str, Callable] = {
    "paper": PaperGuide,
    "autodelta": AutoDelta,
    "autonormal": AutoNormal,
}


#: SVI settings and what the toolkit's GPIRL scheme calls them.
_GPIRL_SCHEME = {"steps": "max_iter", "restarts": "initial_rewards", "tol": "tol"}
_SVI_ONLY = (
    "lr",
    "guide",
    "loss",
    "optimizer",
    "window",
    "init_params",
    "restart_jitter",
    "warm_start",
    "average_from",
    "average_tail",
    "pad_demonstrations",
    "world_inputs",
)
#: Random starts of the recommended GPIRL: twice the toolkit's 5. On the original
#: code's runs (``bench/vs_original.py``) 10 starts reached the original's EVD on
#: object world 32x32 with 64 demonstrations (1.40 / 2.35) where 5 stopped in a
#: worse optimum (1.70 / 3.90), and changed no other run.
GPIRL_STARTS = 10


def _toolkit_gpirl_options(options: dict[str, Any]) -> dict[str, Any]:
    """run_method's options for :func:`~dgpirl_ppl.inference.fit_gpirl`."""
    unused = sorted(set(options) & set(_SVI_ONLY))
    if unused:
        raise ValueError(
            f"gpirl: {unused} are SVI settings, not used by the toolkit's scheme; pass "
            "hyperparameters='data' for the SVI-fitted variant"
        )
    out = {k: v for k, v in options.items() if k != "progress"}
    out.setdefault("initial_rewards", GPIRL_STARTS)
    for ours, theirs in _GPIRL_SCHEME.items():
        if ours in out:
            value = out.pop(ours)
            if value is not None:
                out[theirs] = value
    return out


def binary_features(features: Any) -> bool:
    """Whether every entry of the (S, F) ``features`` is 0 or 1 (False when traced).

    Args:
        features: (S, F) state features (or (S, A, F) state-action features).

    Returns:
        bool: True when the features are concrete, not empty and all 0 or 1.
    """
    if isinstance(features, jax.core.Tracer):
        return False
    x = np.asarray(features)
    return x.size > 0 and bool(np.all((x == 0) | (x == 1)))


def recommended_options(method: str, features: Any = None) -> dict[str, Any]:
    """The settings ``run_method(method, features, ...)`` uses when given no options.

    :data:`METHODS` ``[method]``, and for ``"dgpirl"`` on features that are all
    0 or 1 (:func:`binary_features`) the structure :data:`BINARY_FEATURES_DGPIRL`
    instead of ``layers=(2,)``, input-connected, on mixed features
    (:func:`mixed_features`) the reward prior :data:`MIXED_FEATURES_DGPIRL`
    (the model's own default there). An option passed to
    :func:`run_method` overrides its own key only.

    Args:
        method: a key of :data:`METHODS`.
        features: (S, F) the features the method will be fitted on (None: the
            settings for continuous features).

    Returns:
        dict: option name -> value, a fresh copy (changing it changes nothing
        for later calls).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}; got {method!r}")
    settings = dict(METHODS[method])
    if method == "dgpirl" and features is not None and binary_features(features):
        settings.update(BINARY_FEATURES_DGPIRL)
    elif method == "dgpirl" and features is not None and mixed_features(features):
        settings.update(MIXED_FEATURES_DGPIRL)
    return settings


@dataclasses.dataclass
class _Plan:
    """How run_method fits a probabilistic method by SVI (its settings resolved)."""

    name: str
    model: Callable
    guide: Any
    loss: Any
    optimizer: Any
    steps: int
    lr: float
    restarts: int
    jitter: float
    tol: float | None
    window: int
    progress: bool
    init_params: Any
    model_kwargs: dict
    warm_start: bool | str | int = "auto"
    average_from: int | None = None
    warn: bool = True
    pad_demonstrations: bool = True
    world_inputs: bool = False


def _tail_start(settings: dict, steps: int) -> int | None:
    """The plan's ``average_from`` (checked by fit): given, or else from
    ``average_tail``, the trailing fraction of the steps whose iterates
    :func:`~dgpirl_ppl.inference.fit` averages (None: the last iterate)."""
    tail = settings.pop("average_tail", None)
    if "average_from" in settings:
        return settings.pop("average_from")
    if tail is None:
        return None
    if isinstance(tail, bool) or not isinstance(tail, numbers.Real) or not 0 < tail <= 1:
        raise ValueError(f"average_tail must be None or a fraction in (0, 1]; got {tail!r}")
    return steps - max(1, round(float(tail) * steps))


#: run_method's SVI settings (every other option goes to the model; ``model_seed``
#: to the model as its ``seed``, which ``run_method``'s own ``seed``, the fit's,
#: would otherwise shadow).
SVI_OPTIONS = frozenset(
    {"steps", "lr", "optimizer", "restarts", "restart_jitter", "tol", "window", "progress",
     "init_params", "warm_start", "average_from", "average_tail", "loss", "guide", "warn",
     "model_seed", "pad_demonstrations", "world_inputs"}
)  # fmt: skip


def model_option_names(fn: Callable) -> frozenset[str]:
    """The keyword options ``fn(features, mdp, demos, **options)`` names in its signature."""
    return frozenset(keyword_options(fn) or ())


def check_options(where: str, options: dict, *known: frozenset[str] | None) -> None:
    """Refuse ``options`` outside the union of ``known`` (a ``TypeError`` listing them).

    Args:
        where: what the options are for, as the message names it (``"dgpirl"``).
        options: the options given.
        *known: the option names each part accepts; ``None`` for a part that
            takes any (the check is skipped).
    """
    if any(k is None for k in known):
        return
    allowed = frozenset().union(*known)
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise TypeError(
            f"run_method: unknown option{'s' if len(unknown) > 1 else ''} {unknown} for "
            f"{where}; known: {sorted(allowed)}"
        )


#: Recommended model options that the model resolves from each problem's own
#: features (the same value :func:`recommended_options` shows): left to the model
#: unless given, so that a batch of problems of several kinds gives each its own.
_MODEL_RESOLVED = {"dgpirl": tuple(MIXED_FEATURES_DGPIRL)}


def _is_paper(guide: Any) -> bool:
    return guide == "paper" or guide is PaperGuide or isinstance(guide, PaperGuide)


def _svi_plan(method, options, features=None, mdp=None, demos=None) -> _Plan:
    """The recommended settings of ``method`` on ``features``, overridden by ``options``."""
    if isinstance(method, str):
        if method not in METHODS:
            names = sorted(METHODS) + sorted(baselines.BASELINES)
            raise ValueError(f"method must be one of {names} or a NumPyro model; got {method!r}")
        settings = recommended_options(method, features)
        for key in _MODEL_RESOLVED.get(method, ()):
            settings.pop(key, None)
        name = method
    elif callable(method):
        settings = dict(model=method, steps=500)
        name = getattr(method, "__name__", "model")
    else:
        raise TypeError(f"method must be a name or a NumPyro model; got {type(method).__name__}")
    settings.update(options)
    model = settings.pop("model")
    check_options(
        name, options, SVI_OPTIONS, None if takes_any_option(model) else model_option_names(model)
    )
    if "model_seed" in settings:
        settings["seed"] = settings.pop("model_seed")
    guide = settings.pop("guide", None)
    if guide is None:  # a user's model: the paper's family where it has latent layers
        model_options = {k: v for k, v in settings.items() if k not in SVI_OPTIONS}
        deep = structure_of(model, features, mdp, demos, **model_options).deep_gp
        guide = "paper" if deep else "autodelta"
    settings.setdefault("lr", 0.05 if _is_paper(guide) else 0.02)
    if isinstance(guide, str):
        if guide not in GUIDES:
            raise ValueError(f"guide must be one of {sorted(GUIDES)}; got {guide!r}")
        guide = GUIDES[guide]
    if isinstance(guide, type):
        guide = guide(model)
    loss = settings.pop("loss", None)
    if loss is None:
        loss = PaperBound() if isinstance(guide, PaperGuide) else Trace_ELBO()
    steps = settings.pop("steps")
    lr = settings.pop("lr")
    if isinstance(lr, bool) or not isinstance(lr, numbers.Real) or not 0 < lr < math.inf:
        raise ValueError(f"lr must be a positive number; got {lr!r}")
    lr = float(lr)
    optimizer = settings.pop("optimizer", None) or optax.adam(lr)
    restarts = settings.pop("restarts", 1)
    steps, restarts = positive_int("steps", steps), positive_int("restarts", restarts)
    jitter = float(settings.pop("restart_jitter", 0.5))
    tol = settings.pop("tol", None)
    window = int(settings.pop("window", 20))
    progress = bool(settings.pop("progress", False))
    init_params = settings.pop("init_params", None)
    warm_start = settings.pop("warm_start", "auto")  # checked by fit
    pad = settings.pop("pad_demonstrations", True)
    if not isinstance(pad, bool):
        raise TypeError(f"pad_demonstrations must be True or False; got {pad!r}")
    world_inputs = settings.pop("world_inputs", False)
    if not isinstance(world_inputs, bool):
        raise TypeError(f"world_inputs must be True or False; got {world_inputs!r}")
    warn = settings.pop("warn", True)
    if not isinstance(warn, bool):
        raise TypeError(f"warn must be True or False; got {warn!r}")
    average_from = _tail_start(settings, steps)
    return _Plan(name, model, guide, loss, optimizer, steps, lr, restarts, jitter, tol, window,
                 progress, init_params, settings, warm_start, average_from, warn, pad,
                 world_inputs)  # fmt: skip


def _restart_starts(plan: _Plan, seed: int, features, mdp, demos):
    """init_params for the restarts: PaperGuide's own starts when it has none."""
    if plan.init_params is None and plan.restarts > 1 and isinstance(plan.guide, PaperGuide):
        # PaperGuide initialises from the data alone: give every restart its own start.
        return plan.guide.starts(
            jax.random.PRNGKey(seed), features, mdp, demos, num=plan.restarts,
            jitter=plan.jitter, **plan.model_kwargs,
        )  # fmt: skip
    return plan.init_params
