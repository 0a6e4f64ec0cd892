"""LEARCH (Ratliff, Silver & Bagnell 2009), the toolkit's log-linear variant.

LEARCH learns a positive cost ``c(s) = exp(z(s))`` with log-cost
``z = F w`` linear in the features (``LEARCH/learchrun.m`` with
``function = 'linear'``; no constant column there, a constant in ``z`` only
rescales every cost). Each iteration ``t = 1..T``:

1. loss-augmented planning: greedy value iteration on the reward
   ``-exp(z(s)) + L(s, a)`` (``L`` the structured loss, the fraction of
   demonstrated visits of ``s`` where the expert did not take ``a``), and the
   plan's discounted occupancy ``mu_S`` from the uniform start;
2. the parametric gradient ``g = F^T (mu_E - mu_S) + 0.1 sign(w)`` (``mu_E`` the
   expert's discounted state visitation; the second term an L1 pull to 0);
3. the exponentiated-functional-gradient step in the log-cost, preconditioned
   by ``C = F^T diag(mu_E + mu_S) F``: ``w <- w - alpha_t C^+ g`` with
   ``alpha_t = 0.1 / (t + 10)``, i.e. ``c <- c * exp(-alpha_t F C^+ g)``.

We take the minimum-norm least-squares solution of ``C d = g`` (through the
eigendecomposition of the symmetric ``C``) where the toolkit calls MATLAB's
``lscov``; the two agree whenever ``C`` has full rank (features never visited
by either side make it singular). The reward returned, for the training
world and on transfer, is the toolkit's ``-exp(z - max z + log 10)``: costs
normalised so that the largest is 10 in each world (``link = "neg_exp"``; the
greedy plan does not depend on that scale).

Visitation (``visitation``): the toolkit's ``mu_E`` covers the demonstrated
horizon only (mass ``sum_t gamma^t``) while ``mu_S`` has mass ``1/(1-gamma)``.
The default is that published comparison (``"toolkit"``), which reproduces
the original's EVD to the digit on all 9 of its runs in
``bench/vs_original.py``; ``"normalized"`` rescales ``mu_E`` to the learner's
mass, and was worse than the original on 6 of those 9 runs.

State-action features ``F(s, a)`` (S, A, F): the cost is per pair, ``c(s,
a) = exp(F(s, a) w)``, the loss-augmented plan is on ``-c(s, a) + L(s, a)``,
and ``mu_E``, ``mu_S`` are the state-action visitations (the expert's
``mu_E(s, a)``, the plan's ``D(s) pi(a|s)``): ``g = sum_{s,a} (mu_E - mu_S)(s,
a) F(s, a) + 0.1 sign(w)`` and ``C = sum_{s,a} (mu_E + mu_S)(s, a) F(s, a)
F(s, a)^T``, the functional gradient of the same objective over the S * A
pairs. The reward is ``-10 exp(z - max z)`` over all pairs, (S, A).

Not implemented: the toolkit's nonlinear variants, which every 10th iteration
add a decision tree (``'dtree'``) or a logistic regression (``'logistic'``) of
``[mu_S > mu_E]`` as a new feature; their reward would not be linear in the
given features.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dgpirl_ppl.mdp import Demonstrations, TabularMDP

from .common import (
    LinearRewardModel,
    VisitationMatch,
    check_inputs,
    check_positive_int,
    expert_loss,
    feature_expectations,
    link_reward,
)

__all__ = ["learch"]


def learch(
    features: Any,
    mdp: TabularMDP,
    demos: Demonstrations,
    *,
    seed: int = 0,
    iterations: int = 150,
    rate: float = 0.1,
    decay: float = 10.0,
    l1: float = 0.1,
    visitation: str = "toolkit",
    start: Any = None,
) -> LinearRewardModel:
    """LEARCH with a log-linear cost, the toolkit's ``learchrun`` (linear).

    Args:
        features: (S, F) state features, or (S, A, F) state-action features
            for a state-action reward (S, A) (see the module notes).
        mdp: the training MDP.
        demos: the expert's demonstrations.
        seed: recorded only; the method is deterministic.
        iterations: T, the planning steps (toolkit: 150).
        rate: the step-size numerator (toolkit: 0.1).
        decay: the step-size offset ``m``, ``alpha_t = rate / (t + m)``
            (toolkit: 10).
        l1: the weight of the ``sign(w)`` term of the gradient (toolkit: 0.1).
        visitation: ``"toolkit"`` (default, as published), ``"normalized"``
            (``mu_E`` rescaled to the learner's mass ``1/(1-gamma)``) or
            ``"matched"``; see :data:`~dgpirl_ppl.baselines.common.VISITATIONS`.
        start: the learner's start distribution for ``"toolkit"`` and
            ``"normalized"``: ``None`` (the MDP's ``start`` where it has one,
            else uniform, the toolkit's), ``"uniform"``, ``"empirical"`` or an
            (S,) array.

    Returns:
        :class:`~dgpirl_ppl.baselines.common.LinearRewardModel` with the
        log-cost weights ``w``, ``bias`` 0, ``link = "neg_exp"`` and the
        reward ``-10 exp(z - max z)``, ``z = features @ w``; ``info`` holds
        ``visitation_gap`` (T,) ``sum_s |mu_E - mu_S|`` per iteration and
        ``weights_path`` (T+1, F).
    """
    x = check_inputs(features, mdp, demos, seed)
    iterations = check_positive_int("iterations", iterations)
    for name, value, positive in (("rate", rate, True), ("decay", decay, False), ("l1", l1, False)):
        value = float(value)
        if not np.isfinite(value) or value < 0 or (positive and value == 0):
            raise ValueError(
                f"{name} must be {'positive' if positive else 'non-negative'}; got {value}"
            )
    rate, decay, l1 = float(rate), float(decay), float(l1)
    S, A = mdp.num_states, mdp.num_actions
    state_action = x.ndim == 3
    match = VisitationMatch(mdp, demos, visitation, start, state_action=state_action)
    mu_e = match.expert  # (S,), or (S, A) for state-action features
    loss = expert_loss(demos, S, A)  # (S, A)
    points = x.reshape(-1, x.shape[-1])  # (S, F) or (S * A, F)
    w = np.zeros(x.shape[-1])
    weights_path, gaps = [w.copy()], []
    for t in range(1, iterations + 1):
        z = x @ w
        cost = np.exp(z) if state_action else np.exp(z)[:, None]
        _, _, mu_s = match.plan(loss - cost)
        gaps.append(float(np.abs(mu_e - mu_s).sum()))
        g = feature_expectations(x, mu_e - mu_s) + l1 * np.sign(w)
        c = (points * (mu_e + mu_s).reshape(-1)[:, None]).T @ points
        step = _pinv_solve(c, g)
        w = w - rate / (t + decay) * step
        weights_path.append(w.copy())

    info = dict(
        visitation_gap=np.asarray(gaps),
        weights_path=np.asarray(weights_path),
        rate=rate,
        decay=decay,
        l1=l1,
        visitation=visitation,
        seed=int(seed),
    )
    return LinearRewardModel(
        weights=w,
        bias=0.0,
        reward=link_reward(x @ w, "neg_exp"),
        iterations=iterations,
        info=info,
        link="neg_exp",
        method="learch",
        num_actions=A if state_action else None,
    )


def _pinv_solve(c: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Minimum-norm least-squares solution of ``c d = g`` for symmetric PSD (F, F) ``c``.

    Eigenvalues below ``F * eps * max eigenvalue`` count as zero (``lstsq``'s
    default cut-off).
    """
    eigval, eigvec = np.linalg.eigh(c)
    cutoff = c.shape[0] * np.finfo(np.float64).eps * max(eigval.max(initial=0.0), 0.0)
    keep = eigval > cutoff
    return eigvec[:, keep] @ ((eigvec[:, keep].T @ g) / eigval[keep])
