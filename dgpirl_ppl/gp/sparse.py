"""Sparse-GP algebra of DGP-IRL: conditional means, FITC variances, optimal q(V).

Notation (the paper's): inducing inputs ``W`` (K, m0) with ``K_WW`` factored as
``L_WW L_WW^T``; states ``X`` (N, m0); ``A = K_XW K_WW^-1`` the sparse
conditional mean map; ``lam`` the precision of the latent noise on ``D``.
All functions take Cholesky factors, never inverses, and are pure
``jax.numpy`` (jittable, differentiable, dtype-preserving).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from dgpirl_ppl.gp.linalg import add_jitter, cho_solve, cholesky, jitter, solve_lower

__all__ = [
    "LayerMoments",
    "OptimalCovariance",
    "conditional_mean_matrix",
    "dtc_factors",
    "dtc_mean",
    "fitc_diagonal",
    "fitc_scale",
    "layer_moments",
    "optimal_inducing_covariance",
]


def _check_cross(K_XW: jax.Array, L_WW: jax.Array, name: str) -> None:
    if K_XW.ndim != 2 or L_WW.ndim != 2 or K_XW.shape[1] != L_WW.shape[0]:
        raise ValueError(
            f"{name} must be (N, K) with K = {L_WW.shape[0]} inducing points to match the "
            f"({L_WW.shape[0]}, {L_WW.shape[-1]}) Cholesky factor, got shape {K_XW.shape}"
        )


@jax.jit
def conditional_mean_matrix(K_XW: Any, L_WW: Any) -> jax.Array:
    """``A = K_XW K_WW^-1``, the map from inducing outputs to the conditional mean.

    ``E[b | v] = A v`` (paper, eq. 5: ``b^m ~ N(K_XW K_WW^-1 v^m, Sigma_B)``).

    Args:
        K_XW: (N, K) cross-covariance between states and inducing inputs.
        L_WW: (K, K) lower Cholesky factor of (jittered) ``K_WW``.

    Returns:
        (N, K) array.
    """
    K_XW = jnp.asarray(K_XW)
    L_WW = jnp.asarray(L_WW)
    _check_cross(K_XW, L_WW, "K_XW")
    return cho_solve(L_WW, K_XW.T).T


@jax.jit
def fitc_diagonal(kdiag_X: Any, K_XW: Any, L_WW: Any) -> jax.Array:
    """FITC variances ``Sigma_B = diag(K_XX - K_XW K_WW^-1 K_WX)``, clipped at 0.

    Computed as ``k(x_n, x_n) - ||L_WW^-1 k_W(x_n)||^2``; rounding can make an
    entry slightly negative where ``x_n`` coincides with an inducing input, so
    the result is clipped at zero.

    Args:
        kdiag_X: (N,) prior variances ``k(x_n, x_n)`` (e.g. ``kernel.diag(X)``).
        K_XW: (N, K) cross-covariance.
        L_WW: (K, K) lower Cholesky factor of (jittered) ``K_WW``.

    Returns:
        (N,) non-negative array.
    """
    K_XW = jnp.asarray(K_XW)
    L_WW = jnp.asarray(L_WW)
    kdiag_X = jnp.asarray(kdiag_X)
    _check_cross(K_XW, L_WW, "K_XW")
    if kdiag_X.shape != (K_XW.shape[0],):
        raise ValueError(
            f"kdiag_X must have shape ({K_XW.shape[0]},) to match K_XW, got {kdiag_X.shape}"
        )
    half = solve_lower(L_WW, K_XW.T)
    return jnp.maximum(kdiag_X - jnp.sum(half * half, axis=0), 0.0)


@jax.jit
def dtc_mean(K_XZ: Any, L_ZZ: Any, f: Any) -> jax.Array:
    """DTC (noise-free) conditional mean ``K_XZ K_ZZ^-1 f``.

    The reward layer of DGP-IRL, ``r = K_DZ K_ZZ^-1 f`` (paper, eq. 5 with
    ``Sigma_r = 0``), and the transfer prediction ``D* = K_X*W K_WW^-1 v``.

    Args:
        K_XZ: (N, K) cross-covariance between inputs and inducing inputs.
        L_ZZ: (K, K) lower Cholesky factor of (jittered) ``K_ZZ``.
        f: (K,) or (K, M) inducing outputs.

    Returns:
        (N,) or (N, M) array.
    """
    K_XZ = jnp.asarray(K_XZ)
    L_ZZ = jnp.asarray(L_ZZ)
    f = jnp.asarray(f)
    _check_cross(K_XZ, L_ZZ, "K_XZ")
    if f.ndim not in (1, 2) or f.shape[0] != L_ZZ.shape[0]:
        raise ValueError(f"f must be ({L_ZZ.shape[0]},) or ({L_ZZ.shape[0]}, M), got {f.shape}")
    return K_XZ @ cho_solve(L_ZZ, f)


class OptimalCovariance(NamedTuple):
    """The closed-form optimal ``G`` and its lower Cholesky factor.

    Attributes:
        cov: (K, K) ``G = (K_WW^-1 + lam A^T A)^-1``.
        chol: (K, K) lower-triangular ``C`` with ``C C^T = G`` and positive diagonal.
    """

    cov: jax.Array
    chol: jax.Array


@jax.jit
def optimal_inducing_covariance(L_WW: Any, A: Any, lam: Any) -> OptimalCovariance:
    """The covariance of q(v_m) that maximises the bound: ``G = (K_WW^-1 + lam A^T A)^-1``.

    Setting ``dL/dG_m = 0`` in the paper's bound gives the same ``G`` for every
    column m (the authors' code computes it as
    ``(1/lam) K_WW (K_WW/lam + K_WX K_XW)^-1 K_WW``). Computed without an
    inverse of ``K_WW``, through its square root ``L = L_WW``::

        M = I + lam (A L)^T (A L) = R R^T
        G = L M^-1 L^T = S S^T,   S = L R^-T

    and the lower factor of ``G`` from a QR decomposition ``S^T = Q U``:
    ``G = U^T U``, so ``chol(G) = U^T`` with its column signs made positive.
    ``M``'s eigenvalues are at least 1, so this is well conditioned whatever
    ``lam`` and ``A``.

    Args:
        L_WW: (K, K) lower Cholesky factor of (jittered) ``K_WW``.
        A: (N, K) conditional mean matrix (:func:`conditional_mean_matrix`).
        lam: scalar noise precision ``lambda`` > 0.

    Returns:
        :class:`OptimalCovariance` ``(cov, chol)``, both (K, K).
    """
    L_WW = jnp.asarray(L_WW)
    A = jnp.asarray(A)
    if A.ndim != 2 or A.shape[1] != L_WW.shape[0]:
        raise ValueError(f"A must be (N, {L_WW.shape[0]}) to match L_WW, got shape {A.shape}")
    k = L_WW.shape[0]
    AL = A @ L_WW
    M = jnp.eye(k, dtype=AL.dtype) + lam * (AL.T @ AL)
    R = cholesky(M)
    # S^T = R^-1 L^T
    S_T = solve_lower(R, L_WW.T)
    U = jnp.linalg.qr(S_T, mode="r")
    signs = jnp.where(jnp.diagonal(U) < 0, -1.0, 1.0).astype(U.dtype)
    chol = U.T * signs[None, :]
    cov = S_T.T @ S_T
    return OptimalCovariance(0.5 * (cov + cov.T), chol)


class LayerMoments(NamedTuple):
    """What a sparse GP layer ``B | V ~ N(A V, diag(sigma_b))`` needs of its kernel.

    Attributes:
        L_WW: (K, K) lower Cholesky factor of the jittered ``K_WW``.
        A: (N, K) ``K_XW K_WW^-1``.
        sigma_b: (N,) the FITC diagonal ``diag(K_XX - K_XW K_WW^-1 K_WX)``.
    """

    L_WW: jax.Array
    A: jax.Array
    sigma_b: jax.Array


def layer_moments(x: Any, W: Any, kernel: Any) -> LayerMoments:
    """``L_WW``, ``A`` and the FITC diagonal of inputs ``x`` (N, d) and inducing inputs ``W`` (K, d).

    ``kernel`` is any covariance with ``kernel(x1, x2)`` (cross-covariance),
    ``kernel.gram(x)``, ``kernel.diag(x)`` and a scalar ``kernel.variance``
    (which scales the jitter), e.g. :class:`~dgpirl_ppl.gp.ARDSquaredExponential`.

    Args:
        x: (N, d) inputs.
        W: (K, d) inducing inputs.
        kernel: the covariance, as above.

    Returns:
        :class:`LayerMoments` ``(L_WW, A, sigma_b)``: the (K, K) lower Cholesky
        factor of the jittered ``K_WW``, the (N, K) matrix ``K_xW K_WW^-1`` and
        the (N,) FITC diagonal.
    """
    L_WW = cholesky(add_jitter(kernel.gram(W), kernel.variance))
    K_xW = kernel(x, W)
    A = conditional_mean_matrix(K_xW, L_WW)
    return LayerMoments(L_WW, A, fitc_diagonal(kernel.diag(x), K_xW, L_WW))


def fitc_scale(sigma_b: Any, variance: Any) -> jax.Array:
    """(N, 1) standard deviations of B given V: ``sqrt(sigma_b + jitter)``, jitter ~ ``variance``.

    Args:
        sigma_b: (N,) FITC diagonal (:func:`fitc_diagonal`).
        variance: scalar kernel variance; the jitter is :func:`jitter` of it.

    Returns:
        (N, 1) array.
    """
    sigma_b = jnp.asarray(sigma_b)
    return jnp.sqrt(sigma_b + jitter(variance, sigma_b.dtype))[:, None]


def dtc_factors(x: Any, Z: Any, kernel: Any) -> tuple[jax.Array, jax.Array]:
    """``(L_ZZ, K_xZ)`` of a DTC GP with inducing inputs ``Z`` (K, d), for :func:`dtc_mean`.

    Args:
        x: (N, d) inputs.
        Z: (K, d) inducing inputs.
        kernel: the covariance, as in :func:`layer_moments`.

    Returns:
        ``(L_ZZ, K_xZ)``: the (K, K) lower Cholesky factor of the jittered
        ``K_ZZ`` and the (N, K) cross-covariance.
    """
    return cholesky(add_jitter(kernel.gram(Z), kernel.variance)), kernel(x, Z)
