"""Many settings at once: :func:`run_method_batch` is :func:`run_method` over a
batch of problems, fitted together by :func:`~dgpirl_ppl.inference.fit_batch`."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .. import baselines, models
from ..inference import fit_batch
from ..inference.engine.batch import per_problem_seeds
from ..mdp import TabularMDP
from ..models import deepgp
from ..models.common import check_features
from ..models.deepgp import mixed_features
from .diagnostics import episode_ends, fit_checks
from .methods import (
    RewardModel,
    _lowest_bound,
    _maxent_start,
    _reward_model,
    _selects_reward_prior,
    _to_demos,
    run_method,
)
from .settings import MIXED_FEATURES_CANDIDATES, _restart_starts, _svi_plan, binary_features

__all__ = ["run_method_batch", "common_inducing_size", "batchable"]


def batchable(method: str | Callable, options: dict[str, Any]) -> bool:
    """Whether :func:`run_method_batch` fits ``method`` as one batched program
    (the SVI-fitted methods) rather than one problem at a time (the baselines,
    the toolkit's GPIRL scheme, a fit with a posterior).

    Args:
        method: a method name of :func:`run_method` or a NumPyro model.
        options: the options the method would be run with (``hyperparameters``,
            ``posterior``, ...).

    Returns:
        bool: True for one batched program, False for one problem at a time.
    """
    if isinstance(method, str) and method in baselines.BASELINES:
        return False
    if method == "gpirl" and options.get("hyperparameters", "toolkit") == "toolkit":
        return False
    return options.get("posterior") is None


def common_inducing_size(problems: Sequence[Sequence[Any]], **model_kwargs: Any) -> int:
    """The largest inducing set :func:`~dgpirl_ppl.models.dgpirl` chooses for any problem.

    Every demonstrated state is an inducing state, so demonstration sets that
    visit different numbers of states give inducing sets of different sizes;
    padding each to this size (``inducing_size=``, inert points) gives every
    problem one shape and leaves each problem's reward as it was.

    Args:
        problems: ``(features, mdp, demos)`` triples, features (S, F).
        **model_kwargs: ``dgpirl``'s options, as the fits will get them
            (``inducing_size`` is ignored).

    Returns:
        int: the largest number K of inducing states over the problems.
    """
    kwargs = {k: v for k, v in model_kwargs.items() if k != "inducing_size"}
    return max(
        len(deepgp.configure(features, mdp, demos, **kwargs).inducing_states)
        for features, mdp, demos in problems
    )


def run_method_batch(
    method: str | Callable,
    problems: Sequence[Sequence[Any]],
    seeds: int | Sequence[int] = 0,
    *,
    devices: Sequence[Any] | str | None = None,
    block_size: int | None = None,
    lanes: int | None = None,
    **options: Any,
) -> list[RewardModel]:
    """:func:`~dgpirl_ppl.experiments.run_method` for every ``(features, mdp, demos)``.

    The probabilistic methods fitted by SVI (MaxEnt, DGP-IRL, GPIRL's
    data-driven variant, a user model with ``guide=``) run as one
    :func:`~dgpirl_ppl.inference.fit_batch` per group of problems of equal
    shape. For ``"dgpirl"`` the inducing sets are padded with inert points to
    :func:`common_inducing_size` (unless ``inducing_size`` or ``inducing`` is
    given, or the kernel is learned, where padding would not be exact), so
    demonstration sets of one size form one group; on mixed features its
    reward prior is chosen by the bound as :func:`run_method` chooses it,
    each candidate a batch (``options["reward_prior_losses"]``). The
    baselines and the
    toolkit's GPIRL scheme (its own L-BFGS) run one at a time, as does a fit
    with ``posterior=`` (see :func:`batchable`).

    Args:
        method: as for :func:`run_method`.
        problems: a sequence of ``(features, mdp, demos)``.
        seeds: one seed for all problems or one per problem (the fit's seed,
            as ``run_method(..., seed=)``).
        devices: the devices each group's blocks are spread over (``None``:
            the default device; ``"all"``: every local device), as for
            :func:`~dgpirl_ppl.inference.fit_batch`.
        block_size: the most fits one block of a group runs (``None``:
            :func:`~dgpirl_ppl.inference.fit_batch`'s default).
        lanes: how many blocks each device runs side by side (``None``:
            :func:`~dgpirl_ppl.inference.fit_batch`'s default).
        **options: as for :func:`run_method`.

    Returns:
        one :class:`RewardModel` per problem, in order; ``seconds`` is its
        share of its group's wall time.
    """
    problems = _checked_problems(problems, isinstance(method, str))
    warn = options.pop("warn", True)
    if not isinstance(warn, bool):
        raise TypeError(f"warn must be True or False; got {warn!r}")
    spread = dict(devices=devices, block_size=block_size, lanes=lanes)
    fitted = _run_batch(method, problems, seeds, spread, dict(options, warn=False))
    if warn:
        # the checks after every fit, each warning naming its problem; logged
        # episodes' checks read where each ended (terminal_reach's ends)
        name = method if isinstance(method, str) else getattr(method, "__name__", "model")
        for i, (rm, (_, mdp, demos)) in enumerate(zip(fitted, problems, strict=True)):
            who = f"run_method_batch({name!r}), problems[{i}]"
            fit_checks(rm, mdp, _to_demos(demos), ends=episode_ends(demos), who=who)
    return fitted


def _run_batch(method, problems, seeds, spread, options) -> list[RewardModel]:
    """:func:`run_method_batch` on checked problems, without the checks after the fits."""
    problems = [(f, m, _to_demos(d)) for f, m, d in problems]
    n = len(problems)
    seeds = per_problem_seeds(seeds, n)
    if not batchable(method, options):
        return [
            run_method(method, *p, seed=s, **options) for p, s in zip(problems, seeds, strict=True)
        ]
    kinds = [_kind(method, f) for f, _, _ in problems]
    if len(set(kinds)) > 1:
        # DGP-IRL's recommended structure differs on 0/1 features, and its reward
        # prior on mixed ones: a batch for each kind
        out: list[Any] = [None] * n
        for kind in dict.fromkeys(kinds):
            idx = [i for i, k in enumerate(kinds) if k == kind]
            part = _run_batch(method, [problems[i] for i in idx], [seeds[i] for i in idx],
                              spread, options)  # fmt: skip
            for i, rm in zip(idx, part, strict=True):
                out[i] = rm
        return out
    plan = _svi_plan(method, dict(options), *problems[0][:3])
    if _selects_reward_prior(plan, options, problems[0][0]):
        return _select_reward_prior_batch(problems, seeds, options, spread)
    return _fit_group(plan, problems, seeds, spread)


def _kind(method, features) -> str:
    """The kind of features that decides DGP-IRL's recommended settings."""
    if method != "dgpirl":
        return "any"
    return (
        "binary" if binary_features(features) else "mixed" if mixed_features(features) else "other"
    )


def _checked_problems(problems: Any, ours: bool) -> list[tuple[Any, Any, Any]]:
    """``problems`` as a list of ``(features, mdp, demos)``, each checked before
    any fit (the features where ``ours``, the library's methods, or where they
    are an array of 2 or 3 dimensions: a user's model may take others); errors
    name ``problems[i]``."""
    if isinstance(problems, str | bytes) or not isinstance(problems, Sequence):
        raise TypeError(
            "problems must be a sequence of (features, mdp, demos) triples; got "
            f"{type(problems).__name__}"
        )
    if len(problems) == 0:
        raise ValueError("problems is empty: give at least one (features, mdp, demos) triple")
    checked = []
    for i, p in enumerate(problems):
        if isinstance(p, str | bytes) or not isinstance(p, Sequence) or len(p) != 3:
            size = f" of length {len(p)}" if isinstance(p, Sequence) else ""
            raise ValueError(
                f"problems[{i}] must be a (features, mdp, demos) triple; got a "
                f"{type(p).__name__}{size}"
            )
        features, mdp, demos = p
        try:
            if not isinstance(mdp, TabularMDP):
                raise TypeError(f"mdp must be a TabularMDP; got {type(mdp).__name__}")
            if ours or np.ndim(features) in (2, 3):
                check_features(features, mdp)
            _to_demos(demos).validate(mdp)
        except (TypeError, ValueError) as err:
            raise type(err)(f"problems[{i}]: {err}") from None
        checked.append((features, mdp, demos))
    return checked


def _fit_group(plan, problems, seeds, spread, inits=None) -> list[RewardModel]:
    """One batched fit of ``plan`` over problems of one kind (``inits``: one
    ``init_params`` per problem, default the plan's restarts' starts)."""
    n = len(problems)
    kwargs = plan.model_kwargs
    if (
        plan.model is models.dgpirl
        and not {"inducing", "inducing_size"} & set(kwargs)
        and not kwargs.get("learn_kernel", False)
    ):
        # before the restarts' starts, which must have the padded shapes too
        kwargs = plan.model_kwargs = dict(
            kwargs, inducing_size=common_inducing_size(problems, **kwargs)
        )
    t0 = time.perf_counter()
    if inits is None:
        inits = [_restart_starts(plan, s, *p) for p, s in zip(problems, seeds, strict=True)]
    results = fit_batch(
        plan.model, plan.guide, problems,
        steps=plan.steps, optimizer=plan.optimizer, loss=plan.loss, seeds=seeds,
        restarts=plan.restarts, progress=plan.progress, tol=plan.tol, window=plan.window,
        warm_start=plan.warm_start, average_from=plan.average_from,
        pad_demonstrations=plan.pad_demonstrations, init_params=inits, model_kwargs=kwargs,
        **spread,
    )  # fmt: skip
    start_seconds = (time.perf_counter() - t0) - sum(r.seconds for r in results)
    out = []
    for (features, mdp, _), res in zip(problems, results, strict=True):
        t = time.perf_counter()
        rm = _reward_model(plan, res, features, mdp, t)
        # its share of the group's fit, of the starts, and its own prediction
        rm.seconds += res.seconds + start_seconds / n
        rm.options["batch"] = res.info["batch"]
        out.append(rm)
    return out


def _select_reward_prior_batch(problems, seeds, options, spread) -> list[RewardModel]:
    """:func:`run_method`'s choice of DGP-IRL's reward prior by the bound
    (:data:`~dgpirl_ppl.experiments.settings.MIXED_FEATURES_CANDIDATES`) over a
    batch: each candidate fitted as one batch (the authors' prior started at
    MaxEnt's rewards, fitted as one batch too), each problem keeping the fit
    whose loss ends lower; its ``seconds`` are its shares of all of them."""
    fitted: list[list[RewardModel]] = []
    maxent = None
    for factor, start in MIXED_FEATURES_CANDIDATES:
        opts = dict(options, reward_variance_factor=factor, warn=False)
        plan = _svi_plan("dgpirl", opts, *problems[0][:3])
        inits = None
        if start == "maxent":
            maxent = _run_batch("maxent", problems, seeds, spread, {"warn": False})
            inits = [
                _maxent_start(plan, first, features, mdp, demos, me.reward)
                for (features, mdp, demos), first, me in zip(problems, fitted[0], maxent,
                                                             strict=True)
            ]  # fmt: skip
        fitted.append(_fit_group(plan, problems, seeds, spread, inits))
    out = []
    for i in range(len(problems)):
        best = _lowest_bound([fits[i] for fits in fitted])
        best.seconds = sum(fits[i].seconds for fits in fitted) + (
            maxent[i].seconds if maxent else 0
        )
        out.append(best)
    return out
