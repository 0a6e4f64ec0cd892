"""The soft Bellman solve and its derivative, laid out action-major.

:func:`soft_values` solves ``V(s) = log sum_a exp(r(s, a) + gamma E[V(s') | s, a])``
by Anderson-accelerated iteration and defines its derivative by hand
(``jax.custom_jvp``): at the solution, with ``pi`` the soft policy,

.. math::

    dV = (I - \\gamma P_\\pi)^{-1} \\sum_a \\pi(a|\\cdot)\\,
         (dr(\\cdot, a) + \\gamma\\, dP(\\cdot, a) V),

one linear solve through ``lax.custom_linear_solve`` whose transposed system
(reverse mode) is the occupancy recursion ``x = b + gamma P_pi^T x``. So
``jax.grad``, ``jax.jvp`` and ``jax.hessian`` work, memory does not grow with
the iterations, and each adjoint iteration is one gather-multiply-add (forward)
or one scatter-add (reverse; written as gathers with the MDP's predecessor
index, :func:`push`) over the (state, successor) pairs with the policy's
weights computed once -- not the transposed linearisation of the
log-sum-exp that differentiating the fixed point through ``lax.custom_root``
repeats every iteration.

The layout: MDPs with at most :data:`UNROLL_MAX` (action, successor) pairs per
state (grid worlds: 5 x 5, the highway: 5 x 1) keep their arrays action-major,
(A, K, S), and the backup's sums over actions and successors are written out
term by term, so that every operation is a vector operation over the states
that XLA fuses into one loop instead of a reduction over an axis of length 5.
On 2 CPU cores that made a backup 1.3x faster on the 32x32 grid and 2.6x
(float64) to 7x (float32) faster on 128x128 (``bench/planning.py``). Larger
MDPs use the same formulas with array reductions.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .solvers import SolveInfo, _anderson_iterate, _scaled
from .tabular import TabularMDP

__all__ = ["UNROLL_MAX", "Layout", "layout", "policy_operator", "pull", "push", "soft_values"]

#: Largest number of (action, successor) pairs per state whose sums are unrolled.
UNROLL_MAX = 64


class Layout(NamedTuple):
    """An MDP's transitions, action-major.

    Attributes:
        probs: (A, K, S) ``P[s, a, k]`` transposed.
        succ: (K, S) successors shared by every action, or (A, K, S).
        shared: whether ``succ`` is shared (static).
        unrolled: whether the sums over actions and successors are unrolled (static).
        pred: (D, S) the MDP's :func:`~dgpirl_ppl.mdp.tabular.predecessor_index`
            into ``succ`` flattened, or None (then :func:`push` scatters).
    """

    probs: jax.Array
    succ: jax.Array
    shared: bool
    unrolled: bool
    pred: jax.Array | None = None


def layout(mdp: TabularMDP, dtype: Any) -> Layout:
    """The action-major :class:`Layout` of ``mdp``, probabilities in ``dtype``."""
    A, K = mdp.probs.shape[1:]
    probs = jnp.transpose(mdp.probs.astype(dtype), (1, 2, 0))
    if mdp.shared_successors:
        succ = mdp.successors[:, 0, :].T
    else:
        succ = jnp.transpose(mdp.successors, (1, 2, 0))
    unrolled = A * K <= UNROLL_MAX
    return Layout(probs, succ, bool(mdp.shared_successors), unrolled, mdp.predecessors)


def _next_values(lay: Layout, v: jax.Array):
    """``E[v(s') | s, a]``: a list of A arrays (S,) when unrolled, else (A, S)."""
    vs = v[lay.succ]  # (K, S) or (A, K, S)
    if not lay.unrolled:
        return jnp.sum(lay.probs * (vs[None] if lay.shared else vs), axis=1)
    A, K = lay.probs.shape[:2]
    out = []
    for a in range(A):
        nxt = vs if lay.shared else vs[a]
        acc = lay.probs[a, 0] * nxt[0]
        for k in range(1, K):
            acc = acc + lay.probs[a, k] * nxt[k]
        out.append(acc)
    return out


def _q_values(lay: Layout, r_t: jax.Array, v: jax.Array, gamma: float):
    """Q (A x (S,) or (A, S)) from the reward ``r_t`` (A, S) and the values v."""
    nxt = _next_values(lay, v)
    if not lay.unrolled:
        return r_t + gamma * nxt
    return [r_t[a] + gamma * n for a, n in enumerate(nxt)]


def _log_sum_exp(lay: Layout, q):
    """``log sum_a exp q`` (S,) and the soft policy ``pi``: A arrays (S,) when
    unrolled, else (A, S)."""
    if not lay.unrolled:
        m = jnp.max(q, axis=0)
        e = jnp.exp(q - m)
        z = jnp.sum(e, axis=0)
        return m + jnp.log(z), e / z
    m = functools.reduce(jnp.maximum, q)
    e = [jnp.exp(qa - m) for qa in q]
    z = functools.reduce(jnp.add, e)
    return m + jnp.log(z), [ea / z for ea in e]


def _weights(lay: Layout, pi) -> jax.Array:
    """The pairs' weights under the policy ``pi`` (as :func:`_log_sum_exp` gives
    it): (K, S) when the successors are shared, else (A, K, S).

    Unrolled, the sum over actions is written out too: computed as one
    reduction over a stacked (A, K, S) array, XLA:CPU returned wrong weights
    in float32 on the 128x128 grid inside the derivative's program (off by
    0.6, while the same expression alone was right); the test
    ``test_float32_derivative_on_a_large_grid`` keeps that case.
    """
    if not lay.unrolled:
        w = pi[:, None, :] * lay.probs
        return jnp.sum(w, axis=0) if lay.shared else w
    terms = [pa[None, :] * lay.probs[a] for a, pa in enumerate(pi)]
    return functools.reduce(jnp.add, terms) if lay.shared else jnp.stack(terms)


def policy_operator(mdp: TabularMDP, policy: jax.Array) -> tuple[Layout, jax.Array]:
    """``(lay, w)`` for any policy (S, A): :func:`pull` ``(lay, w, x)`` is
    ``P_pi x`` and :func:`push` ``(lay, w, y)`` is ``P_pi^T y`` -- the maps that
    policy evaluation and the occupancy recursion iterate."""
    lay = layout(mdp, policy.dtype)
    pi = [policy[:, a] for a in range(policy.shape[1])] if lay.unrolled else policy.T
    return lay, _weights(lay, pi)


def pull(lay: Layout, w: jax.Array, x: jax.Array) -> jax.Array:
    """``(P_pi x)(s) = sum over the pairs of s of w * x(successor)``, (S,)."""
    if not lay.unrolled:
        return jnp.sum((w * x[lay.succ]).reshape(-1, x.shape[0]), axis=0)
    xs = x[lay.succ]
    rows = w.reshape(-1, x.shape[0])
    xs = xs.reshape(-1, x.shape[0])
    return functools.reduce(jnp.add, [rows[i] * xs[i] for i in range(rows.shape[0])])


def push(lay: Layout, w: jax.Array, y: jax.Array) -> jax.Array:
    """``(P_pi^T y)(s') = sum over the pairs leading to s' of w * y(source)``, (S,).

    With the layout's predecessor index, ``D`` gathers of the contributions
    summed in the scatter's order (the same bits as ``segment_sum``, at a
    third to a half of its time on grid worlds of 4,096 states and more);
    without it, the scatter.
    """
    S = y.shape[0]
    contrib = (w * y).reshape(-1)  # broadcast over the leading pair axes
    if lay.pred is None:
        return jax.ops.segment_sum(contrib, lay.succ.reshape(-1), S)
    padded = jnp.concatenate([contrib, jnp.zeros((1,), contrib.dtype)])
    rows = padded[lay.pred]  # (D, S)
    return functools.reduce(jnp.add, [rows[d] for d in range(rows.shape[0])])


def _policy_solve(lay, w, b, gamma, tol, max_iter, memory):
    """``x = b + gamma P_pi x`` by :func:`lax.custom_linear_solve`; its transposed
    system ``x = b + gamma P_pi^T x`` runs the hand-written :func:`push`."""

    def matvec(x):
        return x - gamma * pull(lay, w, x)

    def iterate(apply_m, rhs):
        x, _ = _anderson_iterate(
            lambda x: rhs + apply_m(x), rhs, _scaled(tol, rhs), max_iter, memory
        )
        return x

    def solve(_mv, rhs):
        return iterate(lambda x: gamma * pull(lay, w, x), rhs)

    def transpose_solve(_vm, rhs):
        # The system transposed (reverse mode): the occupancy recursion, with
        # the transposed map written by hand (push), not JAX's
        # transpose of ``pull``; both solve the same system.
        return iterate(lambda y: gamma * push(lay, w, y), rhs)

    return lax.custom_linear_solve(matvec, b, solve, transpose_solve=transpose_solve)


def soft_values(
    mdp: TabularMDP, r_sa: jax.Array, v0: jax.Array, tol: Any, max_iter: int, memory: int
) -> tuple[jax.Array, SolveInfo]:
    """Soft value iteration's V (S,) from the reward ``r_sa`` (S, A), differentiable.

    ``v0`` is the start (no derivative flows through it); ``tol`` the tolerance
    on the max-norm step, also of the derivative's linear solves (relative to
    their right-hand side's size); ``memory`` the Anderson memory.

    Returns:
        V and the forward solve's :class:`~dgpirl_ppl.mdp.solvers.SolveInfo`.
    """
    gamma = mdp.discount
    shared = bool(mdp.shared_successors)

    @jax.custom_jvp
    def solve(r_sa, probs, succ, pred, v0, tol):
        lay = layout(_with(mdp, succ, probs, shared, pred), r_sa.dtype)
        r_t = r_sa.T

        def step(v):
            return _log_sum_exp(lay, _q_values(lay, r_t, v, gamma))[0]

        v, info = _anderson_iterate(step, v0, tol, max_iter, memory)
        flags = jnp.stack([info.iterations.astype(v.dtype), info.residual, info.converged])
        return v, flags

    @solve.defjvp
    def solve_jvp(primals, tangents):
        r_sa, probs, succ, pred, v0, tol = primals
        dr, dprobs = tangents[0], tangents[1]
        v, flags = solve(*primals)
        lay = layout(_with(mdp, succ, probs, shared, pred), r_sa.dtype)
        _, pi = _log_sum_exp(lay, _q_values(lay, r_sa.T, v, gamma))
        # d step = sum_a pi (dr + gamma dP v) at fixed v; then dV = (I - gamma P_pi)^-1 d step.
        dlay = layout(_with(mdp, succ, dprobs, shared, pred), r_sa.dtype)
        dnext, dr_t = _next_values(dlay, v), dr.T
        if lay.unrolled:
            b = functools.reduce(
                jnp.add, [pa * (dr_t[a] + gamma * dnext[a]) for a, pa in enumerate(pi)]
            )
        else:
            b = jnp.sum(pi * (dr_t + gamma * dnext), axis=0)
        dv = _policy_solve(lay, _weights(lay, pi), b, gamma, tol, max_iter, memory)
        return (v, flags), (dv, jnp.zeros_like(flags))

    v, flags = solve(
        r_sa,
        mdp.probs.astype(r_sa.dtype),
        mdp.successors,
        mdp.predecessors,
        lax.stop_gradient(v0),
        tol,
    )
    flags = lax.stop_gradient(flags)
    return v, SolveInfo(flags[0].astype(jnp.int32), flags[1], flags[2] > 0.5)


def _with(mdp: TabularMDP, successors, probs, shared: bool, pred) -> TabularMDP:
    """``mdp`` with these arrays (and the successor-sharing flag kept)."""
    return TabularMDP.tree_unflatten((mdp.discount, shared), (successors, probs, pred))
