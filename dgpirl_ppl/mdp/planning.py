"""Planning in tabular MDPs: soft and greedy value iteration, policy evaluation, occupancy.

Soft value iteration (the MaxEnt-IRL planner, the toolkit's
``linearvalueiteration``) solves

.. math::

    Q(s, a) = r(s, a) + \\gamma \\sum_k P_k(s, a) V(succ_k(s, a)), \\qquad
    V(s) = \\log \\sum_a \\exp Q(s, a),

and the soft policy is :math:`\\pi(a|s) = \\exp(Q(s, a) - V(s))`. The fixed
point is solved and differentiated implicitly in :mod:`.soft` (one linear solve
per derivative, no unrolling), so ``jax.grad``, ``jax.jvp`` and ``jax.hessian``
work and memory does not grow with the number of iterations.

Every solver stops at a stated tolerance on ``max|V_{k+1} - V_k|``. A solve that
hits ``max_iter`` first is flagged (``Solution.converged``) and reported with a
:class:`ConvergenceWarning`, also from inside ``jit``: an unconverged answer is
never passed off silently. Inside a :func:`convergence_reports` block (``fit``'s
compiled steps) the report is handed to the block, which carries it out of the
program as an output, and the caller warns on the host; elsewhere inside
``jit`` it goes through a host callback (``jax.debug.callback``), which keeps
the program out of JAX's persistent compilation cache. That machinery is in
:mod:`.reports`.
"""

from __future__ import annotations

import contextlib
import threading
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .checks import (
    check_mdp,
    check_policy,
    check_reward,
    check_start,
    default_start,
    is_tracer,
    solver_options,
)
from .reports import (
    _REPORTS,
    SOLVERS,
    ConvergenceWarning,
    SolveReport,
    _convergence_check,
    _warn_unconverged,
    convergence_reports,
    summarize_reports,
    warn_unconverged,
)
from .soft import policy_operator, pull, push, soft_values
from .solvers import contraction_solve
from .tabular import TabularMDP

__all__ = [
    "ConvergenceWarning",
    "SOLVERS",
    "SolveReport",
    "Solution",
    "convergence_reports",
    "soft_value_iteration",
    "value_iteration",
    "policy_value",
    "occupancy",
    "state_action_reward",
    "summarize_reports",
    "warm_starts",
    "warn_unconverged",
]

#: Anderson memory used by the soft solves (0 turns acceleration off).
ANDERSON_MEMORY = 5


class Solution(NamedTuple):
    """The result of a planner.

    Attributes:
        q: (S, A) state-action values.
        v: (S,) state values.
        log_policy: (S, A) log action probabilities (greedy: 0 and -inf).
        converged: () bool, whether the tolerance was reached.
        iterations: () int, iterations used.
        residual: () float, the last ``max|V_{k+1} - V_k|``.
    """

    q: jax.Array
    v: jax.Array
    log_policy: jax.Array
    converged: jax.Array
    iterations: jax.Array
    residual: jax.Array

    @property
    def policy(self) -> jax.Array:
        """(S, A) action probabilities ``exp(log_policy)``."""
        return jnp.exp(self.log_policy)

    @property
    def action(self) -> jax.Array:
        """(S,) the most probable action per state (first index on ties)."""
        return jnp.argmax(self.log_policy, axis=-1)


def _report(sol: Solution, what: str) -> None:
    """Warn when a solve did not converge: eagerly, through the active
    :func:`convergence_reports` block, or from inside jit by a host callback."""
    flags = (sol.converged, sol.iterations, sol.residual)
    if not is_tracer(sol.converged):
        _warn_unconverged(what, *flags)
        return
    flags = lax.stop_gradient(flags)
    block = getattr(_REPORTS, "block", None)
    if block is not None and block.takes():
        block.reports.append(SolveReport(what, *flags))
        return
    _convergence_check(what)(*flags)


# ---------------------------------------------------------------------------
# the numerics (module-level jitted kernels)


def state_action_reward(mdp: TabularMDP, reward: jax.Array) -> jax.Array:
    """Broadcast a (S,) reward to (S, A); pass an (S, A) reward through."""
    if reward.ndim == 1:
        return jnp.broadcast_to(reward[:, None], (mdp.num_states, mdp.num_actions))
    return reward


def _expected_next(mdp: TabularMDP, v: jax.Array) -> jax.Array:
    """(S, A): sum_k P_k(s, a) v(succ_k(s, a))."""
    probs = mdp.probs.astype(v.dtype)
    if mdp.shared_successors:
        return jnp.einsum("sak,sk->sa", probs, v[mdp.successors[:, 0, :]])
    return jnp.einsum("sak,sak->sa", probs, v[mdp.successors])


def _backup(mdp: TabularMDP, r_sa: jax.Array, v: jax.Array) -> jax.Array:
    return r_sa + mdp.discount * _expected_next(mdp, v)


@partial(jax.jit, static_argnames=("max_iter",))
def _soft_vi(mdp, reward, v0, tol, max_iter):
    r_sa = state_action_reward(mdp, reward)
    v, info = soft_values(mdp, r_sa, v0, tol, max_iter, ANDERSON_MEMORY)
    q = _backup(mdp, r_sa, v)
    log_policy = jax.nn.log_softmax(q, axis=-1)
    return Solution(q, v, log_policy, info.converged, info.iterations, info.residual)


@partial(jax.jit, static_argnames=("max_iter",))
def _hard_vi(mdp, reward, tol, max_iter, tie_tol):
    reward = lax.stop_gradient(reward)
    r_sa = state_action_reward(mdp, reward)
    dtype = reward.dtype

    def cond(state):
        _, res, it = state
        return (res > tol) & (it < max_iter)

    def body(state):
        v, _, it = state
        v_new = jnp.max(_backup(mdp, r_sa, v), axis=-1)
        return v_new, jnp.max(jnp.abs(v_new - v)), it + 1

    init = (
        jnp.zeros(mdp.num_states, dtype),
        jnp.asarray(jnp.inf, dtype),
        jnp.asarray(0, jnp.int32),
    )
    v, res, it = lax.while_loop(cond, body, init)
    q = _backup(mdp, r_sa, v)
    v = jnp.max(q, axis=-1)
    # Ties (within tie_tol) go to the first action, like MATLAB's max.
    tie = tie_tol * jnp.maximum(1.0, jnp.max(jnp.abs(q)))
    action = jnp.argmax(q >= v[:, None] - tie, axis=-1)
    log_policy = jnp.where(jax.nn.one_hot(action, mdp.num_actions, dtype=bool), 0.0, -jnp.inf)
    return Solution(q, v, log_policy.astype(dtype), res <= tol, it, res)


@partial(jax.jit, static_argnames=("max_iter",))
def _policy_value(mdp, policy, reward, tol, max_iter):
    r_pi = jnp.sum(policy * state_action_reward(mdp, reward), axis=-1)
    lay, w = policy_operator(mdp, policy)
    return contraction_solve(
        lambda x: mdp.discount * pull(lay, w, x),
        r_pi,
        tol=tol,
        max_iter=max_iter,
        memory=ANDERSON_MEMORY,
    )


@partial(jax.jit, static_argnames=("max_iter",))
def _occupancy(mdp, policy, start, tol, max_iter):
    lay, w = policy_operator(mdp, policy)
    return contraction_solve(
        lambda d: mdp.discount * push(lay, w, d),
        start,
        tol=tol,
        max_iter=max_iter,
        memory=ANDERSON_MEMORY,
    )


# ---------------------------------------------------------------------------
# warm starts


class _WarmStarts:
    """An active :func:`warm_starts` block: the starts it hands out and the
    solutions it has collected, in call order."""

    def __init__(self, starts):
        self.starts = () if starts is None else tuple(starts)
        self.solved: list[jax.Array] = []

    def start(self, num_states: int, dtype) -> jax.Array | None:
        i = len(self.solved)
        if i < len(self.starts):
            v0 = self.starts[i]
            if v0.shape == (num_states,) and v0.dtype == dtype:
                return v0
        return None


_ACTIVE = threading.local()


@contextlib.contextmanager
def warm_starts(starts: Any = None):
    """Warm-start the soft solves run inside the block, and collect their solutions.

    Within the block (in this thread), the ``i``-th call of
    :func:`soft_value_iteration` without an ``init`` starts from ``starts[i]``
    when its shape (S,) and dtype match that call's (otherwise from zero), and
    its solution's V (without derivative) is appended to the list the block
    yields. A warm-started fit (``fit(..., warm_start=True)``, or the default
    ``"auto"`` where every solve has at least 4,096 states) wraps each step's
    loss in such a block, so that each step's solves start from the previous
    step's solutions.

    A warm start changes only where the iteration starts: the solution is the
    same fixed point to the solve's tolerance, and its derivative (the implicit
    one) does not depend on the start.

    Args:
        starts: a sequence of (S,) arrays, or None (every solve starts from zero).

    Yields:
        the list of solved V's, (S,) each, in call order.
    """
    block = _WarmStarts(starts)
    outer = getattr(_ACTIVE, "block", None)
    _ACTIVE.block = block
    try:
        yield block.solved
    finally:
        _ACTIVE.block = outer


# ---------------------------------------------------------------------------
# public API


def soft_value_iteration(
    mdp: TabularMDP,
    reward: Any,
    *,
    tol: float | None = None,
    max_iter: int | None = None,
    init: Any = None,
) -> Solution:
    """Soft (MaxEnt) value iteration, differentiable implicitly.

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) array; the result's dtype follows it.
        tol: absolute tolerance on ``max|V_{k+1} - V_k|`` (default 1e-8 in
            float64, 1e-5 in float32; floored at 8 ulps of max|V|). The error
            in the returned V is then at most ``tol / (1 - discount)`` (the
            Bellman operator is a max-norm contraction of modulus ``discount``).
        max_iter: iteration cap (default: twice what plain iteration needs to
            reach 1e-14 relative accuracy, :func:`~dgpirl_ppl.mdp.checks.solver_options`).
        init: (S,) starting values (a warm start; gradients do not flow through it).
            Without one, the start is zero, or inside a :func:`warm_starts`
            block the block's.

    Returns:
        :class:`Solution` with ``q`` (S, A), ``v`` (S,), ``log_policy`` (S, A),
        ``policy`` (S, A) and the convergence diagnostics.
    """
    check_mdp(mdp)
    reward = check_reward(mdp, reward)
    tol, max_iter = solver_options(tol, max_iter, reward.dtype, mdp.discount)
    block = getattr(_ACTIVE, "block", None)
    if init is None and block is not None:
        init = block.start(mdp.num_states, reward.dtype)
    v0 = (
        jnp.zeros(mdp.num_states, reward.dtype) if init is None else jnp.asarray(init, reward.dtype)
    )
    if v0.shape != (mdp.num_states,):
        raise ValueError(f"init must have shape (S,) = ({mdp.num_states},); got {v0.shape}")
    sol = _soft_vi(mdp, reward, lax.stop_gradient(v0), tol, max_iter)
    _report(sol, "soft_value_iteration")
    if block is not None:
        block.solved.append(lax.stop_gradient(sol.v))
    return sol


def value_iteration(
    mdp: TabularMDP,
    reward: Any,
    *,
    tol: float | None = None,
    max_iter: int | None = None,
    tie_tol: float | None = None,
) -> Solution:
    """Greedy (standard) value iteration, the toolkit's ``stdvalueiteration``.

    ``Q(s, a) = r(s, a) + discount * E V(s')`` and ``V(s) = max_a Q(s, a)``. The
    greedy policy takes the first action whose Q is within ``tie_tol *
    max(1, max|Q|)`` of the maximum, so exact ties (flat regions of a
    deterministic world) go to the lowest action index as in MATLAB, whatever
    the rounding. No gradient flows through this planner.

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) array.
        tol: absolute tolerance on ``max|V_{k+1} - V_k|`` (default 1e-10 in
            float64, 1e-5 in float32).
        max_iter: iteration cap.
        tie_tol: relative tie tolerance (default ``1e-9`` in float64, ``1e-5`` in
            float32).

    Returns:
        :class:`Solution` whose ``log_policy`` is 0 at the greedy action and
        ``-inf`` elsewhere.
    """
    check_mdp(mdp)
    reward = check_reward(mdp, reward)
    wide = jnp.finfo(reward.dtype).bits > 32
    tol, max_iter = solver_options(
        tol if tol is not None else (1e-10 if wide else 1e-5), max_iter, reward.dtype, mdp.discount
    )
    tie_tol = (1e-9 if wide else 1e-5) if tie_tol is None else float(tie_tol)
    sol = _hard_vi(mdp, reward, tol, max_iter, tie_tol)
    _report(sol, "value_iteration")
    return sol


def policy_value(
    mdp: TabularMDP,
    policy: Any,
    reward: Any,
    *,
    tol: float | None = None,
    max_iter: int | None = None,
) -> jax.Array:
    """The exact value of a policy, :math:`V^\\pi = (I - \\gamma P_\\pi)^{-1} r_\\pi`.

    Args:
        mdp: the MDP.
        policy: (S, A) action probabilities, or (S,) integer actions.
        reward: (S,) or (S, A) array.
        tol: tolerance of the iterative solve, relative to max|r_pi| (default:
            1e-12 in float64, 1e-6 in float32, i.e. exact to rounding).
        max_iter: iteration cap.

    Returns:
        (S,) array, differentiable in ``policy`` and ``reward``.
    """
    check_mdp(mdp)
    reward = check_reward(mdp, reward)
    policy = check_policy(mdp, policy).astype(reward.dtype)
    wide = jnp.finfo(reward.dtype).bits > 32
    tol, max_iter = solver_options(
        tol if tol is not None else (1e-12 if wide else 1e-6), max_iter, reward.dtype, mdp.discount
    )
    v, info = _policy_value(mdp, policy, reward, tol, max_iter)
    _report(Solution(None, v, None, info.converged, info.iterations, info.residual), "policy_value")
    return v


def occupancy(
    mdp: TabularMDP,
    policy: Any,
    start: Any = None,
    *,
    tol: float | None = None,
    max_iter: int | None = None,
) -> jax.Array:
    """Discounted state visitation, :math:`D = (I - \\gamma P_\\pi^T)^{-1} d_0`.

    ``D(s) = sum_t discount^t Pr(s_t = s)``; it sums to ``1 / (1 - discount)``.
    This is the toolkit's ``linearmdpfrequency`` / ``standardmdpfrequency``.

    Args:
        mdp: the MDP.
        policy: (S, A) action probabilities, or (S,) integer actions.
        start: (S,) start distribution ``d_0`` (default ``mdp.start``, uniform where
            the MDP has none).
        tol: tolerance of the iterative solve, relative to max ``d_0`` (default
            1e-12 in float64, 1e-6 in float32).
        max_iter: iteration cap.

    Returns:
        (S,) array, differentiable in ``policy`` and ``start``.
    """
    check_mdp(mdp)
    policy = check_policy(mdp, policy)
    dtype = (
        policy.dtype if start is None else jnp.result_type(policy.dtype, jnp.asarray(start).dtype)
    )
    policy = policy.astype(dtype)
    start = check_start(mdp, default_start(mdp, start), dtype)
    wide = jnp.finfo(dtype).bits > 32
    tol, max_iter = solver_options(
        tol if tol is not None else (1e-12 if wide else 1e-6), max_iter, dtype, mdp.discount
    )
    d, info = _occupancy(mdp, policy, start, tol, max_iter)
    _report(Solution(None, d, None, info.converged, info.iterations, info.residual), "occupancy")
    return d
