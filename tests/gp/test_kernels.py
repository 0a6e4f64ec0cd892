"""Tests for dgpirl_ppl.gp.kernels (float64 via tests/conftest.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from dgpirl_ppl.gp import (
    ARDMatern52,
    ARDSquaredExponential,
    ard_se,
    ard_se_diag,
    ard_se_gram,
    default_hyperparameters,
    noise_factor,
    scaled_squared_distance,
)


def _naive_ard_se(x1, x2, variance, lam):
    out = np.empty((x1.shape[0], x2.shape[0]))
    for i in range(x1.shape[0]):
        for j in range(x2.shape[0]):
            out[i, j] = variance * np.exp(-0.5 * np.sum(lam * (x1[i] - x2[j]) ** 2))
    return out


def _toolkit_uniform_noise(X_u, X_f, rbf_var, inv_widths, noise_var):
    """Direct NumPy transcription of gpirlkernel.m (warp_x = 0) for K_uu and K_uf."""
    n = X_u.shape[0]
    iw_sqrt = np.sqrt(inv_widths)
    X_u_scaled = iw_sqrt * X_u
    X_f_scaled = iw_sqrt * X_f
    mask_mat = np.ones((n, n)) - np.eye(n)
    nconst = np.exp(-0.5 * noise_var * np.sum(inv_widths))
    nmat = nconst * np.ones((n, n)) + (1 - nconst) * np.eye(n)
    su = np.sum(X_u_scaled**2, axis=1)
    d_uu = su[:, None] + su[None, :] - 2 * X_u_scaled @ X_u_scaled.T
    d_uu = np.maximum(d_uu, 0)
    K_uu = rbf_var * np.exp(-0.5 * d_uu) * nmat
    sf = np.sum(X_f_scaled**2, axis=1)
    d_uf = su[:, None] + sf[None, :] - 2 * X_u_scaled @ X_f_scaled.T
    d_uf = np.maximum(d_uf, 0)
    K_uf = nconst * rbf_var * np.exp(-0.5 * d_uf)
    del mask_mat
    return K_uu, K_uf


@pytest.fixture
def data():
    rng = np.random.default_rng(0)
    x1 = rng.normal(size=(7, 3))
    x2 = rng.normal(size=(5, 3))
    lam = rng.uniform(0.2, 3.0, size=3)
    return x1, x2, 1.7, lam


@pytest.mark.parametrize("method", ["auto", "direct", "expand"])
def test_ard_se_matches_naive_double_loop(data, method):
    x1, x2, variance, lam = data
    K = ard_se(x1, x2, variance, lam, method=method)
    assert K.shape == (7, 5)
    assert_allclose(K, _naive_ard_se(x1, x2, variance, lam), rtol=1e-12, atol=1e-14)


def test_scalar_inverse_lengthscale_broadcasts(data):
    x1, x2, variance, _ = data
    assert_allclose(
        ard_se(x1, x2, variance, 0.7),
        _naive_ard_se(x1, x2, variance, np.full(3, 0.7)),
        rtol=1e-12,
    )
    # the noise factor also sums over all D dimensions for a scalar Lambda
    assert_allclose(
        ard_se(x1, x2, variance, 0.7, noise_var=0.1),
        ard_se(x1, x2, variance, np.full(3, 0.7), noise_var=0.1),
        rtol=1e-12,
    )


@pytest.mark.parametrize("noise_var", [0.0, 0.05])
def test_gram_symmetric_psd_with_exact_diagonal(data, noise_var):
    x1, _, variance, lam = data
    x = np.concatenate([x1, x1[:2]])  # duplicates make it singular when noise_var = 0
    K = np.asarray(ard_se_gram(x, variance, lam, noise_var=noise_var))
    assert_allclose(K, K.T, rtol=0, atol=0)
    assert_allclose(np.diag(K), variance, rtol=0, atol=0)
    assert np.linalg.eigvalsh(K).min() > -1e-12 * variance
    assert_allclose(ard_se_diag(x, variance), np.diag(K), rtol=0)


def test_gram_without_noise_equals_cross_covariance(data):
    x1, _, variance, lam = data
    assert_allclose(ard_se_gram(x1, variance, lam), ard_se(x1, x1, variance, lam), rtol=1e-13)


def test_uniform_noise_variant_matches_toolkit_transcription(data):
    x1, x2, variance, lam = data
    noise_var = 0.3
    K_uu, K_uf = _toolkit_uniform_noise(x1, x2, variance, lam, noise_var)
    assert_allclose(ard_se_gram(x1, variance, lam, noise_var=noise_var), K_uu, rtol=1e-11)
    assert_allclose(ard_se(x1, x2, variance, lam, noise_var=noise_var), K_uf, rtol=1e-11)
    # cross-covariance of a set with itself is scaled everywhere, diagonal included
    c = np.exp(-0.5 * noise_var * lam.sum())
    assert_allclose(noise_factor(lam, noise_var), c, rtol=1e-14)
    assert_allclose(np.diag(ard_se(x1, x1, variance, lam, noise_var=noise_var)), c * variance)
    # and the Gram matrix is c K_0 + (1 - c) beta I
    K0 = ard_se_gram(x1, variance, lam)
    expected = c * K0 + (1 - c) * variance * np.eye(7)
    assert_allclose(ard_se_gram(x1, variance, lam, noise_var=noise_var), expected, rtol=1e-12)


def test_expanded_distance_is_nonnegative_and_accurate_far_from_origin():
    rng = np.random.default_rng(1)
    base = 1e4 + rng.normal(size=(1, 4))
    x = base + 1e-6 * rng.normal(size=(30, 4))  # near-duplicates far from 0
    lam = np.ones(4)
    direct = np.asarray(scaled_squared_distance(x, x, lam, method="direct"))
    expand = np.asarray(scaled_squared_distance(x, x, lam, method="expand"))
    assert expand.min() >= 0.0
    # centring keeps the cancellation error at the scale of the spread, not of 1e4
    assert_allclose(expand, direct, atol=1e-15)


def test_distance_handles_zero_inverse_lengthscale_gradients():
    rng = np.random.default_rng(2)
    x1, x2 = rng.normal(size=(4, 3)), rng.normal(size=(3, 3))
    lam = jnp.array([0.0, 1.0, 2.0])
    for method in ("direct", "expand"):
        g = jax.jit(jax.grad(lambda l, m=method: jnp.sum(ard_se(x1, x2, 1.0, l, method=m))))(lam)
        assert np.all(np.isfinite(g))


def test_gradients_match_finite_differences(data):
    x1, x2, variance, lam = data

    def f(params):
        v, l, x = params
        return jnp.sum(jnp.sin(ard_se(x, x2, v, l, noise_var=0.02)))

    _assert_grad_is_central_difference(jax.jit(f), (variance, lam, x1))


def _assert_grad_is_central_difference(f, params, eps=1e-6):
    """jax.grad of ``f`` at ``params`` (a tuple of arrays) against central
    differences, in the first four entries of each."""
    params = tuple(jnp.asarray(p) for p in params)
    grads = jax.grad(f)(params)
    for k, p in enumerate(params):
        flat = np.asarray(p, dtype=float).ravel()
        for idx in range(min(flat.size, 4)):
            up, dn = flat.copy(), flat.copy()
            up[idx] += eps
            dn[idx] -= eps
            p_up, p_dn = list(params), list(params)
            p_up[k], p_dn[k] = (jnp.asarray(a.reshape(np.shape(p))) for a in (up, dn))
            fd = (f(tuple(p_up)) - f(tuple(p_dn))) / (2 * eps)
            assert np.isfinite(np.ravel(grads[k])[idx])
            assert_allclose(np.ravel(grads[k])[idx], fd, rtol=1e-6, atol=1e-8)


def test_forward_mode_and_hessian(data):
    x1, x2, variance, lam = data
    f = lambda l: jnp.sum(ard_se(x1, x2, variance, l))  # noqa: E731
    H = jax.jit(jax.hessian(f))(jnp.asarray(lam))
    assert H.shape == (3, 3) and np.all(np.isfinite(H))
    assert_allclose(H, H.T, rtol=1e-10)
    _, t = jax.jit(lambda l: jax.jvp(f, (l,), (jnp.ones(3),)))(jnp.asarray(lam))
    assert_allclose(t, jnp.sum(jax.jit(jax.grad(f))(jnp.asarray(lam))), rtol=1e-10)


def test_kernel_object_is_a_jittable_pytree(data):
    x1, x2, variance, lam = data
    kern = ARDSquaredExponential(jnp.asarray(variance), jnp.asarray(lam), jnp.asarray(0.01))
    leaves = jax.tree_util.tree_leaves(kern)
    assert len(leaves) == 3
    K = jax.jit(lambda k, a, b: k(a, b))(kern, x1, x2)
    assert_allclose(K, ard_se(x1, x2, variance, lam, noise_var=0.01), rtol=1e-13)
    assert_allclose(kern(x1), kern.gram(x1), rtol=0)
    assert_allclose(kern.diag(x1), np.full(7, variance))
    g = jax.grad(lambda k: jnp.sum(k(x1, x2)))(kern)
    assert isinstance(g, ARDSquaredExponential)
    assert "ARDSquaredExponential" in repr(kern)


def test_dtype_follows_float32_inputs(data):
    x1, x2, _, lam = data
    x1, x2, lam = (np.asarray(a, np.float32) for a in (x1, x2, lam))
    variance = np.float32(1.5)
    assert ard_se(x1, x2, variance, lam).dtype == jnp.float32
    assert ard_se_gram(x1, variance, lam, noise_var=np.float32(0.1)).dtype == jnp.float32
    assert ard_se_diag(x1, variance).dtype == jnp.float32
    d = default_hyperparameters(x1)
    assert all(a.dtype == jnp.float32 for a in d)


def test_bad_shapes_raise_with_argument_names(data):
    x1, x2, variance, lam = data
    with pytest.raises(ValueError, match="x1 must be a 2-d"):
        ard_se(x1[0], x2, variance, lam)
    with pytest.raises(ValueError, match="same number of columns"):
        ard_se(x1, x2[:, :2], variance, lam)
    with pytest.raises(ValueError, match="inv_lengthscales must be"):
        ard_se(x1, x2, variance, lam[:2])
    with pytest.raises(ValueError, match="method must be"):
        scaled_squared_distance(x1, x2, lam, method="fast")


def test_default_hyperparameters_follow_the_authors():
    rng = np.random.default_rng(3)
    X = rng.uniform(0, 5, size=(50, 3)) * np.array([1.0, 2.0, 0.5])
    d = default_hyperparameters(X)
    span = X.max(0) - X.min(0)
    assert_allclose(d.inv_lengthscales, 10.0 / span**2, rtol=1e-13)
    assert_allclose(d.variance, np.var(X, axis=0, ddof=1).max(), rtol=1e-13)
    assert_allclose(d.noise_var, 1e-3 / np.sum(10.0 / span**2), rtol=1e-13)
    assert_allclose(noise_factor(d.inv_lengthscales, d.noise_var), np.exp(-0.5e-3), rtol=1e-13)
    d2 = default_hyperparameters(X, lengthscale_factor=1.0, variance_factor=2.0)
    assert_allclose(d2.inv_lengthscales, 1.0 / span**2, rtol=1e-13)
    assert_allclose(d2.variance, 2 * np.var(X, axis=0, ddof=1).max(), rtol=1e-13)
    # jittable
    dj = jax.jit(default_hyperparameters)(X)
    assert_allclose(dj.inv_lengthscales, d.inv_lengthscales, rtol=1e-14)


def test_default_hyperparameters_guard_constant_columns():
    rng = np.random.default_rng(4)
    X = np.column_stack([rng.normal(size=20), np.full(20, 3.0)])
    d = default_hyperparameters(X)
    assert np.all(np.isfinite(d.inv_lengthscales))
    assert d.inv_lengthscales[1] == 0.0  # ignored, as if dropped (the authors drop it)
    assert_allclose(d.variance, np.var(X[:, 0], ddof=1), rtol=1e-13)
    flat = default_hyperparameters(np.ones((5, 2)))
    assert_allclose(flat.variance, 1.0)
    assert_allclose(flat.inv_lengthscales, 0.0)
    assert_allclose(flat.noise_var, 0.0)
    with pytest.raises(ValueError, match="at least 2 rows"):
        default_hyperparameters(np.ones((1, 2)))
    # integer features are promoted to a floating dtype
    assert jnp.issubdtype(
        default_hyperparameters(np.eye(3, dtype=int)).variance.dtype, jnp.floating
    )


def _naive_matern52(x1, x2, variance, lam):
    out = np.empty((x1.shape[0], x2.shape[0]))
    for i in range(x1.shape[0]):
        for j in range(x2.shape[0]):
            r = np.sqrt(5.0 * np.sum(lam * (x1[i] - x2[j]) ** 2))
            out[i, j] = variance * (1 + r + r**2 / 3) * np.exp(-r)
    return out


def test_matern52_matches_naive_double_loop_and_is_a_pytree(data):
    x1, x2, variance, lam = data
    kern = ARDMatern52(jnp.asarray(variance), jnp.asarray(lam))
    assert_allclose(kern(x1, x2), _naive_matern52(x1, x2, variance, lam), rtol=1e-12)
    assert_allclose(kern.gram(x1), _naive_matern52(x1, x1, variance, lam), rtol=1e-12)
    assert_allclose(np.diag(kern.gram(x1)), kern.diag(x1), rtol=0)
    assert np.linalg.eigvalsh(np.asarray(kern.gram(x1))).min() > 0
    K = jax.jit(lambda k, a, b: k(a, b))(kern, x1, x2)
    assert_allclose(K, kern(x1, x2), rtol=1e-13)
    assert "ARDMatern52" in repr(kern)


def test_matern52_gradients_are_finite_at_coinciding_inputs_and_match_fd(data):
    x1, x2, variance, lam = data
    x2 = np.concatenate([x2, x1[:2]])  # two coinciding pairs

    def f(params):
        v, l, x = params
        return jnp.sum(jnp.sin(ARDMatern52(v, l)(x, x2))) + jnp.sum(ARDMatern52(v, l).gram(x))

    grads = jax.grad(f)((jnp.asarray(variance), jnp.asarray(lam), jnp.asarray(x1)))
    assert all(np.all(np.isfinite(g)) for g in grads)
    _assert_grad_is_central_difference(f, (variance, lam, x1))
