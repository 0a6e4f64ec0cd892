"""Anderson-accelerated iteration and linear solves with implicit gradients.

:func:`_anderson_iterate` iterates a map to a fixed point inside
``lax.while_loop`` (memory does not grow with the iteration count);
:func:`contraction_solve` solves ``(I - M) x = b`` for a linear map ``M``
with spectral radius < 1 through ``lax.custom_linear_solve``, so it is
differentiable in every mode. The soft Bellman solve (:mod:`.soft`) uses the
iteration for its fixed point and its own linear solves for the derivative.

The iteration is Richardson's, ``x <- b + M x``, accelerated with a short
Anderson mixing memory. For the operators met here (``gamma`` times a
stochastic matrix, or its transpose) plain Richardson contracts at rate
``gamma``; Anderson mixing typically cuts the iteration count several-fold. A
safeguard falls back to the plain step whenever the mixed step does not
reduce the residual, so convergence is never worse than Richardson's.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["SolveInfo", "contraction_solve", "default_tol"]


class SolveInfo(NamedTuple):
    """Diagnostics of an iterative solve.

    Attributes:
        iterations: () int, iterations used.
        residual: () float, the last max-norm step ``max|x_{k+1} - x_k|``.
        converged: () bool, ``residual <= tol`` (tol floored at 8 ulps of the
            solution's largest entry, what the dtype can resolve).
    """

    iterations: jax.Array
    residual: jax.Array
    converged: jax.Array


def default_tol(dtype) -> float:
    """Default absolute tolerance on the max-norm step: 1e-8 in float64, 1e-5 in float32."""
    return 1e-5 if jnp.finfo(dtype).bits <= 32 else 1e-8


def _effective_tol(tol, x):
    """``tol``, floored at 8 ulps of the iterate's largest entry.

    Below that floor rounding alone keeps successive iterates apart, so a
    float32 solve asked for 1e-8 could never stop; the floor is what the
    dtype can resolve, and is below ``tol`` whenever ``tol`` is attainable.
    """
    eps = jnp.finfo(x.dtype).eps
    return jnp.maximum(tol, 8 * eps * jnp.max(jnp.abs(x)))


def _spd_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a^-1 b`` (m,) for a small symmetric positive-definite ``a`` (m, m), by a
    Cholesky factorisation written out entry by entry.

    Anderson's least-squares system is m x m with m about 5: written out, it
    is a few dozen scalar operations that XLA fuses (and, vmapped, vector
    operations over the batch), where a LAPACK call is a library call per
    solve -- and one per batch element where a vmapped program loops its
    LAPACK calls (``fit_batch`` on CPU, DESIGN-NOTES.md).
    """
    m = a.shape[0]
    zero = jnp.zeros((), a.dtype)

    def dot(u, v):
        return sum((p * q for p, q in zip(u, v, strict=True)), zero)

    low: list[list[jax.Array]] = [[] for _ in range(m)]  # rows of the factor
    for j in range(m):
        d = jnp.sqrt(a[j, j] - dot(low[j], low[j]))
        for i in range(j + 1, m):
            low[i].append((a[i, j] - dot(low[i], low[j])) / d)
        low[j].append(d)
    y: list[jax.Array] = []  # forward substitution
    for i in range(m):
        y.append((b[i] - dot(low[i][:i], y)) / low[i][i])
    x: list[jax.Array] = [zero] * m  # back substitution
    for i in reversed(range(m)):
        col = [low[k][i] for k in range(i + 1, m)]
        x[i] = (y[i] - dot(col, x[i + 1 :])) / low[i][i]
    return jnp.stack(x)


def _anderson_iterate(
    step: Callable[[jax.Array], jax.Array],
    x0: jax.Array,
    tol: float,
    max_iter: int,
    memory: int,
) -> tuple[jax.Array, SolveInfo]:
    """Iterate ``x <- step(x)`` to ``max|step(x) - x| <= tol`` with Anderson mixing.

    ``memory = 0`` is the plain iteration. With memory m, the next iterate is
    ``step(x_k) - sum_j c_j (step(x_{k-j}) - step(x_{k-j-1}))`` where the
    coefficients minimise the mixed residual (type-II Anderson); the
    least-squares problem is m x m and regularised.
    """
    dtype = x0.dtype
    tol = jnp.asarray(tol, dtype)
    shape = x0.shape
    x0 = x0.reshape(-1)
    n = x0.shape[0]

    def fstep(x):
        return step(x.reshape(shape)).reshape(-1)

    if memory == 0:

        def cond(state):
            x, res, it = state
            return (res > _effective_tol(tol, x)) & (it < max_iter)

        def body(state):
            x, _, it = state
            fx = fstep(x)
            return fx, jnp.max(jnp.abs(fx - x)), it + 1

        init = (x0, jnp.asarray(jnp.inf, dtype), jnp.asarray(0, jnp.int32))
        x, res, it = lax.while_loop(cond, body, init)
        return x.reshape(shape), SolveInfo(it, res, res <= _effective_tol(tol, x))

    m = memory
    reg = jnp.asarray(1e-10 if jnp.finfo(dtype).bits > 32 else 1e-6, dtype)

    class _S(NamedTuple):
        x: jax.Array  # the last accepted iterate
        fx: jax.Array  # step(x)
        y: jax.Array  # the candidate the next iteration evaluates
        plain: jax.Array  # whether y is the plain step fx (always accepted)
        dG: jax.Array  # (m, n) differences of residuals g = step(x) - x
        dF: jax.Array  # (m, n) differences of step values
        gram: jax.Array  # (m, m) dG dG^T, updated a row and column at a time
        res: jax.Array
        it: jax.Array
        k: jax.Array  # differences stored so far (the ring buffer's next slot is k % m)

    def cond(s):
        return (s.res > _effective_tol(tol, s.x)) & (s.it < max_iter)

    def body(s):
        # One evaluation per iteration and no branch (so that, vmapped, a
        # batch does not run both sides of one). Safeguard: a mixed candidate
        # is kept if its residual did not grow; otherwise the next candidate
        # is the plain step from the last accepted iterate, whose value
        # ``fx`` is known -- the same iterates as evaluating it at once.
        fy = fstep(s.y)
        g_y = fy - s.y
        res_y = jnp.max(jnp.abs(g_y))
        ok = s.plain | ((res_y <= s.res) & jnp.isfinite(res_y))
        # A ring buffer: an accepted step overwrites the oldest difference in
        # place (the rows' order does not enter the least-squares problem),
        # and the Gram matrix's row and column of that slot (m x n work, not
        # the m x m x n of recomputing it: 17% of a 128x128 value + gradient).
        slot = s.k % m
        g_x = s.fx - s.x
        d_g = g_y - g_x
        dG = s.dG.at[slot].set(jnp.where(ok, d_g, s.dG[slot]))
        dF = s.dF.at[slot].set(jnp.where(ok, fy - s.fx, s.dF[slot]))
        x, fx = jnp.where(ok, s.y, s.x), jnp.where(ok, fy, s.fx)
        g = jnp.where(ok, g_y, g_x)
        # Matrix-vector products, not sum(dG * d, axis=1): XLA:CPU hands those
        # reductions to YNNPACK at 20-75 us a call, half of a 32x32 iteration.
        row, rhs = dG @ d_g, dG @ g  # (m,) each
        row = jnp.where(ok, row, s.gram[slot])
        gram = s.gram.at[slot].set(row).at[:, slot].set(row)
        # The mixed candidate: fx minus the differences of step values, with
        # the coefficients that minimise the mixed residual (regularised).
        scale = jnp.maximum(jnp.trace(gram), jnp.finfo(dtype).tiny)
        coef = _spd_solve(gram + reg * scale * jnp.eye(m, dtype=dtype), rhs)
        coef = jnp.where(jnp.isfinite(coef), coef, 0.0)
        y_aa = functools.reduce(jnp.subtract, [coef[i] * dF[i] for i in range(m)], fx)
        y = jnp.where(ok, y_aa, s.fx)
        res = jnp.where(ok, res_y, s.res)
        return _S(x, fx, y, ~ok, dG, dF, gram, res, s.it + 1, s.k + ok.astype(s.k.dtype))

    fx0 = fstep(x0)
    res0 = jnp.max(jnp.abs(fx0 - x0))
    zeros = jnp.zeros((m, n), dtype)
    one, none = jnp.asarray(1, jnp.int32), jnp.asarray(0, jnp.int32)
    gram0 = jnp.zeros((m, m), dtype)
    init = _S(x0, fx0, fx0, jnp.asarray(True), zeros, zeros, gram0, res0, one, none)
    s = lax.while_loop(cond, body, init)
    return s.x.reshape(shape), SolveInfo(s.it, s.res, s.res <= _effective_tol(tol, s.x))


def _scaled(tol, y):
    """A tangent tolerance relative to the right-hand side's size."""
    return tol * jnp.maximum(jnp.max(jnp.abs(y)), 1.0)


def contraction_solve(
    apply_m: Callable[[jax.Array], jax.Array],
    b: jax.Array,
    *,
    tol: float,
    max_iter: int,
    memory: int = 0,
) -> tuple[jax.Array, SolveInfo]:
    """Solve ``x = b + M x`` (i.e. ``(I - M) x = b``) for a linear contraction ``M``.

    Differentiable in ``b`` and in whatever ``apply_m`` closes over, in every
    mode, through ``lax.custom_linear_solve`` (the transposed system is solved
    with the same iteration on ``M^T``).

    Args:
        apply_m: the linear map x -> M x.
        b: the right-hand side.
        tol: stop when the max-norm step is below ``tol`` (relative to max|b| when
            that exceeds 1).
        max_iter: iteration cap.
        memory: Anderson memory.

    Returns:
        The solution and a :class:`SolveInfo` of the primal solve.
    """

    def matvec(x):
        return x - apply_m(x)

    def solve(mv, rhs):
        # mv(x) = x - M' x for the map at hand (M or M^T).
        x, info = _anderson_iterate(
            lambda x: rhs + (x - mv(x)), rhs, _scaled(tol, rhs), max_iter, memory
        )
        return x, info

    x, info = lax.custom_linear_solve(matvec, b, solve, transpose_solve=solve, has_aux=True)
    return x, jax.tree_util.tree_map(lax.stop_gradient, info)
