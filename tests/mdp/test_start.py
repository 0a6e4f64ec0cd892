"""TabularMDP's start distribution: validation, the pytree, and the metrics' default."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import dgpirl_ppl as dp

from . import reference as ref


@pytest.fixture(scope="module")
def random():
    succ, probs = ref.random_mdp(21, 15, 4, 3)
    start = np.random.default_rng(4).dirichlet(np.full(15, 0.3))
    return succ, probs, start


def test_start_is_stored_validated_and_kept(random):
    succ, probs, start = random
    assert dp.TabularMDP(succ, probs, 0.9).start is None
    mdp = dp.TabularMDP(succ, probs, 0.9, start=start)
    assert_array_equal(mdp.start, start)
    assert mdp.start.dtype == jnp.float64
    assert mdp.without_predecessors().start is mdp.start
    dense = dp.TabularMDP.from_dense(ref.dense(succ, probs), 0.9, start=start)
    assert_array_equal(dense.start, start)
    one_hot = dp.TabularMDP(succ, probs, 0.9, start=np.eye(15, dtype=int)[3])
    assert one_hot.start.dtype == jnp.float64 and float(one_hot.start[3]) == 1.0
    dp.TabularMDP(succ, probs, 0.9, start=start * (1 + 0.9e-8 / start.sum()))  # within 1e-8
    assert dp.mdp.tabular.START_ATOL == 1e-8
    # float32 probabilities: within the rounding of 15 float32 entries.
    f32 = (start / start.sum()).astype(np.float32)
    assert abs(float(f32.astype(np.float64).sum()) - 1) <= 15 * 1.2e-7
    dp.TabularMDP(succ, probs, 0.9, start=f32)
    with pytest.raises(ValueError, match=r"within 1.79e-06; it sums to 1.00001"):
        dp.TabularMDP(succ, probs, 0.9, start=f32 * np.float32(1 + 1e-5))


@pytest.mark.parametrize(
    "start, exc, match",
    [
        (
            np.full(15, 1 / 15 + 1e-7),
            ValueError,
            r"start must sum to 1 within 1e-08; it sums to 1.0000015",
        ),
        (np.full(15, 0.5), ValueError, "it sums to 7.5"),
        (np.full(14, 1 / 14), ValueError, r"start must have shape \(S,\) = \(15,\); got \(14,\)"),
        (np.full((15, 1), 1 / 15), ValueError, r"start must have shape \(S,\)"),
        (np.r_[-0.5, 1.5, np.zeros(13)], ValueError, "start must be non-negative"),
        (np.r_[np.nan, np.zeros(14)], ValueError, "start contains non-finite"),
        (np.eye(15, dtype=bool)[0], TypeError, "start must be a real array"),
        ("uniform", TypeError, "start must be a real array"),
    ],
)
def test_start_errors(random, start, exc, match):
    succ, probs, _ = random
    with pytest.raises(exc, match=match):
        dp.TabularMDP(succ, probs, 0.9, start=start)


def test_start_is_a_pytree_leaf(random):
    succ, probs, start = random
    bare = dp.TabularMDP(succ, probs, 0.9)
    mdp = dp.TabularMDP(succ, probs, 0.9, start=start)
    assert len(jax.tree_util.tree_leaves(bare)) == 3  # None adds no leaf
    leaves, treedef = jax.tree_util.tree_flatten(mdp)
    assert len(leaves) == 4 and leaves[-1] is mdp.start
    assert_array_equal(jax.tree_util.tree_unflatten(treedef, leaves).start, start)
    # tree_unflatten from the older two or three children: no start.
    assert dp.TabularMDP.tree_unflatten((0.9, False), (mdp.successors, mdp.probs)).start is None

    traces = []

    @jax.jit
    def first_state_mass(m):
        traces.append(1)
        return m.start[0] if m.start is not None else jnp.zeros(())

    assert_allclose(first_state_mass(mdp), start[0])
    other = dp.TabularMDP(succ, probs, 0.9, start=np.roll(start, 1))
    assert_allclose(first_state_mass(other), start[-1])
    assert len(traces) == 1  # a data leaf: a new start value does not retrace
    assert float(first_state_mass(bare)) == 0.0  # a None start: another structure, fine

    r = jnp.asarray(np.random.default_rng(0).normal(size=15))
    v = jax.jit(lambda m, r: dp.soft_value_iteration(m, r).v)
    assert_allclose(v(mdp, r), v(bare, r), rtol=1e-13)
    stacked = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), mdp)
    assert stacked.start.shape == (2, 15)
    out = jax.vmap(lambda m: jnp.dot(m.start, dp.soft_value_iteration(m, r).v))(stacked)
    assert_allclose(out, [np.dot(start, v(mdp, r))] * 2, rtol=1e-12)


def _brute_evd(P, r_true, r_learned, gamma, start):
    _, _, a_opt = ref.hard_vi(P, r_true, gamma)
    _, _, a_hat = ref.hard_vi(P, r_learned, gamma)
    A = P.shape[1]
    val = lambda a: start @ ref.policy_value(P, np.eye(A)[a], r_true, gamma)  # noqa: E731
    return val(a_opt) - val(a_hat), val(a_hat), val(a_opt)


def test_evd_defaults_to_the_mdps_start(random):
    """Exact policy evaluation in numpy, from the MDP's start and from uniform."""
    succ, probs, start = random
    gamma = 0.9
    P = ref.dense(succ, probs)
    rng = np.random.default_rng(0)
    r_true, r_learned = rng.normal(size=15), rng.normal(size=15)
    with_start = dp.TabularMDP(succ, probs, gamma, start=start)
    bare = dp.TabularMDP(succ, probs, gamma)
    brute = _brute_evd(P, r_true, r_learned, gamma, start)
    uniform = _brute_evd(P, r_true, r_learned, gamma, np.full(15, 1 / 15))
    assert abs(brute[0] - uniform[0]) > 1e-3  # the start matters here
    assert_allclose(np.array(dp.value_score(with_start, r_true, r_learned)), brute, atol=1e-10)
    assert_allclose(
        dp.expected_value_difference(with_start, r_true, r_learned), brute[0], atol=1e-10
    )
    assert_allclose(dp.expected_value_difference(bare, r_true, r_learned), uniform[0], atol=1e-10)
    # A start given by the caller wins over the MDP's.
    assert_allclose(
        dp.expected_value_difference(with_start, r_true, r_learned, start=np.full(15, 1 / 15)),
        uniform[0],
        atol=1e-10,
    )
    pi = np.full((15, 4), 0.25)
    v = ref.policy_value(P, pi, r_true, gamma)
    assert_allclose(dp.policy_return(with_start, pi, r_true), start @ v, atol=1e-10)
    assert_allclose(dp.policy_return(bare, pi, r_true), v.mean(), atol=1e-10)


def test_evd_start_matters_on_a_chain():
    """Two rooms: the learned reward errs only in the room the start never reaches."""
    # states 0, 1 (room one) and 2, 3 (room two); action 0 stays, action 1 swaps within a room
    succ = np.array([[[0], [1]], [[1], [0]], [[2], [3]], [[3], [2]]])
    probs = np.ones((4, 2, 1))
    r_true = np.array([0.0, 1.0, 0.0, 1.0])
    r_learned = np.array([0.0, 1.0, 1.0, 0.0])  # wrong in room two
    for start, expected in ((np.array([0.5, 0.5, 0, 0]), 0.0), (np.array([0, 0, 1.0, 0]), None)):
        mdp = dp.TabularMDP(succ, probs, 0.5, start=start)
        P = np.asarray(mdp.to_dense())
        brute = _brute_evd(P, r_true, r_learned, 0.5, start)[0]
        evd = float(dp.expected_value_difference(mdp, r_true, r_learned))
        assert_allclose(evd, brute, atol=1e-12)
        if expected is not None:
            assert evd == pytest.approx(expected, abs=1e-12)
        else:
            assert evd > 0.5
    uniform = float(
        dp.expected_value_difference(dp.TabularMDP(succ, probs, 0.5), r_true, r_learned)
    )
    assert 0 < uniform < evd


def test_sample_demonstrations_start_from_the_mdps_start(random):
    succ, probs, _ = random
    start = np.zeros(15)
    start[[2, 7]] = 0.5
    mdp = dp.TabularMDP(succ, probs, 0.9, start=start)
    pi = np.full((15, 4), 0.25)
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, pi, num=64, length=2)
    assert set(np.asarray(demos.states[:, 0]).tolist()) == {2, 7}
    given = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, pi, num=8, length=2, start=4)
    assert_array_equal(given.states[:, 0], 4)
