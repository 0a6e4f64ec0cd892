"""Tests for dgpirl_ppl.gp.linalg against dense NumPy/SciPy formulas (float64)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.stats import multivariate_normal

from dgpirl_ppl.gp import (
    JITTER_SCALE,
    add_jitter,
    ard_se_gram,
    check_cholesky,
    cho_solve,
    cholesky,
    gaussian_logpdf,
    jitter,
    kl_gaussians,
    kl_gaussians_sum,
    logdet_from_cholesky,
)

N = 6


def _spd(seed, n=N):
    rng = np.random.default_rng(seed)
    B = rng.normal(size=(n, n))
    return B @ B.T + 0.5 * np.eye(n)


def _dense_kl(m, S, K):
    Ki = np.linalg.inv(K)
    return 0.5 * (
        np.trace(Ki @ S) + m @ Ki @ m - len(m) + np.linalg.slogdet(K)[1] - np.linalg.slogdet(S)[1]
    )


def _central_diff(f, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    g = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        up, dn = x.copy(), x.copy()
        up[idx] += eps
        dn[idx] -= eps
        g[idx] = (float(f(up)) - float(f(dn))) / (2 * eps)
    return g


@pytest.mark.parametrize("rhs_shape", [(N,), (N, 3)])
def test_cho_solve_matches_dense_solve(rhs_shape):
    K = _spd(0)
    B = np.random.default_rng(1).normal(size=rhs_shape)
    L = cholesky(K)
    assert_allclose(np.tril(L), L, atol=0)
    assert_allclose(cho_solve(L, B), np.linalg.solve(K, B), rtol=1e-10, atol=1e-12)


def test_cholesky_symmetrises_and_batches():
    K = _spd(2)
    asym = K + np.triu(np.full_like(K, 1e-3), 1) - np.tril(np.full_like(K, 1e-3), -1)
    assert_allclose(cholesky(asym), np.linalg.cholesky(K), rtol=1e-12)
    batch = np.stack([K, _spd(3)])
    assert_allclose(cholesky(batch)[1], np.linalg.cholesky(_spd(3)), rtol=1e-12)
    with pytest.raises(ValueError, match="K must be a square"):
        cholesky(np.ones((3, 2)))


def test_logdet_matches_slogdet():
    K = _spd(4)
    assert_allclose(logdet_from_cholesky(cholesky(K)), np.linalg.slogdet(K)[1], rtol=1e-12)


def test_gaussian_logpdf_matches_scipy():
    K = _spd(5)
    L = cholesky(K)
    rng = np.random.default_rng(6)
    x = rng.normal(size=N)
    X = rng.normal(size=(N, 4))
    mu = rng.normal(size=N)
    mvn = multivariate_normal(np.zeros(N), K)
    assert_allclose(gaussian_logpdf(x, L), mvn.logpdf(x), rtol=1e-11)
    out = gaussian_logpdf(X, L)
    assert out.shape == (4,)
    assert_allclose(out, mvn.logpdf(X.T), rtol=1e-11)
    assert_allclose(
        gaussian_logpdf(x, L, mean=mu), multivariate_normal(mu, K).logpdf(x), rtol=1e-11
    )
    with pytest.raises(ValueError, match="x must have shape"):
        gaussian_logpdf(np.ones(N + 1), L)


def test_gaussian_logpdf_gradients_vs_finite_differences():
    K = _spd(7)
    x = np.random.default_rng(8).normal(size=N)
    # gradient in x: -K^{-1} x, also by central differences
    g = jax.grad(lambda v: gaussian_logpdf(v, cholesky(K)))(jnp.asarray(x))
    assert_allclose(g, -np.linalg.solve(K, x), rtol=1e-10)
    assert_allclose(g, _central_diff(lambda v: gaussian_logpdf(v, cholesky(K)), x), rtol=1e-6)
    # gradient in the covariance (through the Cholesky factor)
    f = jax.jit(lambda M: gaussian_logpdf(x, cholesky(M)))
    gK = jax.grad(f)(jnp.asarray(K))
    Ki = np.linalg.inv(K)
    dense = 0.5 * (Ki @ np.outer(x, x) @ Ki - Ki)  # symmetric matrix derivative
    assert_allclose(gK, dense, rtol=1e-8, atol=1e-10)
    # Hessian in x is -K^{-1} (forward-over-reverse works)
    H = jax.jit(jax.hessian(lambda v: gaussian_logpdf(v, cholesky(K))))(jnp.asarray(x))
    assert_allclose(H, -Ki, rtol=1e-9, atol=1e-12)


def test_kl_matches_dense_formula_and_vanishes_at_prior():
    K = _spd(9)
    S = _spd(10) * 0.3
    m = np.random.default_rng(11).normal(size=N)
    kl = kl_gaussians(m, cholesky(S), cholesky(K))
    assert_allclose(kl, _dense_kl(m, S, K), rtol=1e-10)
    assert_allclose(kl_gaussians(np.zeros(N), cholesky(K), cholesky(K)), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="mean must be a"):
        kl_gaussians(np.zeros((N, 2)), cholesky(S), cholesky(K))


def test_kl_sum_shared_and_per_column():
    K = _spd(12)
    rng = np.random.default_rng(13)
    M = rng.normal(size=(N, 3))
    Ss = [_spd(20 + j) * 0.2 for j in range(3)]
    Cs = np.stack([np.linalg.cholesky(S) for S in Ss])
    L = cholesky(K)
    expected = sum(_dense_kl(M[:, j], Ss[j], K) for j in range(3))
    assert_allclose(kl_gaussians_sum(M, Cs, L), expected, rtol=1e-10)
    shared = sum(_dense_kl(M[:, j], Ss[0], K) for j in range(3))
    assert_allclose(kl_gaussians_sum(M, Cs[0], L), shared, rtol=1e-10)
    with pytest.raises(ValueError, match="cov_chols_q must be"):
        kl_gaussians_sum(M, Cs[:2], L)
    with pytest.raises(ValueError, match="means must be"):
        kl_gaussians_sum(M[:, 0], Cs[0], L)


def test_kl_gradients_vs_finite_differences():
    K = _spd(14)
    C = np.linalg.cholesky(_spd(15) * 0.4)
    m = np.random.default_rng(16).normal(size=N)
    L = np.linalg.cholesky(K)
    f = jax.jit(kl_gaussians)
    gm, gC = jax.grad(f, argnums=(0, 1))(jnp.asarray(m), jnp.asarray(C), jnp.asarray(L))
    assert_allclose(gm, np.linalg.solve(K, m), rtol=1e-10)
    assert_allclose(gm, _central_diff(lambda v: f(v, C, L), m), rtol=1e-6)
    fd_C = _central_diff(lambda c: f(m, c, L), C)
    assert_allclose(np.tril(gC), np.tril(fd_C), rtol=1e-5, atol=1e-7)
    # forward mode agrees with reverse mode
    _, t = jax.jvp(lambda v: f(v, C, L), (jnp.asarray(m),), (jnp.ones(N),))
    assert_allclose(t, np.sum(gm), rtol=1e-10)


def test_jitter_scale_and_dtype():
    assert JITTER_SCALE[np.dtype(np.float64)] == 1e-6
    assert JITTER_SCALE[np.dtype(np.float32)] == 1e-4
    assert_allclose(jitter(2.0, jnp.float64), 2e-6)
    assert jitter(2.0, jnp.float32).dtype == jnp.float32
    assert_allclose(jitter(2.0, jnp.float32), 2e-4, rtol=1e-6)
    assert_allclose(jitter(2.0, jnp.float64, scale=1e-3), 2e-3)
    K = _spd(17)
    assert_allclose(add_jitter(K, 3.0) - K, 3e-6 * np.eye(N), atol=1e-15)
    # default relative to the largest diagonal entry
    assert_allclose(add_jitter(K) - K, 1e-6 * K.diagonal().max() * np.eye(N), atol=1e-15)
    with pytest.raises(ValueError, match="K must be a square"):
        add_jitter(np.ones(3))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_jitter_keeps_cholesky_finite_for_duplicate_inputs(dtype):
    rng = np.random.default_rng(18)
    base = rng.uniform(0, 1, size=(10, 2))
    x = np.concatenate([base, base, base[:4]]).astype(dtype)  # rank-deficient K
    variance = dtype(2.5)
    K = ard_se_gram(x, variance, np.asarray([0.1, 0.1], dtype))  # long lengthscales too
    assert np.linalg.matrix_rank(np.asarray(K, np.float64)) < x.shape[0]
    L = cholesky(add_jitter(K, variance))
    assert L.dtype == dtype
    assert bool(jnp.all(jnp.isfinite(L)))
    check_cholesky(L)


def test_check_cholesky_flags_failure():
    bad = cholesky(np.array([[1.0, 2.0], [2.0, 1.0]]))  # indefinite
    assert not bool(jnp.all(jnp.isfinite(bad)))
    with pytest.raises(ValueError, match="Cholesky factorisation of K_WW failed"):
        check_cholesky(bad, "K_WW")
    # inside jit it passes the tracer through unchecked
    out = jax.jit(lambda a: check_cholesky(a))(jnp.eye(2))
    assert_allclose(out, np.eye(2))
