"""One entry point that fits any IRL method with its recommended settings."""

from __future__ import annotations

import dataclasses
import math
import numbers
import time
import warnings
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
import optax
from numpyro.infer import Trace_ELBO
from numpyro.infer.autoguide import AutoDelta, AutoLaplaceApproximation, AutoNormal

from .. import baselines, models
from ..inference import (
    PaperBound,
    PaperGuide,
    fit,
    fit_batch,
    fit_gpirl,
    laplace_posterior,
    nuts_posterior,
    posterior_rewards,
    predict_reward,
    sample_posterior,
)
from ..inference.fit import positive_int
from ..models.common import check_features, check_transfer_features
from ..models.deepgp import MIXED_REWARD_VARIANCE_FACTOR, mixed_features
from ..models.structure import structure_of
from .diagnostics import ConvergenceWarning, fit_checks
from .diagnostics import as_demos as _to_demos

__all__ = [
    "ConvergenceWarning",
    "MIXED_FEATURES_DGPIRL",
    "RewardModel",
    "mixed_features",
    "run_method",
    "recommended_options",
    "binary_features",
    "METHODS",
    "BINARY_FEATURES_DGPIRL",
    "GUIDES",
    "POSTERIORS",
]


@dataclasses.dataclass
class RewardModel:
    """A learned reward and the means to transfer it.

    Attributes:
        method: the method's name.
        reward: (S,) float64 reward on the training states; (S, A) on the
            training state-action pairs for state-action features (S, A, F).
        seconds: wall-clock seconds of fitting.
        fit: the :class:`~dgpirl_ppl.inference.FitResult` for the probabilistic
            methods (None for the baselines).
        baseline: the baseline's :class:`~dgpirl_ppl.baselines.LinearRewardModel`.
        options: the settings used.
        posterior: ``run_method(..., posterior=...)``'s posterior over rewards
            (a :func:`~dgpirl_ppl.inference.laplace_posterior` fit or an
            :class:`~dgpirl_ppl.inference.MCMCResult`), or None.
        posterior_seconds: wall-clock seconds of computing it (beyond ``seconds``).
    """

    method: str
    reward: np.ndarray
    seconds: float
    fit: Any = None
    baseline: Any = None
    options: dict = dataclasses.field(default_factory=dict)
    posterior: Any = None
    posterior_seconds: float = 0.0

    def predict(self, features: Any, mdp: Any = None) -> np.ndarray:
        """(S*,) reward on new states, from their (S*, F) features alone.

        After a fit on state-action features (S, A, F): (S*, A) from (S*, A, F)
        features (the same A and F). Features of the other kind, or another A
        or F, are refused (a ``ValueError`` naming ``features``). ``mdp`` (the
        new world's) is optional: when given, the features' row count (and
        action count) is checked against it.
        """
        if self.baseline is not None:
            if mdp is not None:
                check_features(features, mdp)
            return np.asarray(self.baseline.predict(features), np.float64)
        return np.asarray(predict_reward(self.fit, features, mdp), np.float64)

    def sample(self, num: int, seed: int = 0, features: Any = None, mdp: Any = None) -> np.ndarray:
        """(num, S) reward draws from the posterior on the training states
        ((num, S, A) after a fit on state-action features).

        From ``run_method(..., posterior="auto" | "nuts")``'s posterior, or,
        without one, from the fitted guide itself where it is a distribution
        (an ``AutoNormal``'s Gaussian, PaperGuide's q(V)): the variational
        posterior. With ``features`` (S*, F): (num, S*) draws on those states
        instead (a transfer world; ``mdp``, optional, checks the row count),
        or (num, S*, A) from (S*, A, F) after a fit on state-action features.
        """
        trained = getattr(self.fit, "model_args", None)
        if features is not None and trained:
            check_transfer_features(trained[0], features)  # the kind it was fitted on
        if self.posterior is not None:
            return posterior_rewards(self.posterior, num, seed=seed, features=features, mdp=mdp)
        guide = getattr(self.fit, "guide", None)
        if (
            guide is None
            or isinstance(guide, AutoDelta | AutoLaplaceApproximation)
            or (self.options.get("scheme") == "gpirlrun")
        ):
            raise ValueError(
                f"{self.method}: a point estimate has no posterior to sample; fit with "
                "run_method(..., posterior='auto') or posterior='nuts', or with a guide "
                "that is a distribution (guide='autonormal', 'paper')"
            )
        if isinstance(num, bool) or int(num) != num or num < 1:
            raise ValueError(f"num must be a positive integer; got {num!r}")
        if features is None:
            features, mdp = self.fit.model_args[0], None
        elif mdp is not None:
            check_features(features, mdp)
        args = tuple(self.fit.model_args or (features, mdp, None))
        kwargs = self.fit.model_kwargs or {}
        reward = structure_of(self.fit.model, *args, params=_params(self.fit), **kwargs).reward
        draws = sample_posterior(self.fit, features, mdp, num_samples=int(num), seed=seed)
        return np.asarray(draws[reward], np.float64)


#: Recommended settings of the probabilistic methods: model, guide, loss, optimiser.
#: GPIRL is fitted as the toolkit fits it (:func:`~dgpirl_ppl.inference.fit_gpirl`);
#: its data-driven variant (``hyperparameters="data"``) by SVI with these settings.
METHODS: dict[str, dict[str, Any]] = {
    "maxent": dict(model=models.maxent, guide="autodelta", steps=300, lr=0.05),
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
    """Whether every entry of the (S, F) ``features`` is 0 or 1 (False when traced)."""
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
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}; got {method!r}")
    settings = dict(METHODS[method])
    if method == "dgpirl" and features is not None and binary_features(features):
        settings.update(BINARY_FEATURES_DGPIRL)
    elif method == "dgpirl" and features is not None and mixed_features(features):
        settings.update(MIXED_FEATURES_DGPIRL)
    return settings


def _warn_float32() -> None:
    if not jax.config.jax_enable_x64:
        warnings.warn(
            "run_method: fitting in float32; the library's GP algebra is tested in float64, "
            "which we recommend (README, 'Precision'): call "
            "jax.config.update('jax_enable_x64', True) first",
            UserWarning,
            stacklevel=3,
        )


def _params(result) -> dict:
    return {k: jax.numpy.asarray(v) for k, v in result.params.items()}


def run_method(
    method: str | Callable,
    features: Any,
    mdp: Any,
    demos: Any,
    seed: int = 0,
    posterior: str | None = None,
    posterior_options: dict[str, Any] | None = None,
    warn: bool = True,
    **options: Any,
) -> RewardModel:
    """Fit ``method`` on the user's features, MDP and demonstrations.

    Args:
        method: ``"maxent"``, ``"gpirl"``, ``"dgpirl"`` (the probabilistic
            models, fitted by SVI), ``"mmp"``, ``"mwal"``, ``"learch"`` (the
            baselines), or a NumPyro model function of your own (e.g. one
            written from :mod:`dgpirl_ppl.models`' blocks): its guide is
            ``guide=``, by default PaperGuide (with PaperBound, 500 Adam steps
            at 0.05, as ``"dgpirl"``) where the program has latent layers and
            ``AutoDelta`` (500 steps at 0.02) otherwise; an autoguide starts at
            the blocks' declared starts (:func:`~dgpirl_ppl.inference.init_to_declared`).
        features: (S, F) state features, or (S, A, F) state-action features
            for a state-action reward (S, A) (every method takes either;
            needed where the expert prefers one of two actions that lead to
            the same next-state distribution).
        mdp: the :class:`~dgpirl_ppl.mdp.TabularMDP`.
        demos: :class:`~dgpirl_ppl.mdp.Demonstrations` or an (N, T, 2) array.
        seed: the fit's seed.
        **options: override the recommended settings
            (:func:`recommended_options`: :data:`METHODS`, and for ``"dgpirl"``
            on features that are all 0 or 1 the structure
            :data:`BINARY_FEATURES_DGPIRL`), each its own key. For the probabilistic
            methods: ``steps``, ``lr``, ``restarts``, ``tol``, ``window``, ``progress``,
            ``optimizer`` (an optax transformation), ``guide`` (a name from
            :data:`GUIDES`, a guide class, or a guide instance), ``loss``,
            ``init_params``, ``average_from`` (:func:`~dgpirl_ppl.inference.fit`'s
            tail averaging) or ``average_tail`` (the same as a trailing
            fraction of the steps, e.g. 0.5 averages the iterates of the last
            half; ``average_from`` wins where both are given); with PaperGuide
            and ``restarts > 1`` each restart
            starts from :meth:`~dgpirl_ppl.inference.PaperGuide.starts`
            (``restart_jitter``, default 0.5, scales its noise on v~), and
            the restarts run together as one batched program
            (:func:`~dgpirl_ppl.inference.fit_batch`), the best by the loss;
            every other option goes to the model (e.g. ``layers=(6, 4)``).
            ``"gpirl"`` runs :func:`~dgpirl_ppl.inference.fit_gpirl` (the
            toolkit's scheme; its options and the model's go there, with
            ``steps`` as L-BFGS's ``max_iter``, ``restarts`` as its
            ``initial_rewards``, default :data:`GPIRL_STARTS` = 10, twice
            the toolkit's, and ``tol`` its final tolerance) unless
            ``hyperparameters="data"`` asks for the data-driven variant, which
            is fitted by SVI with the settings above.
            For the baselines, options go to the baseline function.
        posterior: ``None`` (the point estimate only), ``"auto"`` (the
            recommended fast posterior: :func:`~dgpirl_ppl.inference.laplace_posterior`
            at the fit) or ``"nuts"`` (:func:`~dgpirl_ppl.inference.nuts_posterior`,
            NUTS on the fitted model; small worlds only). Then
            :meth:`RewardModel.sample` draws rewards; ``reward`` and
            ``predict`` stay the point estimate. Not for the baselines.
        posterior_options: options of that function (e.g. ``newton_steps``,
            or ``num_warmup``, ``num_samples``, ``num_chains`` for NUTS).
        warn: check the fit and warn (:class:`ConvergenceWarning`, naming what
            to try) where it is probably not the answer: for the probabilistic
            methods, a loss still clearly falling when the steps ran out
            (:func:`loss_still_falling`); for every method, a learned reward
            whose greedy policy takes the demonstrated actions no more often
            than a uniformly random policy would (:func:`policy_agreement`).
            ``False`` skips the checks (one greedy value iteration on the
            training MDP); the ``warnings`` filters silence them too.

    Returns:
        :class:`RewardModel`.
    """
    if posterior not in POSTERIORS:
        raise ValueError(f"posterior must be one of {POSTERIORS}; got {posterior!r}")
    if posterior is not None and isinstance(method, str) and method in baselines.BASELINES:
        raise ValueError(
            f"posterior={posterior!r}: {method} is a point-estimate baseline; posteriors are "
            "for the probabilistic methods (maxent, gpirl, dgpirl, a NumPyro model)"
        )
    if posterior_options is not None and not isinstance(posterior_options, dict):
        raise TypeError(f"posterior_options must be a dict; got {type(posterior_options).__name__}")
    if not isinstance(warn, bool):
        raise TypeError(f"warn must be True or False; got {warn!r}")
    rm = _point_fit(method, features, mdp, demos, seed, dict(options, warn=warn))
    if posterior is None:
        return rm
    t0 = time.perf_counter()
    popts = dict(posterior_options or {})
    if posterior == "auto":
        rm.posterior = laplace_posterior(rm.fit, **popts)
    else:
        popts.setdefault("progress", False)
        popts.setdefault("seed", seed)
        rm.posterior = nuts_posterior(rm.fit, **popts)
    rm.posterior_seconds = time.perf_counter() - t0
    rm.options = dict(rm.options, posterior=posterior)
    return rm


def _point_fit(method, features, mdp, demos, seed, options) -> RewardModel:
    """run_method without a posterior: the fit with the recommended settings."""
    demos = _to_demos(demos)
    if not (isinstance(method, str) and method in baselines.BASELINES):
        _warn_float32()
    if method == "gpirl" and options.get("hyperparameters", "toolkit") == "toolkit":
        options = dict(options)
        warn = options.pop("warn", True)
        t0 = time.perf_counter()
        result = fit_gpirl(features, mdp, demos, seed=seed, **_toolkit_gpirl_options(options))
        reward = np.asarray(predict_reward(result, features, mdp), np.float64)
        options = dict(options, scheme="gpirlrun")
        rm = RewardModel("gpirl", reward, time.perf_counter() - t0, fit=result, options=options)
        if warn:
            fit_checks(rm, mdp, demos)
        return rm
    if isinstance(method, str) and method in baselines.BASELINES:
        options = dict(options)
        warn = options.pop("warn", True)
        t0 = time.perf_counter()
        lin = baselines.BASELINES[method](features, mdp, demos, seed=seed, **options)
        seconds = time.perf_counter() - t0
        rm = RewardModel(
            method, np.asarray(lin.reward, np.float64), seconds, baseline=lin, options=options
        )
        if warn:
            fit_checks(rm, mdp, demos)
        return rm
    plan = _svi_plan(method, options, features, mdp, demos)
    t0 = time.perf_counter()
    starts = _restart_starts(plan, seed, features, mdp, demos)
    settings = dict(steps=plan.steps, optimizer=plan.optimizer, loss=plan.loss,
                    restarts=plan.restarts, progress=plan.progress, tol=plan.tol,
                    window=plan.window, warm_start=plan.warm_start,
                    average_from=plan.average_from, **plan.model_kwargs)  # fmt: skip
    if plan.restarts > 1:
        # the restarts as one batched program (those whose shapes agree)
        result = fit_batch(plan.model, plan.guide, [(features, mdp, demos)], seeds=seed,
                           init_params=[starts], **settings)[0]  # fmt: skip
    else:
        result = fit(plan.model, plan.guide, features, mdp, demos, seed=seed, init_params=starts,
                     **settings)  # fmt: skip
    return _reward_model(plan, result, features, mdp, t0)


def _reward_model(plan, result, features, mdp, t0) -> RewardModel:
    """The RewardModel of one SVI fit (its reward on the training states, its settings)."""
    reward = np.asarray(predict_reward(result, features, mdp), np.float64)
    jax.block_until_ready(reward)
    seconds = time.perf_counter() - t0
    options = dict(plan.model_kwargs, steps=plan.steps, lr=plan.lr, restarts=plan.restarts,
                   guide=type(plan.guide).__name__)  # fmt: skip
    if plan.average_from is not None:
        options["average_from"] = plan.average_from
    if not isinstance(plan.warm_start, str):  # recorded where the caller chose (fit checked it)
        options["warm_start"] = bool(plan.warm_start)
    if plan.model is models.dgpirl and options.get("reward_variance_factor") is None:
        # the model's default on these features (MIXED_FEATURES_DGPIRL on mixed ones)
        options["reward_variance_factor"] = models.deepgp.default_reward_variance_factor(features)
    rm = RewardModel(plan.name, reward, seconds, fit=result, options=options)
    if plan.warn:
        args = tuple(result.model_args or ())
        fit_checks(rm, mdp, args[2] if len(args) > 2 else None)
    return rm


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
    warm_start: bool | str = "auto"
    average_from: int | None = None
    warn: bool = True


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


#: run_method's SVI settings (every other option goes to the model).
_PLAN_KEYS = frozenset(
    {"steps", "lr", "optimizer", "restarts", "restart_jitter", "tol", "window", "progress",
     "init_params", "warm_start", "average_from", "average_tail", "loss", "guide", "warn"}
)  # fmt: skip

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
    guide = settings.pop("guide", None)
    if guide is None:  # a user's model: the paper's family where it has latent layers
        model_options = {k: v for k, v in settings.items() if k not in _PLAN_KEYS}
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
    warn = settings.pop("warn", True)
    if not isinstance(warn, bool):
        raise TypeError(f"warn must be True or False; got {warn!r}")
    average_from = _tail_start(settings, steps)
    return _Plan(name, model, guide, loss, optimizer, steps, lr, restarts, jitter, tol, window,
                 progress, init_params, settings, warm_start, average_from, warn)  # fmt: skip


def _restart_starts(plan: _Plan, seed: int, features, mdp, demos):
    """init_params for the restarts: PaperGuide's own starts when it has none."""
    if plan.init_params is None and plan.restarts > 1 and isinstance(plan.guide, PaperGuide):
        # PaperGuide initialises from the data alone: give every restart its own start.
        return plan.guide.starts(
            jax.random.PRNGKey(seed), features, mdp, demos, num=plan.restarts,
            jitter=plan.jitter, **plan.model_kwargs,
        )  # fmt: skip
    return plan.init_params
