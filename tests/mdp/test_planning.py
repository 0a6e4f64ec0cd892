"""Planners against dense numpy brute force and the MATLAB toolkit's vectors."""

from __future__ import annotations

import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import dgpirl_ppl as dp
from dgpirl_ppl.mdp import planning

from . import reference as ref

DATA = Path(__file__).resolve().parents[1] / "data"

SHAPES = [(1, 1, 1), (6, 2, 1), (9, 3, 4), (25, 5, 5), (40, 4, 2)]


@pytest.mark.parametrize("S,A,K", SHAPES)
@pytest.mark.parametrize("per_action", [False, True])
def test_against_brute_force(S, A, K, per_action):
    succ, probs = ref.random_mdp(S * 100 + A * 10 + K, S, A, K)
    gamma = 0.85
    mdp = dp.TabularMDP(succ, probs, gamma)
    P = ref.dense(succ, probs)
    rng = np.random.default_rng(S)
    reward = rng.normal(size=(S, A) if per_action else (S,))

    q, v, pi = ref.soft_vi(P, reward, gamma)
    sol = dp.soft_value_iteration(mdp, reward, tol=1e-12)
    assert bool(sol.converged)
    # max|dV| <= tol bounds the error by tol / (1 - gamma).
    assert_allclose(sol.v, v, atol=1e-10)
    assert_allclose(sol.q, q, atol=1e-10)
    assert_allclose(sol.policy, pi, atol=1e-10)
    assert_allclose(sol.policy.sum(1), 1.0, atol=1e-12)

    qh, vh, ah = ref.hard_vi(P, reward, gamma)
    hard = dp.value_iteration(mdp, reward, tol=1e-13)
    assert_allclose(hard.v, vh, atol=1e-10)
    assert_allclose(hard.q, qh, atol=1e-10)
    assert_array_equal(hard.action, ah)  # random rewards: no ties
    assert_array_equal(hard.policy, np.eye(A)[ah])

    for policy in (pi, np.eye(A)[ah]):
        assert_allclose(
            dp.policy_value(mdp, policy, reward),
            ref.policy_value(P, policy, reward, gamma),
            atol=1e-10,
        )
        assert_allclose(dp.occupancy(mdp, policy), ref.occupancy(P, policy, gamma), atol=1e-12)
    start = rng.dirichlet(np.ones(S))
    assert_allclose(dp.occupancy(mdp, pi, start), ref.occupancy(P, pi, gamma, start), atol=1e-12)
    # Integer actions are accepted as a deterministic policy.
    assert_allclose(dp.occupancy(mdp, ah), ref.occupancy(P, np.eye(A)[ah], gamma), atol=1e-12)


def test_occupancy_mass():
    succ, probs = ref.random_mdp(3, 12, 3, 3)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    pi = np.full((12, 3), 1 / 3)
    assert_allclose(dp.occupancy(mdp, pi).sum(), 1 / (1 - 0.9), rtol=1e-12)


def _toolkit(name):
    d = np.load(DATA / f"{name}.npz")
    return d, dp.TabularMDP(d["sa_s_0based"], d["sa_p"], float(d["discount"]))


@pytest.mark.parametrize("name", ["ow16_det07", "ow16_det10", "bw12_det07", "bw12_det10"])
@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_toolkit_tight(name, k):
    d, mdp = _toolkit(name)
    r = d[f"r{k}_r"]
    reward = r[:, 0] if np.all(r == r[:, :1]) else r  # exercise both layouts
    sol = dp.soft_value_iteration(mdp, reward, tol=1e-12)
    assert_allclose(sol.v, d[f"r{k}_lin_v_tight"], atol=1e-8)
    assert_allclose(sol.q, d[f"r{k}_lin_q_tight"], atol=1e-8)
    assert_allclose(sol.policy, d[f"r{k}_lin_p_tight"], atol=1e-8)
    assert_allclose(dp.occupancy(mdp, sol.policy), d[f"r{k}_lin_D_tight"], atol=1e-8)

    hard = dp.value_iteration(mdp, reward)
    assert_allclose(hard.v, d[f"r{k}_std_v_tight"], atol=1e-8)
    assert_allclose(hard.q, d[f"r{k}_std_q_tight"], atol=1e-8)
    # Greedy actions agree except at exact ties (moves clipped by a wall give the
    # same successors), where MATLAB's pick follows its rounding; ours takes the
    # first tied action. Both are optimal there.
    theirs = d[f"r{k}_std_p_tight_0based"]
    q_ref = d[f"r{k}_std_q_tight"]
    differ = np.flatnonzero(np.asarray(hard.action) != theirs)
    assert len(differ) <= 0.02 * mdp.num_states
    for s in differ:
        assert (
            abs(q_ref[s, theirs[s]] - q_ref[s, int(hard.action[s])]) < 1e-12 * abs(q_ref[s]).max()
        )
        assert int(hard.action[s]) == int(
            np.flatnonzero(np.isclose(q_ref[s], q_ref[s].max(), rtol=1e-12))[0]
        )
    if len(differ) == 0:
        assert_allclose(dp.occupancy(mdp, hard.action), d[f"r{k}_std_D_tight"], atol=1e-8)


@pytest.mark.parametrize("name", ["ow16_det07", "bw12_det10"])
def test_toolkit_loose(name):
    """The toolkit's own 1e-4 arrays, within what that threshold allows.

    Stopping at max|dV| < 1e-4 leaves V off by up to 1e-4 * g / (1 - g) = 9e-4
    (g = 0.9); the occupancy iteration has the same bound relative to its mass.
    """
    d, mdp = _toolkit(name)
    bound = 1e-4 * 0.9 / (1 - 0.9)
    for k in range(4):
        sol = dp.soft_value_iteration(mdp, d[f"r{k}_r"], tol=1e-12)
        assert np.abs(sol.v - d[f"r{k}_lin_v"]).max() <= bound
        assert np.abs(sol.q - d[f"r{k}_lin_q"]).max() <= bound
        assert np.abs(sol.policy - d[f"r{k}_lin_p"]).max() <= 2 * bound
        D = dp.occupancy(mdp, sol.policy)
        assert np.abs(D - d[f"r{k}_lin_D"]).max() <= 10 * bound * D.max()
        hard = dp.value_iteration(mdp, d[f"r{k}_r"])
        assert np.abs(hard.v - d[f"r{k}_std_v"]).max() <= bound


def test_highway_soft_reference():
    d = np.load(DATA / "hw32_s0_cont_outlaw.npz")
    mdp = dp.TabularMDP(d["sa_s_0based"], d["sa_p"], float(d["discount"]))
    sol = dp.soft_value_iteration(mdp, d["r_sa"], tol=1e-12)
    bound = 1e-4 * 0.9 / (1 - 0.9)
    assert np.abs(sol.v - d["soft_v"]).max() <= bound
    assert np.abs(sol.q - d["soft_q"]).max() <= bound


def test_unconverged_is_reported():
    d, mdp = _toolkit("ow16_det07")
    with pytest.warns(dp.ConvergenceWarning, match="did not converge"):
        sol = dp.soft_value_iteration(mdp, d["r1_r"], max_iter=3)
    assert not bool(sol.converged)
    assert int(sol.iterations) <= 3 + 1
    with pytest.warns(dp.ConvergenceWarning, match="value_iteration did not converge"):
        hard = dp.value_iteration(mdp, d["r1_r"], max_iter=3)
    assert not bool(hard.converged)

    # Inside jit the warning still reaches the user (through a debug callback).
    @jax.jit
    def v(r):
        return dp.soft_value_iteration(mdp, r, max_iter=3).v

    with pytest.warns(dp.ConvergenceWarning):
        jax.block_until_ready(v(jnp.asarray(d["r1_r"])))
        jax.effects_barrier()

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert bool(dp.soft_value_iteration(mdp, d["r1_r"]).converged)


def test_vmapped_report_is_one_callback():
    # Vmapped (as fit_batch runs it), an unconverged solve warns once for the
    # whole batch -- one host callback given every element, not one per element
    # -- and reports the worst element; a converged batch says nothing, also
    # under grad.
    d, mdp = _toolkit("ow16_det07")
    rewards = jnp.stack([jnp.asarray(d["r1_r"]) * c for c in (0.5, 1.0, 2.0, 4.0)])

    def value(r, max_iter):
        return dp.soft_value_iteration(mdp, r, max_iter=max_iter).v.sum()

    short = jax.jit(jax.vmap(lambda r: value(r, 3)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jax.block_until_ready(short(rewards))
        jax.effects_barrier()
    unconverged = [w for w in caught if issubclass(w.category, dp.ConvergenceWarning)]
    assert len(unconverged) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", dp.ConvergenceWarning)
        worst = max(float(dp.soft_value_iteration(mdp, r, max_iter=3).residual) for r in rewards)
    assert f"after 3 iterations with max|dV| = {worst:.3g}" in str(unconverged[0].message)

    full = jax.jit(jax.vmap(jax.grad(lambda r: value(r, None))))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        grads = jax.block_until_ready(full(rewards))
        jax.effects_barrier()
    one = jax.grad(lambda r: value(r, None))(rewards[2])
    assert_allclose(grads[2], one, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_follows_reward(dtype):
    d, mdp = _toolkit("bw12_det07")
    r = jnp.asarray(d["r1_r"], dtype)
    sol = dp.soft_value_iteration(mdp, r)
    assert sol.v.dtype == dtype and sol.q.dtype == dtype and sol.log_policy.dtype == dtype
    assert bool(sol.converged)
    tol = 1e-3 if dtype == jnp.float32 else 1e-6
    assert_allclose(sol.v, d["r1_lin_v_tight"], atol=tol, rtol=tol)
    hard = dp.value_iteration(mdp, r)
    assert hard.v.dtype == dtype
    assert dp.occupancy(mdp, sol.policy).dtype == dtype
    assert dp.policy_value(mdp, sol.policy, r).dtype == dtype


@pytest.mark.parametrize(
    "reward, match",
    [
        (np.zeros(5), r"reward must have shape \(S,\) = \(144,\) or \(S, A\) = \(144, 5\)"),
        (np.zeros((144, 4)), r"reward must have shape"),
        (np.full(144, np.nan), r"reward contains non-finite values"),
    ],
)
def test_bad_reward(reward, match):
    _, mdp = _toolkit("bw12_det07")
    with pytest.raises(ValueError, match=match):
        dp.soft_value_iteration(mdp, reward)
    with pytest.raises(ValueError, match=match):
        dp.value_iteration(mdp, reward)


def test_bad_arguments():
    _, mdp = _toolkit("bw12_det07")
    with pytest.raises(TypeError, match="mdp must be a TabularMDP"):
        dp.soft_value_iteration(np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="tol must be positive"):
        dp.soft_value_iteration(mdp, np.zeros(144), tol=0.0)
    with pytest.raises(ValueError, match="max_iter must be >= 1"):
        dp.soft_value_iteration(mdp, np.zeros(144), max_iter=0)
    with pytest.raises(ValueError, match=r"policy must be \(S, A\)"):
        dp.occupancy(mdp, np.ones((144, 2)))
    with pytest.raises(ValueError, match="policy rows must sum to 1"):
        dp.occupancy(mdp, np.ones((144, 5)))
    with pytest.raises(ValueError, match=r"policy actions must lie in \[0, 5\)"):
        dp.occupancy(mdp, np.full(144, 7))
    with pytest.raises(ValueError, match="start must be a probability distribution"):
        dp.occupancy(mdp, np.full((144, 5), 0.2), start=np.ones(144))
    with pytest.raises(ValueError, match=r"start must have shape"):
        dp.occupancy(mdp, np.full((144, 5), 0.2), start=np.ones(3) / 3)


def _warm_problem():
    succ, probs = ref.random_mdp(2512, 25, 5, 5)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    reward = np.random.default_rng(3).normal(size=25)
    return mdp, ref.dense(succ, probs), reward


def test_warm_starts_hand_out_starts_and_collect_solutions():
    """Inside a block the i-th solve starts from starts[i] and its V is collected;
    the answer is the same fixed point (brute force), in fewer iterations."""
    mdp, P, reward = _warm_problem()
    _, v_true, _ = ref.soft_vi(P, reward, 0.9)
    cold = dp.soft_value_iteration(mdp, reward, tol=1e-12)
    nearby = dp.soft_value_iteration(mdp, 1.05 * reward, tol=1e-12).v
    with planning.warm_starts([nearby, jnp.zeros(7)]) as solved:
        warm = dp.soft_value_iteration(mdp, reward, tol=1e-12)
        second = dp.soft_value_iteration(mdp, reward, tol=1e-12)  # wrong shape: from zero
        given = dp.soft_value_iteration(mdp, reward, tol=1e-12, init=v_true)  # init wins
    assert_allclose(warm.v, v_true, atol=1e-10)
    assert 0 < int(warm.iterations) < int(cold.iterations)
    assert int(second.iterations) == int(cold.iterations)
    assert_array_equal(second.v, cold.v)
    assert int(given.iterations) <= 2
    assert len(solved) == 3
    for got, sol in zip(solved, (warm, second, given), strict=True):
        assert_array_equal(got, sol.v)
    # Outside a block the solves start from zero again; blocks nest.
    assert_array_equal(dp.soft_value_iteration(mdp, reward, tol=1e-12).v, cold.v)
    with planning.warm_starts() as outer:
        with planning.warm_starts([nearby]) as inner:
            dp.soft_value_iteration(mdp, reward, tol=1e-12)
        dp.soft_value_iteration(mdp, reward, tol=1e-12)
    assert len(inner) == 1 and len(outer) == 1


def test_warm_started_solutions_carry_no_derivative():
    """The collected V is a constant to autodiff, and the gradient through the solve
    is the implicit one whatever the start (finite differences of the cold solve)."""
    mdp, _, reward = _warm_problem()
    start = dp.soft_value_iteration(mdp, 0.9 * reward).v

    def loss(r):
        with planning.warm_starts([start]) as solved:
            v = dp.soft_value_iteration(mdp, r, tol=1e-12).v
        return jnp.sum(v**2) + jnp.sum(solved[0]), solved[0]

    (value, kept), grad = jax.value_and_grad(loss, has_aux=True)(jnp.asarray(reward))
    cold = jax.grad(lambda r: jnp.sum(dp.soft_value_iteration(mdp, r, tol=1e-12).v ** 2))
    assert_allclose(grad, cold(jnp.asarray(reward)), rtol=1e-8)
    e = np.zeros(25)
    e[4] = 1e-6
    fd = (
        jnp.sum(dp.soft_value_iteration(mdp, reward + e, tol=1e-13).v ** 2)
        - jnp.sum(dp.soft_value_iteration(mdp, reward - e, tol=1e-13).v ** 2)
    ) / 2e-6
    assert_allclose(grad[4], fd, rtol=1e-6)
    assert_allclose(kept, dp.soft_value_iteration(mdp, reward, tol=1e-12).v, atol=1e-10)


@pytest.mark.parametrize("n", [8, 9, 12])
def test_accelerated_solves_converge_on_a_deterministic_cycle_within_the_default_cap(n):
    """On a cycle of 8-12 states at discount 0.99 the safeguard rejects about every other
    Anderson candidate (5,035-5,126 evaluations where plain iteration takes 2,750): the
    default cap of plain iteration's count (3,308) stopped policy_value 7.5e-5 short."""
    P = np.zeros((n, 1, n))
    P[np.arange(n), 0, (np.arange(n) + 1) % n] = 1.0
    mdp = dp.TabularMDP.from_dense(P, 0.99)
    r = np.zeros(n)
    r[0], r[-1] = -1.0, -100.0
    M = np.eye(n) - 0.99 * P[:, 0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", dp.mdp.ConvergenceWarning)
        v = np.asarray(dp.policy_value(mdp, np.zeros(n, int), r))
        d = np.asarray(dp.occupancy(mdp, np.zeros(n, int)))
    np.testing.assert_allclose(v, np.linalg.solve(M, r), rtol=0, atol=1e-7)
    np.testing.assert_allclose(d, np.linalg.solve(M.T, np.full(n, 1 / n)), rtol=0, atol=1e-12)
