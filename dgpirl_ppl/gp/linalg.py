"""Cholesky-based Gaussian algebra: jitter, solves, log-determinants, densities, KL.

Everything goes through a lower Cholesky factor ``L`` (``K = L L^T``) and
triangular solves; no explicit inverse is ever formed. The functions are pure
``jax.numpy``: jittable, differentiable (reverse and forward mode), and they
keep the dtype of their inputs.

Inside ``jit`` a failed factorisation cannot raise: :func:`cholesky` returns a
factor full of NaNs instead. Callers check ``jnp.all(jnp.isfinite(L))``, or
call :func:`check_cholesky` on concrete values outside ``jit``.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

__all__ = [
    "JITTER_SCALE",
    "add_jitter",
    "check_cholesky",
    "cho_solve",
    "cholesky",
    "gaussian_logpdf",
    "jitter",
    "kl_gaussians",
    "kl_gaussians_columns",
    "kl_gaussians_sum",
    "logdet_from_cholesky",
    "solve_lower",
]

#: Jitter relative to the kernel variance, by floating dtype. float64 keeps the
#: jitter well below the scale where it would change a fit; float32 needs more
#: because its rounding (about 1e-7 times the largest entry, growing with the
#: matrix size) otherwise makes a nearly singular K indefinite.
JITTER_SCALE = {
    np.dtype(np.float64): 1e-6,
    np.dtype(np.float32): 1e-4,
    np.dtype(np.float16): 1e-2,
    np.dtype(jnp.bfloat16): 1e-2,
}


def _float_dtype(dtype: Any) -> np.dtype:
    dtype = np.dtype(dtype)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = np.dtype(jnp.result_type(float))
    return dtype


def jitter(variance: Any, dtype: Any = None, *, scale: float | None = None) -> jax.Array:
    """The diagonal jitter for a covariance of prior variance ``variance``.

    .. math:: \\epsilon = \\text{scale} \\cdot \\beta

    with ``scale`` from :data:`JITTER_SCALE` (1e-6 for float64, 1e-4 for
    float32, 1e-2 for half precision) unless given.

    Args:
        variance: scalar kernel variance ``beta`` (e.g. the largest diagonal
            entry of the matrix to factorise).
        dtype: floating dtype of the matrix; defaults to that of ``variance``.
        scale: overrides the relative size.

    Returns:
        scalar of ``dtype``.
    """
    variance = jnp.asarray(variance)
    dtype = _float_dtype(variance.dtype if dtype is None else dtype)
    if scale is None:
        scale = JITTER_SCALE.get(dtype, 1e-6)
    return (scale * variance).astype(dtype)


@partial(jax.jit, static_argnames=("scale",))
def add_jitter(K: Any, variance: Any = None, *, scale: float | None = None) -> jax.Array:
    """``K + jitter(variance) * I``.

    Args:
        K: (..., N, N) covariance matrix (or a batch of them).
        variance: scalar (or batch-shaped) kernel variance the jitter is
            relative to; defaults to the largest diagonal entry of ``K``
            (detached from gradients).
        scale: overrides :data:`JITTER_SCALE`.

    Returns:
        (..., N, N) array of ``K``'s dtype.
    """
    K = jnp.asarray(K)
    if K.ndim < 2 or K.shape[-1] != K.shape[-2]:
        raise ValueError(f"K must be a square (..., N, N) matrix, got shape {K.shape}")
    if variance is None:
        variance = jax.lax.stop_gradient(jnp.max(jnp.diagonal(K, axis1=-2, axis2=-1), axis=-1))
    eps = jitter(variance, K.dtype, scale=scale)
    eye = jnp.eye(K.shape[-1], dtype=K.dtype)
    return K + jnp.asarray(eps)[..., None, None] * eye


@jax.jit
def cholesky(K: Any) -> jax.Array:
    """Lower Cholesky factor ``L`` of a symmetric positive-definite ``K``.

    The input is symmetrised, ``(K + K^T) / 2``, so gradients stay symmetric.
    Add jitter first (:func:`add_jitter`) for kernel matrices. If ``K`` is not
    positive definite the result contains NaNs (JAX cannot raise inside
    ``jit``); check it with ``jnp.isfinite`` or :func:`check_cholesky`.

    Args:
        K: (..., N, N) array.

    Returns:
        (..., N, N) lower-triangular array.
    """
    K = jnp.asarray(K)
    if K.ndim < 2 or K.shape[-1] != K.shape[-2]:
        raise ValueError(f"K must be a square (..., N, N) matrix, got shape {K.shape}")
    K = 0.5 * (K + jnp.swapaxes(K, -1, -2))
    return jnp.linalg.cholesky(K)


def check_cholesky(L: Any, name: str = "K") -> jax.Array:
    """Raise ``ValueError`` if a concrete Cholesky factor is not finite.

    For use outside ``jit`` (on traced values it returns ``L`` unchecked).

    Args:
        L: (..., N, N) factor from :func:`cholesky`.
        name: what to call the factorised matrix in the message.

    Returns:
        ``L`` unchanged.
    """
    if isinstance(L, jax.core.Tracer):
        return L
    if not bool(jnp.all(jnp.isfinite(L))):
        raise ValueError(
            f"Cholesky factorisation of {name} failed (matrix not positive definite); "
            f"add more jitter or check the kernel hyperparameters"
        )
    return L


@jax.jit
def solve_lower(L: Any, B: Any) -> jax.Array:
    """``L^{-1} B`` for lower-triangular ``L`` (one triangular solve).

    Args:
        L: (N, N) lower-triangular array.
        B: (N,) or (N, M) array.

    Returns:
        array of ``B``'s shape.
    """
    return jsl.solve_triangular(L, B, lower=True)


@jax.jit
def cho_solve(L: Any, B: Any) -> jax.Array:
    """``K^{-1} B`` with ``K = L L^T``, by two triangular solves.

    Args:
        L: (N, N) lower Cholesky factor of ``K``.
        B: (N,) or (N, M) array.

    Returns:
        array of ``B``'s shape.
    """
    return jsl.solve_triangular(L, solve_lower(L, B), lower=True, trans="T")


@jax.jit
def logdet_from_cholesky(L: Any) -> jax.Array:
    """``log det K = 2 sum_i log L_ii`` for ``K = L L^T``.

    Args:
        L: (..., N, N) lower Cholesky factor (positive diagonal).

    Returns:
        (...) array.
    """
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)), axis=-1)


@jax.jit
def gaussian_logpdf(x: Any, L: Any, mean: Any = None) -> jax.Array:
    """Log density of ``N(x | mean, K)`` with ``K = L L^T``.

    .. math::

        \\log N(x | \\mu, K) = -\\tfrac12 \\|L^{-1}(x - \\mu)\\|^2
            - \\sum_i \\log L_{ii} - \\tfrac{N}{2} \\log 2\\pi

    Args:
        x: (N,) vector, or (N, M) matrix whose M columns are scored separately.
        L: (N, N) lower Cholesky factor of the covariance.
        mean: optional (N,) or (N, M) mean (default 0).

    Returns:
        scalar for (N,) ``x``; (M,) array of per-column log densities for
        (N, M) ``x``.
    """
    x = jnp.asarray(x)
    L = jnp.asarray(L)
    if x.ndim not in (1, 2) or x.shape[0] != L.shape[-1]:
        raise ValueError(
            f"x must have shape ({L.shape[-1]},) or ({L.shape[-1]}, M) to match L, got {x.shape}"
        )
    if mean is not None:
        x = x - mean
    alpha = solve_lower(L, x)
    n = L.shape[-1]
    half_logdet = 0.5 * logdet_from_cholesky(L)
    return -0.5 * jnp.sum(alpha * alpha, axis=0) - half_logdet - 0.5 * n * math.log(2 * math.pi)


@jax.jit
def kl_gaussians(mean: Any, cov_chol_q: Any, L_p: Any) -> jax.Array:
    """``KL(N(mean, S_q) || N(0, K_p))`` with ``S_q = C C^T``, ``K_p = L_p L_p^T``.

    .. math::

        \\mathrm{KL} = \\tfrac12 \\big[\\|L_p^{-1} C\\|_F^2 + \\|L_p^{-1} m\\|^2 - N
            + \\log\\det K_p - \\log\\det S_q\\big]

    Args:
        mean: (N,) mean of q.
        cov_chol_q: (N, N) lower Cholesky factor ``C`` of q's covariance
            (positive diagonal).
        L_p: (N, N) lower Cholesky factor of the prior covariance.

    Returns:
        scalar.
    """
    mean = jnp.asarray(mean)
    if mean.ndim != 1:
        raise ValueError(
            f"mean must be a (N,) vector, got shape {mean.shape}; see kl_gaussians_sum"
        )
    a = solve_lower(L_p, cov_chol_q)
    b = solve_lower(L_p, mean)
    n = mean.shape[0]
    trace = jnp.sum(a * a)
    maha = jnp.sum(b * b)
    return 0.5 * (trace + maha - n + logdet_from_cholesky(L_p) - logdet_from_cholesky(cov_chol_q))


@jax.jit
def kl_gaussians_columns(means: Any, cov_chols_q: Any, L_p: Any) -> jax.Array:
    """``KL(N(means[:, m], S_m) || N(0, K_p))`` of each of M independent columns.

    Args:
        means: (N, M) column means.
        cov_chols_q: (N, N) lower factor shared by all columns (e.g. the
            closed-form optimal ``G``), or (M, N, N) one factor per column.
        L_p: (N, N) lower Cholesky factor of the shared prior covariance.

    Returns:
        (M,) array.
    """
    means = jnp.asarray(means)
    cov = jnp.asarray(cov_chols_q)
    if means.ndim != 2:
        raise ValueError(f"means must be a (N, M) matrix of columns, got shape {means.shape}")
    n, m = means.shape
    b = solve_lower(L_p, means)
    maha = jnp.sum(b * b, 0)
    logdet_p = logdet_from_cholesky(L_p)
    if cov.ndim == 2:
        a = solve_lower(L_p, cov)
        trace = jnp.full((m,), jnp.sum(a * a))
        logdet_q = logdet_from_cholesky(cov)
    elif cov.ndim == 3 and cov.shape[0] == m:
        # One solve against the factors side by side, (N, M*N): a batched
        # triangular solve would be M LAPACK calls (and can deadlock XLA:CPU's
        # thread pool with jaxlib 0.10; see DESIGN-NOTES.md).
        a = solve_lower(L_p, jnp.moveaxis(cov, 0, 1).reshape(n, m * n)).reshape(n, m, n)
        trace = jnp.sum(a * a, (0, 2))
        logdet_q = logdet_from_cholesky(cov)
    else:
        raise ValueError(
            f"cov_chols_q must be ({n}, {n}) shared or ({m}, {n}, {n}) per column, "
            f"got shape {cov.shape}"
        )
    return 0.5 * (trace + maha - n + logdet_p - logdet_q)


def kl_gaussians_sum(means: Any, cov_chols_q: Any, L_p: Any) -> jax.Array:
    """``sum_m KL(N(means[:, m], S_m) || N(0, K_p))`` over M independent columns.

    The paper's ``L_KL = sum_m KL(q(v_m) || p(v_m))`` with every column
    sharing the prior ``N(0, K_WW)``.

    Args:
        means: (N, M) column means.
        cov_chols_q: (N, N) lower factor shared by all columns, or (M, N, N)
            one factor per column, as for :func:`kl_gaussians_columns`.
        L_p: (N, N) lower Cholesky factor of the shared prior covariance.

    Returns:
        scalar.
    """
    return jnp.sum(kl_gaussians_columns(means, cov_chols_q, L_p))
