"""TabularMDP.from_gymnasium against the environment's own model (FrozenLake 8x8)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import dgpirl_ppl as dp
from dgpirl_ppl.mdp import TabularMDP, gymnasium_reward

gym = pytest.importorskip("gymnasium")


@pytest.fixture(scope="module")
def lake():
    env = gym.make("FrozenLake-v1", map_name="8x8")  # slippery: 3 outcomes per move
    return env, TabularMDP.from_gymnasium(env, discount=0.99)


def _dense_from_P(P, S, A):
    """The environment's transition tensor, written out entry by entry."""
    T = np.zeros((S, A, S))
    terminal = set()
    for s in range(S):
        for a in range(A):
            for p, s2, _r, done in P[s][a]:
                T[s, a, s2] += p
                if done:
                    terminal.add(s2)
    for s in terminal:
        T[s] = 0.0
        T[s, :, s] = 1.0
    return T, sorted(terminal)


def test_frozenlake_model_matches_the_environment(lake):
    env, mdp = lake
    P = env.unwrapped.P
    assert (mdp.num_states, mdp.num_actions, mdp.num_successors) == (64, 4, 3)
    assert mdp.discount == 0.99
    T, terminal = _dense_from_P(P, 64, 4)
    np.testing.assert_allclose(np.asarray(mdp.to_dense()), T, atol=1e-15)
    desc = env.unwrapped.desc.reshape(-1)
    assert terminal == [s for s in range(64) if desc[s] in (b"H", b"G")]
    r = gymnasium_reward(env)
    assert r.shape == (64, 4)
    # From the tile left of the goal, "right" (2) slips up or down a third of the time each.
    assert r[62, 2] == pytest.approx(1 / 3) and r[62, 0] == 0.0
    assert np.all(r[terminal] == 0.0)
    expected = np.array(
        [[sum(p * rew for p, _, rew, _ in P[s][a]) for a in range(4)] for s in range(64)]
    )
    expected[terminal] = 0.0
    np.testing.assert_allclose(r, expected, atol=1e-15)
    # Planning on it: the optimal values of numpy value iteration on the dense tensor.
    v = np.zeros(64)
    for _ in range(2000):
        v = (expected + 0.99 * T @ v).max(-1)
    np.testing.assert_allclose(np.asarray(dp.value_iteration(mdp, r).v), v, atol=1e-6)
    assert v[0] > 0.2  # the goal is reachable from the start, slipping and all


class _Env:
    """A duck-typed two-state model: a terminated transition into a non-absorbing state."""

    def __init__(self, P):
        self.P = P


def test_terminal_states_become_absorbing_and_duplicates_add():
    P = {
        0: {0: [(0.5, 1, 2.0, True), (0.25, 0, 0.0, False), (0.25, 0, 0.0, False)]},
        1: {0: [(1.0, 0, 5.0, False)]},
    }
    mdp = TabularMDP.from_gymnasium(_Env(P))
    np.testing.assert_allclose(np.asarray(mdp.to_dense())[:, 0], [[0.5, 0.5], [0.0, 1.0]])
    np.testing.assert_allclose(gymnasium_reward(_Env(P)), [[1.0], [0.0]])


@pytest.mark.parametrize(
    "P, error, message",
    [
        (None, TypeError, "exposes its model as env.unwrapped.P"),
        ({0: {0: [(0.5, 0, 0.0, False)]}}, ValueError, "sum to 0.5, not 1"),
        ({0: {0: [(1.0, 3, 0.0, False)]}}, ValueError, r"leads to 3, not a state in \[0, 1\)"),
        ({0: {0: [(1.0, 0, float("nan"), False)]}}, ValueError, "bad probability or reward"),
        ({0: {0: []}}, ValueError, "lists no outcome"),
        ({0: {0: [(1.0, 0)]}}, ValueError, "entries must be"),
        ({1: {0: [(1.0, 1, 0.0, False)]}}, ValueError, "must have the states 0..0"),
    ],
)
def test_bad_models_are_refused(P, error, message):
    with pytest.raises(error, match=message):
        TabularMDP.from_gymnasium(_Env(P))


def test_maxent_learns_frozenlake(lake):
    """The example of docs/your_environment.md: a linear reward on tile and position features, 32 demonstrations."""
    env, mdp = lake
    r_true = gymnasium_reward(env)
    desc = env.unwrapped.desc.reshape(-1)
    row, col = np.divmod(np.arange(64), 8)
    tiles = np.stack([desc == t for t in (b"S", b"F", b"H", b"G")], 1)
    features = np.column_stack([tiles, row / 7, col / 7]).astype(np.float64)
    policy = dp.soft_value_iteration(mdp, 10.0 * r_true).policy
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, policy, num=32, length=20)
    rm = dp.experiments.run_method("maxent", features, mdp, demos, steps=200)
    evd = float(dp.expected_value_difference(mdp, r_true, rm.reward))
    evd_zero = float(dp.expected_value_difference(mdp, r_true, np.zeros(64)))
    assert evd < 0.2 * evd_zero, (evd, evd_zero)
