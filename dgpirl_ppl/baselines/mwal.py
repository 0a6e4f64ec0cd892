"""Multiplicative weights apprenticeship learning (Syed & Schapire 2007), as the toolkit runs it.

The game (``MWAL/mwalrun.m``): the learner's reward is ``r = F w`` with ``F``
the features plus a constant column (the toolkit's ``all_features``: its
``feature_data.splittable`` as given, then ``ones``) and ``w`` a point of the
simplex over the *doubled* features ``[F, -F]`` folded back
(``w = w_+ - w_-``), so that weights of either sign are reachable. Each round
``t = 1..T`` (``T = 50``):

1. ``w_t = W / sum(W)``, folded (round 1: ``W = 1``, so ``w_1 = 0``);
2. the learner best-responds: the toolkit's value iteration on ``F w_t``
   (``stdvalueiteration``: from ``V = 0`` until ``max|V_{k+1} - V_k| < 1e-4``,
   then the greedy action of that ``V``, the first on ties; ``tol``) and the
   discounted occupancy ``D_t`` of that plan from the uniform start
   (``standardmdpfrequency``), with feature expectations ``mu_t = F^T D_t``;
3. the adversary updates ``W_k <- W_k beta^{G_k}`` with
   ``G_k = ((1 - gamma)(mu_t,k - mu_E,k) + 2) / 4`` on the doubled
   coordinates and ``beta = 1 / (1 + sqrt(2 ln(2 F') / T))`` (``F'`` columns
   including the constant).

Features are used as given (``scaling="none"``, the default), as the toolkit
does: it neither scales nor clips them, so on features outside [0, 1] (object
world's continuous distances, up to 13.4 on 32x32) ``G`` leaves [0, 1],
which Syed & Schapire's analysis assumes, and the game runs all the same.
``scaling="unit"`` min-max scales every column not already in [0, 1] over the
training states first (:func:`unit_scaling`; folded into the returned weights
and bias, so ``predict`` takes raw features): not the toolkit's game, and on
the original code's object world 32x32 runs it learns a different reward.

The planner's tolerance matters: where the rewards of neighbouring states
differ by less than the 1e-4 stopping tolerance (binary world, whose learned
weights are about 1e-3), the toolkit's greedy plan is that of the truncated
value iteration, not of the converged values, and so is the rest of the game.
The default ``tol=1e-4`` runs the toolkit's; with it the reward learned on
every MWAL run of the original code in ``bench/data/runs`` (binary world
16x16 and 32x32, object world 32x32, 4/16/64 demonstrations) equals the
original's ``r_learned`` to 1e-10 of its largest magnitude, on the training
and the transfer worlds (``tests/baselines/test_mwal_original.py``).

Syed & Schapire output the uniform mixture of the T policies. The toolkit
instead returns the single round whose feature expectations lie closest (in
Euclidean norm, the first on ties) to the expert's, and its reward ``F w_t``
(also what ``mwaltransfer`` applies to new features); so do we, among the
rounds whose reward is not constant (``constant_rounds="skip"``, the default;
``"keep"`` is the published rule, and the two agree unless the closest round
has a constant reward, as on none of the original's runs): a constant
reward's greedy plan is only the planner's tie-breaking (stay put), which on
8-step demonstrations can lie closest to the expert while carrying no
information (16x16 object world, 64 demonstrations, seed 0, matched
visitation: EVD 34.1, the zero reward's, against 10.7 for the closest
non-constant round).

Visitation (``visitation``): the toolkit compares ``mu_E``, the expert's
discounted counts over the demonstrated horizon (8 steps in the benchmarks)
summed over the demonstrations and divided by their number, with the
learner's infinite-horizon occupancy from the uniform start. The default is
that published comparison (``"toolkit"``); ``"matched"`` (the learner's
visitation over the demonstrations' own horizons from their start states, the
statistic ``mu_E`` is) and ``"normalized"`` are alternatives
(DESIGN-NOTES.md, "Baselines"). ``constant_rounds="keep"`` with the other
defaults runs the game exactly as published.

State-action features ``F(s, a)`` (S, A, F) (a state-action reward (S, A)):
the learner best-responds to ``r_t(s, a) = F(s, a) w_t`` and the feature
expectations on both sides are over state-action visitations, ``mu_t =
sum_{s,a} D_t(s) pi_t(a|s) F(s, a)`` and ``mu_E = sum_{s,a} mu_E(s, a) F(s,
a)``; the game is otherwise unchanged (``G`` stays in [0, 1] for features in
[0, 1]: the state-action occupancy has the state occupancy's mass).
``scaling="unit"`` scales each column over all S * A pairs.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from dgpirl_ppl.mdp import Demonstrations, TabularMDP, value_iteration

from .common import (
    LinearRewardModel,
    MatchedVisitation,
    VisitationMatch,
    check_inputs,
    check_positive_int,
    feature_expectations,
    planner_dtype,
    policy_occupancy,
)

__all__ = ["SCALINGS", "TOOLKIT_TOL", "mwal", "unit_scaling"]

#: Feature scalings of :func:`mwal`: ``"none"`` (the toolkit: features as
#: given) or ``"unit"`` (min-max into [0, 1], :func:`unit_scaling`).
SCALINGS = ("none", "unit")

#: The toolkit's value-iteration stopping tolerance (``stdvalueiteration``:
#: iterate while ``max|V_{k+1} - V_k| >= 1e-4``).
TOOLKIT_TOL = 1e-4


def unit_scaling(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column ``(low, scale)`` with ``(x - low) / scale`` in [0, 1] (``scaling="unit"``).

    Columns already within [0, 1] keep ``low = 0, scale = 1``; the others are
    min-max scaled, constant ones mapped to 0. Not the toolkit's: it uses the
    features as given.

    Args:
        x: (S, F) features.

    Returns:
        ``low`` (F,), ``scale`` (F,) positive.
    """
    lo, hi = x.min(axis=0), x.max(axis=0)
    inside = (lo >= 0.0) & (hi <= 1.0)
    low = np.where(inside, 0.0, lo)
    scale = np.where(inside, 1.0, np.where(hi > lo, hi - lo, 1.0))
    return low, scale


def mwal(
    features: Any,
    mdp: TabularMDP,
    demos: Demonstrations,
    *,
    seed: int = 0,
    iterations: int = 50,
    visitation: str = "toolkit",
    constant_rounds: str = "skip",
    start: Any = None,
    scaling: str = "none",
    tol: float = TOOLKIT_TOL,
) -> LinearRewardModel:
    """Multiplicative weights apprenticeship learning, the toolkit's variant.

    Args:
        features: (S, F) state features (a constant column is appended, as
            the toolkit's ``all_features``), or (S, A, F) state-action
            features for a state-action reward (S, A) (see the module notes).
        mdp: the training MDP.
        demos: the expert's demonstrations.
        seed: recorded only; the method is deterministic.
        iterations: T, the rounds of the game (toolkit: 50); also sets beta.
        visitation: ``"toolkit"`` (default, as published), ``"matched"``
            (the learner's visitation over the demonstrations' horizons from
            their start states) or ``"normalized"``; see
            :data:`~dgpirl_ppl.baselines.common.VISITATIONS` and the module notes.
        constant_rounds: ``"skip"`` (default: a round whose reward is
            constant is never returned, unless every round's is) or
            ``"keep"`` (the toolkit's rule).
        start: the learner's start distribution for ``"toolkit"`` and
            ``"normalized"``: ``None`` (the MDP's ``start`` where it has one,
            else uniform, the toolkit's), ``"uniform"``, ``"empirical"`` or an
            (S,) array.
        scaling: ``"none"`` (default, the toolkit: the features as given) or
            ``"unit"`` (columns outside [0, 1] min-max scaled first,
            :func:`unit_scaling`); :data:`SCALINGS`.
        tol: the learner's value-iteration stopping tolerance on
            ``max|V_{k+1} - V_k|`` (default :data:`TOOLKIT_TOL`, the
            toolkit's 1e-4; the module notes say why it matters).

    Returns:
        :class:`~dgpirl_ppl.baselines.common.LinearRewardModel` whose reward is
        ``F w_t`` of the round closest to the expert's feature expectations
        (among the rounds with a non-constant reward, unless ``"keep"``),
        expressed over the raw features (``weights``, ``bias``); ``info``
        holds ``round`` (that round, 0-based), ``feature_gap`` (T,) the
        distances ``||mu_t - mu_E||``, ``weights_path`` (T, F+1) the folded
        simplex weights over the (scaled) features and constant, ``beta``,
        ``low`` and ``scale`` (the feature scaling: 0 and 1 for ``"none"``).
    """
    x = check_inputs(features, mdp, demos, seed)
    iterations = check_positive_int("iterations", iterations)
    if constant_rounds not in ("skip", "keep"):
        raise ValueError(f"constant_rounds must be 'skip' or 'keep'; got {constant_rounds!r}")
    if not isinstance(scaling, str) or scaling not in SCALINGS:
        raise ValueError(f"scaling must be one of {SCALINGS}; got {scaling!r}")
    if isinstance(tol, bool) or not isinstance(tol, int | float | np.floating | np.integer):
        raise ValueError(f"tol must be a positive number; got {tol!r}")
    tol = float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive number; got {tol!r}")
    S, A = mdp.num_states, mdp.num_actions
    state_action = x.ndim == 3
    match = VisitationMatch(mdp, demos, visitation, start, state_action=state_action)
    matched = MatchedVisitation(mdp, demos) if visitation == "matched" else None
    gamma = mdp.discount

    if scaling == "unit":
        low, scale = unit_scaling(x.reshape(-1, x.shape[-1]))
    else:
        low, scale = np.zeros(x.shape[-1]), np.ones(x.shape[-1])
    # (S, F+1), or (S, A, F+1) for state-action features
    fb = np.concatenate([(x - low) / scale, np.ones(x.shape[:-1] + (1,))], axis=-1)
    k = fb.shape[-1]
    mu_e = feature_expectations(fb, match.expert)  # (F+1,)
    dtype = planner_dtype()

    beta = 1.0 / (1.0 + np.sqrt(2.0 * np.log(2 * k) / iterations))
    log_w = np.zeros(2 * k)  # log W, W = 1 initially
    weights_path, feature_gap, varies = [], [], []
    for t in range(iterations):
        p = np.exp(log_w - log_w.max())
        p /= p.sum()
        w = p[:k] - p[k:]
        r_t = fb @ w
        r_sa = r_t if state_action else np.broadcast_to(r_t[:, None], (S, A))
        sol = value_iteration(mdp, jnp.asarray(r_sa, dtype), tol=tol)
        policy = np.asarray(sol.policy, dtype=np.float64)
        d = matched(policy) if matched is not None else policy_occupancy(mdp, policy, match.start)
        if state_action:
            d = d[:, None] * policy  # the (S, A) state-action visitation
        diff = feature_expectations(fb, d) - mu_e
        weights_path.append(w)
        feature_gap.append(float(np.linalg.norm(diff)))
        varies.append(bool(np.ptp(r_t) > 1e-12))
        if t < iterations - 1:
            g = ((1.0 - gamma) * np.concatenate([diff, -diff]) + 2.0) / 4.0
            log_w += np.log(beta) * g  # W_k <- W_k * beta^G_k, in logs

    gaps = np.asarray(feature_gap)
    if constant_rounds == "skip":
        # A constant reward (round 0's folded weights are exactly 0) has no plan of
        # its own: its greedy "response" is the planner's tie-breaking rule (stay),
        # which can sit closest to short demonstrations while learning nothing.
        if any(varies):
            gaps = np.where(varies, gaps, np.inf)
    best = int(np.argmin(gaps))  # the first of equal distances, as the toolkit's strict "<"
    w = weights_path[best]
    # r = ((x - low) / scale) @ w[:-1] + w[-1], written over the raw features.
    weights = w[:-1] / scale
    bias = float(w[-1] - low @ weights)
    info = dict(
        round=best,
        feature_gap=np.asarray(feature_gap),
        weights_path=np.asarray(weights_path),
        beta=float(beta),
        low=low,
        scale=scale,
        scaling=scaling,
        tol=tol,
        visitation=visitation,
        constant_rounds=constant_rounds,
        seed=int(seed),
    )
    return LinearRewardModel(
        weights=weights,
        bias=bias,
        reward=x @ weights + bias,
        iterations=iterations,
        info=info,
        method="mwal",
        num_actions=A if state_action else None,
    )
