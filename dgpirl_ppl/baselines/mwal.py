"""Multiplicative weights apprenticeship learning (Syed & Schapire 2007), as the toolkit runs it.

The game (``MWAL/mwalrun.m``): the learner's reward is ``r = F w`` with ``F``
the features in [0, 1] plus a constant column and ``w`` a point of the simplex
over the *doubled* features ``[F, -F]`` folded back (``w = w_+ - w_-``), so
that weights of either sign are reachable. Each round ``t = 1..T``:

1. ``w_t = W / sum(W)``, folded;
2. the learner best-responds: greedy value iteration on ``F w_t`` and the
   discounted occupancy ``D_t`` of that plan from the uniform start
   (``standardmdpfrequency``), with feature expectations ``mu_t = F^T D_t``;
3. the adversary updates ``W_k <- W_k beta^{G_k}`` with
   ``G_k = ((1 - gamma)(mu_t,k - mu_E,k) + 2) / 4`` on the doubled
   coordinates and ``beta = 1 / (1 + sqrt(2 ln(2 F') / T))`` (``F'`` columns
   including the constant).

Syed & Schapire output the uniform mixture of the T policies. The toolkit
instead returns the single round whose feature expectations lie closest (in
Euclidean norm) to the expert's, and its reward ``F w_t``; so do we, among
the rounds whose reward is not constant (``constant_rounds="skip"``, the
default; ``"keep"`` is the published rule): a constant reward's greedy plan is
only the planner's tie-breaking (stay put), which on 8-step demonstrations can
lie closest to the expert while carrying no information (16x16 object world,
64 demonstrations, seed 0, matched visitation: EVD 34.1, the zero reward's,
against 10.7 for the closest non-constant round).

Visitation (``visitation``): the toolkit compares ``mu_E``, the expert's
discounted counts over the demonstrated horizon (8 steps in the benchmarks),
with the learner's infinite-horizon occupancy from the uniform start. The
default is that published comparison (``"toolkit"``): on the original code's
own runs (``bench/vs_original.py``: object world 32x32, binary world 16x16
and 32x32, 4/16/64 demonstrations) it is no worse than the original on all 9,
where ``"matched"`` (the learner's visitation over the demonstrations' own
horizons from their start states, the statistic ``mu_E`` is) was worse on 4
of 9, although it does better on the 16x16 reproduction sweep
(DESIGN-NOTES.md). ``visitation="toolkit", constant_rounds="keep"`` runs the
game exactly as published.

Features: the method assumes features in [0, 1] (so that ``G`` lies in
[0, 1]). The toolkit feeds it its binary features unchanged; we leave columns
already in [0, 1] unchanged too and min-max scale any other column to [0, 1]
over the training states (constant columns become 0). The scaling is folded
into the returned weights and bias, so ``predict`` takes raw features.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dgpirl_ppl.mdp import Demonstrations, TabularMDP

from .common import LinearRewardModel, VisitationMatch, check_inputs, check_positive_int

__all__ = ["mwal", "unit_scaling"]


def unit_scaling(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column ``(low, scale)`` with ``(x - low) / scale`` in [0, 1].

    Columns already within [0, 1] keep ``low = 0, scale = 1`` (the toolkit's
    binary features pass unchanged); the others are min-max scaled, constant
    ones mapped to 0.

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
) -> LinearRewardModel:
    """Multiplicative weights apprenticeship learning, the toolkit's variant.

    Args:
        features: (S, F) state features (scaled into [0, 1] where needed; a
            constant column is appended, as the toolkit's ``all_features``).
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
            ``"normalized"``: ``None``/``"uniform"`` (the toolkit),
            ``"empirical"`` or an (S,) array.

    Returns:
        :class:`~dgpirl_ppl.baselines.common.LinearRewardModel` whose reward is
        ``F w_t`` of the round closest to the expert's feature expectations
        (among the rounds with a non-constant reward, unless ``"keep"``),
        expressed over the raw features (``weights``, ``bias``); ``info``
        holds ``round`` (that round, 0-based), ``feature_gap`` (T,) the
        distances ``||mu_t - mu_E||``, ``weights_path`` (T, F+1) the folded
        simplex weights over the scaled features and constant, ``beta``,
        ``low`` and ``scale`` (the feature scaling).
    """
    x = check_inputs(features, mdp, demos, seed)
    iterations = check_positive_int("iterations", iterations)
    if constant_rounds not in ("skip", "keep"):
        raise ValueError(f"constant_rounds must be 'skip' or 'keep'; got {constant_rounds!r}")
    S, A = mdp.num_states, mdp.num_actions
    match = VisitationMatch(mdp, demos, visitation, start)
    gamma = mdp.discount

    low, scale = unit_scaling(x)
    fb = np.hstack([(x - low) / scale, np.ones((S, 1))])  # (S, F+1) in [0, 1]
    k = fb.shape[1]
    mu_e = fb.T @ match.expert  # (F+1,)

    beta = 1.0 / (1.0 + np.sqrt(2.0 * np.log(2 * k) / iterations))
    log_w = np.zeros(2 * k)  # log W, W = 1 initially
    weights_path, feature_gap, varies = [], [], []
    for t in range(iterations):
        p = np.exp(log_w - log_w.max())
        p /= p.sum()
        w = p[:k] - p[k:]
        r_t = fb @ w
        _, _, d = match.plan(np.broadcast_to(r_t[:, None], (S, A)))
        diff = fb.T @ d - mu_e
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
    best = int(np.argmin(gaps))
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
    )
