"""Gradients through the soft fixed point: finite differences, closed form, jvp, hessian."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

import dgpirl_ppl as dp

from . import reference as ref

GAMMA = 0.9


@pytest.fixture(scope="module")
def problem():
    S, A, K = 12, 3, 3
    succ, probs = ref.random_mdp(7, S, A, K)
    mdp = dp.TabularMDP(succ, probs, GAMMA)
    rng = np.random.default_rng(0)
    true_r = rng.normal(size=S)
    _, _, pi = ref.soft_vi(ref.dense(succ, probs), true_r, GAMMA)
    demos = dp.sample_demonstrations(jax.random.PRNGKey(3), mdp, pi, num=6, length=5)
    reward = jnp.asarray(rng.normal(size=S))
    return mdp, demos, reward, ref.dense(succ, probs)


def _ll(mdp, demos):
    return lambda r: dp.maxent_log_likelihood(mdp, r, demos, tol=1e-13)


def _central_fd(f, x, h=1e-5):
    x = np.asarray(x, np.float64)
    g = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (float(f(x + e)) - float(f(x - e))) / (2 * h)
    return g


def test_grad_matches_finite_differences(problem):
    mdp, demos, reward, _ = problem
    f = _ll(mdp, demos)
    g = jax.grad(f)(reward)
    assert_allclose(g, _central_fd(f, reward), atol=1e-7)


def test_grad_matches_closed_form(problem):
    """dL/dr = counts - (I - gamma P_pi^T)^-1 init, init = sum_i [e_s - gamma P(.|s, a)]."""
    mdp, demos, reward, P = problem
    g = jax.grad(_ll(mdp, demos))(reward)
    _, _, pi = ref.soft_vi(P, np.asarray(reward), GAMMA)
    S = P.shape[0]
    counts = np.zeros(S)
    init = np.zeros(S)
    for s, a in zip(
        np.asarray(demos.states).ravel(), np.asarray(demos.actions).ravel(), strict=True
    ):
        counts[s] += 1
        init[s] += 1
        init -= GAMMA * P[s, a]
    P_pi = np.einsum("sa,sat->st", pi, P)
    expected = counts - np.linalg.solve(np.eye(S) - GAMMA * P_pi.T, init)
    assert_allclose(g, expected, atol=1e-9)


def test_state_action_reward_gradient(problem):
    mdp, demos, _, _ = problem
    r = jnp.asarray(np.random.default_rng(5).normal(size=(mdp.num_states, mdp.num_actions)))
    f = _ll(mdp, demos)
    assert_allclose(jax.grad(f)(r), _central_fd(f, r), atol=1e-7)


def test_jvp_equals_grad_dot_tangent(problem):
    mdp, demos, reward, _ = problem
    f = _ll(mdp, demos)
    t = jnp.asarray(np.random.default_rng(1).normal(size=reward.shape))
    _, tangent_out = jax.jvp(f, (reward,), (t,))
    assert_allclose(tangent_out, jnp.dot(jax.grad(f)(reward), t), rtol=1e-9, atol=1e-10)
    # Forward-mode Jacobian of V as well.
    Jf = jax.jacfwd(lambda r: dp.soft_value_iteration(mdp, r, tol=1e-13).v)(reward)
    Jr = jax.jacrev(lambda r: dp.soft_value_iteration(mdp, r, tol=1e-13).v)(reward)
    assert_allclose(Jf, Jr, atol=1e-9)


def test_hessian_symmetric_and_matches_fd(problem):
    mdp, demos, reward, _ = problem
    f = _ll(mdp, demos)
    H = np.asarray(jax.hessian(f)(reward))
    assert_allclose(H, H.T, atol=1e-9)
    g = jax.jit(jax.grad(f))
    h = 1e-5
    fd = np.stack(
        [
            (np.asarray(g(reward + h * e)) - np.asarray(g(reward - h * e))) / (2 * h)
            for e in np.eye(len(reward))
        ]
    )
    assert_allclose(H, fd, atol=1e-6)
    # The MaxEnt log-likelihood is concave in a per-state reward.
    assert np.linalg.eigvalsh((H + H.T) / 2).max() < 1e-8


def test_gradients_of_policy_value_and_occupancy(problem):
    mdp, _, reward, P = problem
    S, A = mdp.num_states, mdp.num_actions
    pi = jnp.asarray(np.random.default_rng(2).dirichlet(np.ones(A), size=S))

    def pv(r):
        return dp.policy_value(mdp, pi, r).sum()

    assert_allclose(jax.grad(pv)(reward), _central_fd(pv, reward), atol=1e-7)

    def occ(logits):
        return jnp.dot(
            dp.occupancy(mdp, jax.nn.softmax(logits, -1)), jnp.arange(S, dtype=logits.dtype)
        )

    logits = jnp.log(pi)
    assert_allclose(jax.grad(occ)(logits), _central_fd(occ, logits), atol=1e-6)
    t = jnp.asarray(np.random.default_rng(4).normal(size=logits.shape))
    assert_allclose(jax.jvp(occ, (logits,), (t,))[1], jnp.sum(jax.grad(occ)(logits) * t), rtol=1e-8)


def test_memory_independent_of_iterations(problem):
    """The compiled gradient holds no per-iteration buffers: its jaxpr has no scan."""
    mdp, demos, reward, _ = problem
    jaxpr = jax.make_jaxpr(jax.grad(_ll(mdp, demos)))(reward)
    text = str(jaxpr)
    assert "scan" not in text
    assert "while" in text


def test_float32_gradient(problem):
    mdp, demos, reward, _ = problem
    g32 = jax.grad(lambda r: dp.maxent_log_likelihood(mdp, r, demos))(reward.astype(jnp.float32))
    g64 = jax.grad(_ll(mdp, demos))(reward)
    assert g32.dtype == jnp.float32
    assert_allclose(g32, g64, atol=2e-3)
