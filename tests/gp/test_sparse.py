"""Tests for dgpirl_ppl.gp.sparse against dense inverse formulas (float64)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from dgpirl_ppl.gp import (
    add_jitter,
    ard_se,
    ard_se_diag,
    ard_se_gram,
    cholesky,
    conditional_mean_matrix,
    dtc_mean,
    fitc_diagonal,
    kl_gaussians,
    optimal_inducing_covariance,
)

VAR = 1.3
LAM = np.array([0.8, 2.0, 0.5])


@pytest.fixture
def setup():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(25, 3))
    W = X[[1, 4, 7, 11, 19, 22]]  # inducing inputs are a subset of X, as in DGP-IRL
    K_WW = np.asarray(add_jitter(ard_se_gram(W, VAR, LAM), VAR))
    K_XW = np.asarray(ard_se(X, W, VAR, LAM))
    return X, W, K_WW, K_XW, cholesky(K_WW)


def test_conditional_mean_matrix(setup):
    _, _, K_WW, K_XW, L = setup
    A = conditional_mean_matrix(K_XW, L)
    assert A.shape == (25, 6)
    assert_allclose(A, K_XW @ np.linalg.inv(K_WW), rtol=1e-9, atol=1e-11)
    with pytest.raises(ValueError, match="K_XW must be"):
        conditional_mean_matrix(K_XW[:, :5], L)


def test_fitc_diagonal(setup):
    X, W, K_WW, K_XW, L = setup
    K_XX = np.asarray(ard_se_gram(X, VAR, LAM))
    dense = np.diag(K_XX - K_XW @ np.linalg.inv(K_WW) @ K_XW.T)
    sigma = fitc_diagonal(ard_se_diag(X, VAR), K_XW, L)
    assert sigma.shape == (25,)
    assert_allclose(sigma, np.maximum(dense, 0), rtol=1e-8, atol=1e-10)
    assert np.all(np.asarray(sigma) >= 0)
    # at the inducing inputs only the jitter is left
    assert np.all(np.asarray(sigma)[[1, 4, 7, 11, 19, 22]] < 1e-5 * VAR)
    with pytest.raises(ValueError, match="kdiag_X must have shape"):
        fitc_diagonal(np.ones(3), K_XW, L)


def test_fitc_diagonal_clips_negative_rounding():
    W = np.zeros((2, 1)) + np.array([[0.0], [1e-9]])  # nearly duplicate inducing inputs
    K_WW = ard_se_gram(W, 1.0, np.ones(1))
    L = cholesky(add_jitter(K_WW, 1.0, scale=1e-14))
    sigma = fitc_diagonal(np.ones(2), ard_se(W, W, 1.0, np.ones(1)), L)
    assert np.all(np.asarray(sigma) >= 0)


@pytest.mark.parametrize("f_shape", [(6,), (6, 2)])
def test_dtc_mean(setup, f_shape):
    _, _, K_WW, K_XW, L = setup
    f = np.random.default_rng(1).normal(size=f_shape)
    assert_allclose(dtc_mean(K_XW, L, f), K_XW @ np.linalg.solve(K_WW, f), rtol=1e-9, atol=1e-11)
    with pytest.raises(ValueError, match="f must be"):
        dtc_mean(K_XW, L, np.ones(5))


@pytest.mark.parametrize("lam", [0.5, 50.0, 1e6])
def test_optimal_inducing_covariance_matches_dense_formulas(setup, lam):
    _, _, K_WW, K_XW, L = setup
    A = np.asarray(conditional_mean_matrix(K_XW, L))
    G, C = optimal_inducing_covariance(L, A, lam)
    dense = np.linalg.inv(np.linalg.inv(K_WW) + lam * A.T @ A)
    # the authors' form: (1/lam) K_WW (K_WW/lam + K_WX K_XW)^-1 K_WW
    authors = K_WW @ np.linalg.solve(K_WW / lam + K_XW.T @ K_XW, K_WW) / lam
    scale = np.abs(dense).max()
    assert_allclose(G, dense, rtol=1e-7, atol=1e-9 * scale)
    assert_allclose(G, authors, rtol=1e-6, atol=1e-9 * scale)
    assert_allclose(G, np.asarray(G).T, atol=0)
    C = np.asarray(C)
    assert_allclose(C, np.tril(C), atol=0)
    assert np.all(np.diag(C) > 0)
    assert_allclose(C @ C.T, G, rtol=1e-9, atol=1e-12 * scale)


def test_optimal_covariance_is_the_stationary_point_of_the_bound(setup):
    # The G-dependent part of the paper's bound for one column:
    #   -KL(N(v, G) || N(0, K_WW)) - (lam / 2) tr(A G A^T)
    _, _, _, K_XW, L = setup
    A = conditional_mean_matrix(K_XW, L)
    lam = 7.0
    v = jnp.asarray(np.random.default_rng(2).normal(size=6))

    def bound(C):
        return -kl_gaussians(v, C, L) - 0.5 * lam * jnp.sum((A @ C) ** 2)

    _, C_opt = optimal_inducing_covariance(L, A, lam)
    g = jax.jit(jax.grad(bound))(C_opt)
    assert_allclose(np.tril(g), 0.0, atol=1e-8)
    # and it beats a perturbed factor
    assert bound(C_opt) > bound(C_opt * 1.05)


def test_sparse_pipeline_is_jittable_and_differentiable(setup):
    X, W, _, _, _ = setup
    v = jnp.asarray(np.random.default_rng(3).normal(size=6))

    @jax.jit
    def objective(lam_ls, W):
        K_WW = add_jitter(ard_se_gram(W, VAR, lam_ls), VAR)
        L = cholesky(K_WW)
        K_XW = ard_se(X, W, VAR, lam_ls)
        A = conditional_mean_matrix(K_XW, L)
        G, C = optimal_inducing_covariance(L, A, 3.0)
        sigma = fitc_diagonal(ard_se_diag(X, VAR), K_XW, L)
        return jnp.sum(A @ v) + jnp.sum(sigma) + jnp.trace(G) + jnp.sum(jnp.log(jnp.diag(C)))

    g_l, g_w = jax.grad(objective, argnums=(0, 1))(jnp.asarray(LAM), jnp.asarray(W))
    assert np.all(np.isfinite(g_l)) and np.all(np.isfinite(g_w))
    eps = 1e-6
    e = np.zeros(3)
    e[1] = eps
    fd = (objective(LAM + e, W) - objective(LAM - e, W)) / (2 * eps)
    assert_allclose(g_l[1], fd, rtol=1e-5)
    # forward mode through the QR and Cholesky
    _, t = jax.jvp(lambda l: objective(l, W), (jnp.asarray(LAM),), (jnp.asarray(e / eps),))
    assert_allclose(t, g_l[1], rtol=1e-8)


def test_dtype_follows_float32(setup):
    X, W, _, _, _ = setup
    X, W, lam = (np.asarray(a, np.float32) for a in (X, W, LAM))
    var = np.float32(VAR)
    L = cholesky(add_jitter(ard_se_gram(W, var, lam), var))
    K_XW = ard_se(X, W, var, lam)
    A = conditional_mean_matrix(K_XW, L)
    G, C = optimal_inducing_covariance(L, A, np.float32(5.0))
    assert A.dtype == G.dtype == C.dtype == jnp.float32
    assert fitc_diagonal(ard_se_diag(X, var), K_XW, L).dtype == jnp.float32
