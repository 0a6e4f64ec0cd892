"""Maximum margin planning (Ratliff, Bagnell & Zinkevich 2006), the toolkit's QP.

Levine's toolkit (``MMP/mmprun.m``) hands CVX the quadratic program

.. math::

    \\min_{\\theta, V, \\xi}\\ \\tfrac{\\lambda}{2} \\lVert \\theta \\rVert^2 + \\xi
    \\quad \\text{s.t.} \\quad
    \\xi \\ge \\tfrac{1}{S} \\textstyle\\sum_s V(s) - \\theta^\\top F^\\top \\mu_E,
    \\qquad
    V(s) \\ge F(s)^\\top \\theta + L(s, a) + \\gamma\\, E[V(s') | s, a]
    \\ \\ \\forall s, a,

with ``F`` the state features plus a constant column, ``lambda = 1``,
``mu_E`` the expert's discounted state-action visitation and ``L`` the
structured loss (the fraction of demonstrated visits of ``s`` where the expert
did not take ``a``). The smallest feasible ``V`` is the optimal value of the
loss-augmented reward ``F theta + L``, so the program is the structured hinge

.. math::

    J(\\theta) = \\tfrac{\\lambda}{2} \\lVert\\theta\\rVert^2
    + \\max_{D \\in \\mathcal{D}} D^\\top (F\\theta + L) - \\theta^\\top F^\\top \\mu_E,

``D`` ranging over discounted occupancy measures from the uniform start. We
solve it without a QP solver through its dual, a concave quadratic over the
occupancy polytope,

.. math::

    g(D) = D^\\top L - \\tfrac{1}{2\\lambda} \\lVert F^\\top D - F^\\top \\mu_E \\rVert^2,
    \\qquad \\theta(D) = (F^\\top \\mu_E - F^\\top D) / \\lambda,

by fully corrective Frank-Wolfe. The linear oracle is greedy value iteration
on the loss-augmented reward ``F theta(D) + L`` (the loss-augmented planning
step of subgradient MMP); each new plan's vertex joins a list and the dual is
re-maximised over their hull (accelerated projected gradient on the simplex
of their weights). ``J(theta(D)) - g(D)`` is both the Frank-Wolfe gap and the
duality gap, so the loop stops at a certified relative gap ``tol``; at the
optimum this is the toolkit's QP solution. The returned weights are the
primal iterate with the smallest ``J``. For comparison, the subgradient step
``theta <- theta - eta_t (lambda theta + F^T D_hat - F^T mu_E)`` with
``eta_t = 1/(lambda t)`` is plain Frank-Wolfe with step ``1/t``; it needs
thousands of planning calls for the accuracy reached here in tens.

State-action features ``F(s, a)`` (S, A, F): the constraint reads
``V(s) >= F(s, a)^T theta + L(s, a) + gamma E[V(s') | s, a]`` and the
margin term ``theta^T sum_{s,a} mu_E(s, a) F(s, a)``, so ``D`` ranges over
state-action occupancy measures ``D(s, a) = D(s) pi(a|s)`` and ``F^T D`` is
``sum_{s,a} D(s, a) F(s, a)``; the loss-augmented plan is on ``F(s, a)
theta + L(s, a)``, and everything else is as above (a constant column is
appended per pair). The reward is (S, A).

Departure from the toolkit (``visitation``): the toolkit's ``mu_E`` counts the
expert over the demonstrated horizon (mass ``sum_t gamma^t``, 5.7 for 8
steps at 0.9) while ``D`` has mass ``1/(1-gamma)``; every feature with a
positive mean then looks over-visited by the learner and gets a negative
weight. By default (``"normalized"``) ``mu_E`` is rescaled to mass
``1/(1-gamma)``; ``visitation="toolkit"`` solves the QP exactly as published
(the tests check it against a generic QP solver).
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
)

__all__ = ["mmp"]


def mmp(
    features: Any,
    mdp: TabularMDP,
    demos: Demonstrations,
    *,
    seed: int = 0,
    iterations: int = 200,
    regularization: float = 1.0,
    tol: float = 1e-3,
    visitation: str = "normalized",
    start: Any = None,
) -> LinearRewardModel:
    """Maximum margin planning: the toolkit's QP, solved by Frank-Wolfe on its dual.

    Args:
        features: (S, F) state features (a constant column is appended, as the
            toolkit's ``all_features`` option does), or (S, A, F) state-action
            features for a state-action reward (S, A) (see the module notes).
        mdp: the training MDP.
        demos: the expert's demonstrations.
        seed: recorded only; the method is deterministic.
        iterations: the most Frank-Wolfe steps (each one greedy planning call).
        regularization: lambda, the weight of ``||theta||^2 / 2`` (toolkit: 1).
        tol: stop when the duality gap is at most ``tol * max(1, |J|)``.
        visitation: ``"normalized"`` (default: ``mu_E`` rescaled to the
            learner's mass ``1/(1-gamma)``) or ``"toolkit"`` (``mu_E`` as
            published); see :data:`~dgpirl_ppl.baselines.common.VISITATIONS`.
        start: the start distribution of the margin term: ``None`` (the MDP's
            ``start`` where it has one, else uniform, the toolkit's ``sum(V)/S``),
            ``"uniform"``, ``"empirical"`` or an (S,) array.

    Returns:
        :class:`~dgpirl_ppl.baselines.common.LinearRewardModel` with the
        feature weights, the constant-column weight as ``bias`` and the reward
        ``features @ weights + bias``; ``info`` holds ``objective`` (J at the
        returned weights), ``gap`` (a certified bound on ``objective - min
        J``), ``converged``, and per step ``objective_path`` and ``gap_path``
        (the Frank-Wolfe gaps).
    """
    x = check_inputs(features, mdp, demos, seed)
    iterations = check_positive_int("iterations", iterations)
    regularization = float(regularization)
    if not np.isfinite(regularization) or regularization <= 0:
        raise ValueError(f"regularization must be positive; got {regularization}")
    tol = float(tol)
    if not np.isfinite(tol) or tol < 0:
        raise ValueError(f"tol must be non-negative; got {tol}")
    if visitation == "matched":
        raise ValueError(
            "visitation must be 'normalized' or 'toolkit' for mmp: its margin is the "
            "loss-augmented value from `start`, an infinite-horizon quantity"
        )
    state_action = x.ndim == 3
    match = VisitationMatch(mdp, demos, visitation, start, state_action=state_action)
    S, A = mdp.num_states, mdp.num_actions
    d0 = match.start
    lam = regularization

    # (S, F+1), or (S, A, F+1) for state-action features: the toolkit's constant column
    fb = np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)
    f_mu = feature_expectations(fb, match.expert)  # (F+1,)
    loss = expert_loss(demos, S, A)  # (S, A)

    def oracle(theta):
        """Loss-augmented greedy plan: J(theta), the plan, and its vertex (D.L, F^T D)."""
        reward = fb @ theta if state_action else (fb @ theta)[:, None]
        v, policy, d = match.plan(reward + loss)
        objective = 0.5 * lam * theta @ theta + d0 @ v - theta @ f_mu
        if state_action:  # d is the (S, A) state-action occupancy
            vertex = np.concatenate([[np.sum(d * loss)], feature_expectations(fb, d)])
        else:
            vertex = np.concatenate([[d @ np.sum(policy * loss, axis=1)], fb.T @ d])
        return objective, np.argmax(policy, axis=1).tobytes(), vertex

    # The dual iterate D is a convex combination of vertices (occupancies of
    # deterministic plans); only (D.L, F^T D) enter g, theta(D) and the gap, so
    # a vertex is stored as that (F+2,) row, keyed by its plan.
    _, key, vertex = oracle(np.zeros(fb.shape[-1]))
    keys, vertices, alpha = [key], [vertex], np.ones(1)
    best = (np.inf, None)
    objective_path, gap_path = [], []
    converged = False
    for _ in range(iterations):
        point = alpha @ np.asarray(vertices)
        theta = (f_mu - point[1:]) / lam
        objective, key, vertex = oracle(theta)
        # The dual's gradient in (D.L, F^T D) is (1, theta); its product with
        # (vertex - D) is the Frank-Wolfe gap, equal to J(theta) - g(D).
        gap = max((vertex - point) @ np.concatenate([[1.0], theta]), 0.0)
        objective_path.append(objective)
        gap_path.append(gap)
        if objective < best[0]:
            best = (objective, theta)
        if gap <= tol * max(1.0, abs(objective)):
            converged = True
            break
        if key not in keys:
            keys.append(key)
            vertices.append(vertex)
            alpha = np.append(alpha, 0.0)
        # Fully corrective step: re-solve the dual over the hull of the plans found.
        alpha = _simplex_dual(np.asarray(vertices), f_mu, lam, alpha, 0.01 * gap)

    objective, theta = best
    weights, bias = theta[:-1].copy(), float(theta[-1])
    # g(D) = J(theta(D)) - gap at the last iterate bounds min J from below.
    certified = objective - (objective_path[-1] - gap_path[-1])
    info = dict(
        objective=float(objective),
        gap=float(max(certified, 0.0)),
        converged=converged,
        objective_path=np.asarray(objective_path),
        gap_path=np.asarray(gap_path),
        regularization=lam,
        visitation=visitation,
        seed=int(seed),
    )
    return LinearRewardModel(
        weights=weights,
        bias=bias,
        reward=x @ weights + bias,
        iterations=len(gap_path),
        info=info,
        method="mmp",
        num_actions=A if state_action else None,
    )


def _project_simplex(v: np.ndarray) -> np.ndarray:
    """Euclidean projection of (K,) ``v`` onto the probability simplex."""
    u = np.sort(v)[::-1]
    cumulative = np.cumsum(u) - 1.0
    k = np.flatnonzero(u - cumulative / np.arange(1, v.size + 1) > 0)[-1]
    return np.maximum(v - cumulative[k] / (k + 1), 0.0)


def _simplex_dual(vertices, f_mu, lam, alpha, tol, max_iter=1000):
    """Maximise g over convex combinations of ``vertices`` by accelerated projected gradient.

    Args:
        vertices: (K, F+2) rows ``(D_k . L, F^T D_k)``.
        f_mu: (F+1,) expert feature expectations.
        lam: the regularisation weight.
        alpha: (K,) warm start on the simplex.
        tol: stop once the Frank-Wolfe gap over the hull is at most this.
        max_iter: the most accelerated steps.

    Returns:
        (K,) simplex weights.
    """
    ell, phi = vertices[:, 0], vertices[:, 1:]
    lipschitz = max(np.linalg.norm(phi, 2) ** 2 / lam, 1e-300)
    x, y, t = alpha, alpha, 1.0
    for i in range(max_iter):
        if i % 10 == 0:
            grad = ell - phi @ (phi.T @ x - f_mu) / lam
            if grad.max() - grad @ x <= tol:
                break
        grad = ell - phi @ (phi.T @ y - f_mu) / lam  # ascent direction of g at y
        x_new = _project_simplex(y + grad / lipschitz)
        t_new = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        y = x_new + (t - 1.0) / t_new * (x_new - x)
        x, t = x_new, t_new
    return x
