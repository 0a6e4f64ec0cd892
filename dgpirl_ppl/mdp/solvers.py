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
        x: jax.Array  # current iterate
        fx: jax.Array  # step(x)
        dG: jax.Array  # (m, n) differences of residuals g = step(x) - x
        dF: jax.Array  # (m, n) differences of step values
        res: jax.Array
        it: jax.Array
        k: jax.Array  # differences stored so far (the ring buffer's next slot is k % m)

    def cond(s):
        return (s.res > _effective_tol(tol, s.x)) & (s.it < max_iter)

    def body(s):
        g = s.fx - s.x
        # Anderson mixing over the stored differences.
        gram = s.dG @ s.dG.T
        scale = jnp.maximum(jnp.trace(gram), jnp.finfo(dtype).tiny)
        gram = gram + reg * scale * jnp.eye(m, dtype=dtype)
        coef = jnp.linalg.solve(gram, s.dG @ g)
        coef = jnp.where(jnp.isfinite(coef), coef, 0.0)
        x_aa = s.fx - coef @ s.dF
        fx_aa = fstep(x_aa)
        res_aa = jnp.max(jnp.abs(fx_aa - x_aa))
        # Safeguard: keep the mixed iterate if its residual did not grow;
        # otherwise take the plain step from x (one more evaluation).
        use_aa = (res_aa <= s.res) & jnp.isfinite(res_aa)

        def plain(_):
            fx_p = fstep(s.fx)
            return s.fx, fx_p, jnp.max(jnp.abs(fx_p - s.fx)), s.it + 2

        def mixed(_):
            return x_aa, fx_aa, res_aa, s.it + 1

        x_new, fx_new, res_new, it_new = lax.cond(use_aa, mixed, plain, None)
        g_new = fx_new - x_new
        # A ring buffer: overwrite the oldest difference in place (the rows'
        # order does not enter the least-squares problem).
        slot = s.k % m
        dG = s.dG.at[slot].set(g_new - g)
        dF = s.dF.at[slot].set(fx_new - s.fx)
        return _S(x_new, fx_new, dG, dF, res_new, it_new, s.k + 1)

    fx0 = fstep(x0)
    res0 = jnp.max(jnp.abs(fx0 - x0))
    zeros = jnp.zeros((m, n), dtype)
    one, none = jnp.asarray(1, jnp.int32), jnp.asarray(0, jnp.int32)
    s = lax.while_loop(cond, body, _S(x0, fx0, zeros, zeros, res0, one, none))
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
