"""One entry point that fits any IRL method with its recommended settings."""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from numpyro.infer.autoguide import AutoDelta, AutoLaplaceApproximation

from .. import baselines, models
from ..inference import (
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
from ..models.common import check_features, check_transfer_features
from ..models.deepgp import mixed_features
from ..models.structure import structure_of
from .diagnostics import ConvergenceWarning, episode_ends, fit_checks
from .diagnostics import as_demos as _to_demos
from .settings import (
    _GPIRL_SCHEME,
    _SVI_ONLY,
    BINARY_FEATURES_DGPIRL,
    GUIDES,
    METHODS,
    MIXED_FEATURES_CANDIDATES,
    MIXED_FEATURES_DGPIRL,
    POSTERIORS,
    _restart_starts,
    _svi_plan,
    _toolkit_gpirl_options,
    binary_features,
    check_options,
    model_option_names,
    recommended_options,
)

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
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise ValueError(f"seed must be an integer; got {seed!r}")
        if self.baseline is not None:
            raise ValueError(
                f"{self.method}: a baseline's reward is a point estimate, with no posterior "
                "to sample; the probabilistic methods (maxent, gpirl, dgpirl) can be sampled"
            )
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

    ``**options`` override the recommended settings (:data:`METHODS`; for
    ``"dgpirl"`` on 0/1 features :data:`BINARY_FEATURES_DGPIRL`, on mixed
    features :data:`MIXED_FEATURES_DGPIRL`), one key at a time. On mixed
    features DGP-IRL's reward prior is chosen by the bound unless the call sets
    ``reward_variance_factor`` or ``init_params``: it is fitted with each prior
    of :data:`~dgpirl_ppl.experiments.settings.MIXED_FEATURES_CANDIDATES` and
    the fit whose loss ends lower is kept (MaxEnt's fit for the second start and
    two fits: 1.5 to 2.5 times one fit's seconds on gymnasium's problems);
    ``options["reward_prior_losses"]`` of the result holds each loss.

    ========================  ==========================================================
    option                    what it sets (the probabilistic methods, fitted by SVI)
    ========================  ==========================================================
    ``steps``                 optimisation steps (maxent 300, gpirl and dgpirl 500)
    ``lr``                    Adam's learning rate (0.05; 0.02 for a user's AutoDelta)
    ``optimizer``             an optax transformation instead of Adam
    ``guide``                 ``"paper"``, ``"autodelta"``, ``"autonormal"``, a guide
                              class or instance (:data:`GUIDES`)
    ``loss``                  the objective (PaperBound for PaperGuide, else Trace_ELBO)
    ``restarts``              restarts, run together as one batched program
                              (:func:`~dgpirl_ppl.inference.fit_batch`), the best by
                              the loss; with PaperGuide each starts from
                              :meth:`~dgpirl_ppl.inference.PaperGuide.starts`
    ``restart_jitter``        the noise of those starts on v~ (0.5)
    ``tol``, ``window``       early stopping on the loss's relative change
    ``init_params``           starting values (a dict or a FitResult)
    ``warm_start``            the planner's warm start across steps (``"auto"``;
                              maxent 0, every size)
    ``average_from``          average the iterates from this step on
    ``average_tail``          the same as a trailing fraction of the steps
    ``pad_demonstrations``    False for a model that fixes the number of
                              demonstrations (see :func:`~dgpirl_ppl.inference.fit`)
    ``world_inputs``          one compiled program for every world of one size (True
                              for maxent; see :func:`~dgpirl_ppl.inference.fit`)
    ``progress``              a progress bar
    ``model_seed``            the model's own ``seed`` (e.g. dgpirl's random inducing
                              top-up); ``seed`` is the fit's
    any other                 the model's keyword options (``layers=(6, 4)``); for a
                              model of your own, its keyword parameters
    ========================  ==========================================================

    ``"gpirl"`` runs :func:`~dgpirl_ppl.inference.fit_gpirl` (the toolkit's
    scheme): ``steps`` is L-BFGS's ``max_iter``, ``restarts`` its
    ``initial_rewards`` (default :data:`~dgpirl_ppl.experiments.settings.GPIRL_STARTS` = 10, twice the
    toolkit's), ``tol`` its final tolerance; its own options and the gpirl
    model's pass through; SVI-only settings are refused unless
    ``hyperparameters="data"`` asks for the data-driven variant, fitted by
    SVI with the settings above. The baselines (``"mmp"``, ``"mwal"``,
    ``"learch"``) take their function's keyword options.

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
        demos: :class:`~dgpirl_ppl.mdp.Demonstrations`, an (N, T, 2) array, or
            logged :class:`~dgpirl_ppl.mdp.gymnasium.Episodes`
            (:func:`~dgpirl_ppl.mdp.gymnasium.record`'s): their demonstrations
            are fitted, and the ``"reach"`` check reads where each episode
            ended (its terminal state, not among the demonstrations).
        seed: the fit's seed.
        **options: override the recommended settings
            (:func:`recommended_options`), each its own key; the table above
            lists them. An option no part takes is refused (``TypeError``,
            listing the known ones).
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
    ends = episode_ends(demos)  # logged episodes: the checks read where each ended
    rm = _point_fit(method, features, mdp, demos, seed, dict(options, warn=warn and ends is None))
    if warn and ends is not None:
        fit_checks(rm, mdp, _to_demos(demos), ends=ends)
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
        known = model_option_names(fit_gpirl) | model_option_names(models.gpirl)
        check_options("gpirl (the toolkit's scheme)", options, known - {"seed"},
                      set(_GPIRL_SCHEME), set(_SVI_ONLY), {"progress"})  # fmt: skip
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
        check_options(method, options, model_option_names(baselines.BASELINES[method]) - {"seed"})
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
    if _selects_reward_prior(plan, options, features):
        return _select_reward_prior(options, features, mdp, demos, seed)
    return _svi_fit(plan, seed, features, mdp, demos)


def _svi_fit(plan, seed, features, mdp, demos) -> RewardModel:
    """The RewardModel of the SVI fit ``plan`` describes."""
    t0 = time.perf_counter()
    starts = _restart_starts(plan, seed, features, mdp, demos)
    settings = dict(steps=plan.steps, optimizer=plan.optimizer, loss=plan.loss,
                    restarts=plan.restarts, progress=plan.progress, tol=plan.tol,
                    window=plan.window, warm_start=plan.warm_start,
                    average_from=plan.average_from, pad_demonstrations=plan.pad_demonstrations,
                    model_kwargs=plan.model_kwargs)  # fmt: skip
    if plan.restarts > 1:
        # the restarts as one batched program (those whose shapes agree)
        result = fit_batch(plan.model, plan.guide, [(features, mdp, demos)], seeds=seed,
                           init_params=[starts], **settings)[0]  # fmt: skip
    else:
        result = fit(plan.model, plan.guide, features, mdp, demos, seed=seed, init_params=starts,
                     world_inputs=plan.world_inputs, **settings)  # fmt: skip
    return _reward_model(plan, result, features, mdp, t0)


def _selects_reward_prior(plan, options, features) -> bool:
    """Whether run_method chooses DGP-IRL's reward prior by the bound
    (:data:`MIXED_FEATURES_CANDIDATES`): mixed features, PaperGuide, and neither
    the prior's scale nor the starting values set by the call."""
    return (
        plan.model is models.dgpirl
        and isinstance(plan.guide, PaperGuide)
        and not {"reward_variance_factor", "init_params"} & set(options)
        and mixed_features(features)
    )


def _select_reward_prior(options, features, mdp, demos, seed) -> RewardModel:
    """DGP-IRL fitted with each of :data:`MIXED_FEATURES_CANDIDATES`, the fit whose
    loss ends lower kept; ``options["reward_prior_losses"]`` records every one."""
    t0 = time.perf_counter()
    fitted = []
    for factor, start in MIXED_FEATURES_CANDIDATES:
        opts = dict(options, reward_variance_factor=factor, warn=False)
        plan = _svi_plan("dgpirl", opts, features, mdp, demos)
        if start == "maxent":
            reward = _point_fit("maxent", features, mdp, demos, seed, {"warn": False}).reward
            plan.init_params = _maxent_start(plan, fitted[0], features, mdp, demos, reward)
        fitted.append(_svi_fit(plan, seed, features, mdp, demos))
    best = _lowest_bound(fitted)
    best.seconds = time.perf_counter() - t0
    if options.get("warn", True):
        fit_checks(best, mdp, demos)
    return best


def _lowest_bound(fitted: list[RewardModel]) -> RewardModel:
    """Of one fit per :data:`MIXED_FEATURES_CANDIDATES`, the one whose final loss is
    lowest, with ``options["reward_prior_losses"]`` recording every one's."""
    losses = {}
    for (factor, start), rm in zip(MIXED_FEATURES_CANDIDATES, fitted, strict=True):
        loss = float(np.asarray(rm.fit.final_losses)[rm.fit.best_restart])
        losses[f"{factor:g} from {start}"] = loss if np.isfinite(loss) else np.inf
    best = fitted[int(np.argmin(list(losses.values())))]
    best.options = dict(best.options, reward_prior_losses=losses)
    return best


def _maxent_start(plan, first: RewardModel, features, mdp, demos, reward) -> dict:
    """``init_params`` starting DGP-IRL's f-tilde at MaxEnt's ``reward`` on its
    inducing states (the model's own choice for the plan's options; zeros at the
    inert points that pad them), sized as the candidate fit ``first``'s."""
    key = f"{plan.guide.prefix}_f_loc"
    idx = np.asarray(models.deepgp.configure(features, mdp, demos, **plan.model_kwargs)
                     .inducing_states)  # fmt: skip
    start = np.zeros(np.shape(first.fit.params[key])[0])
    start[: len(idx)] = np.asarray(reward).reshape(-1)[idx]
    return {key: start}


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
        ws = plan.warm_start
        options["warm_start"] = bool(ws) if isinstance(ws, bool | np.bool_) else int(ws)
    if plan.model is models.dgpirl and options.get("reward_variance_factor") is None:
        # the model's default on these features (MIXED_FEATURES_DGPIRL on mixed ones)
        options["reward_variance_factor"] = models.deepgp.default_reward_variance_factor(features)
    rm = RewardModel(plan.name, reward, seconds, fit=result, options=options)
    if plan.warn:
        args = tuple(result.model_args or ())
        fit_checks(rm, mdp, args[2] if len(args) > 2 else None)
    return rm
