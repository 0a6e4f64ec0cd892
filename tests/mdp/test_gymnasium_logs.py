"""gymnasium: the environment's start distribution, and logs recorded by rolling a policy."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from dgpirl_ppl.mdp import TabularMDP
from dgpirl_ppl.mdp.gymnasium import Episodes, gymnasium_start, record

gym = pytest.importorskip("gymnasium")
toy_text = pytest.importorskip("gymnasium.envs.toy_text")


@pytest.fixture(scope="module")
def lake():
    env = gym.make("FrozenLake-v1", map_name="4x4", is_slippery=True)
    return env, TabularMDP.from_gymnasium(env)


def test_from_gymnasium_takes_the_environments_start(lake):
    env, mdp = lake
    assert mdp.discount == 0.99  # the stated default
    assert_array_equal(mdp.start, np.eye(16)[0])  # the 'S' tile
    assert TabularMDP.from_gymnasium(env, start=None).start is None
    own = np.full(16, 1 / 16)
    assert_allclose(TabularMDP.from_gymnasium(env, start=own).start, own)
    with pytest.raises(ValueError, match="start must be 'env', None or an"):
        TabularMDP.from_gymnasium(env, start="uniform")
    with pytest.raises(ValueError, match="start must sum to 1"):
        TabularMDP.from_gymnasium(env, start=np.ones(16))
    for cls in (toy_text.CliffWalkingEnv, toy_text.TaxiEnv):
        other = cls()
        m = TabularMDP.from_gymnasium(other)
        assert_allclose(m.start, other.unwrapped.initial_state_distrib, atol=0)
        assert_allclose(gymnasium_start(other), other.initial_state_distrib)

    class NoStart:  # a model without a start distribution
        P = {0: {0: [(1.0, 0, 0.0, False)]}}

    assert TabularMDP.from_gymnasium(NoStart()).start is None


def _consistent(ep: Episodes, model: np.ndarray, desc: np.ndarray):
    for i in range(ep.num):
        s, a, s2, r = ep.states[i], ep.actions[i], ep.next_states[i], ep.rewards[i]
        assert len(s) == len(a) == len(s2) == len(r) >= 1
        assert np.all(model[s, a, s2] > 0)  # every logged transition is possible
        assert_array_equal(s[1:], s2[:-1])  # the episode is a chain
        assert s[0] == 0  # FrozenLake starts on 'S'
        assert not np.isin(desc[s], [b"H", b"G"]).any()  # no action taken after the end
        assert ep.terminated[i] == (desc[s2[-1]] in (b"H", b"G"))
        assert_array_equal(r, (desc[s2] == b"G").astype(float))


def test_record_a_random_policy_in_frozenlake(lake):
    env, mdp = lake
    model = np.asarray(mdp.to_dense())
    desc = env.unwrapped.desc.reshape(-1)
    uniform = np.full((16, 4), 0.25)
    ep = record(env, uniform, 100, max_steps=100, seed=0)
    assert isinstance(ep, Episodes) and ep.num == 100
    assert (ep.num_states, ep.num_actions) == (16, 4)
    _consistent(ep, model, desc)
    demos = ep.demonstrations
    assert_array_equal(demos.lengths, [len(s) for s in ep.states])
    assert_array_equal(ep.lengths, demos.lengths)
    assert ep.lengths.shape == (100,) and ep.lengths.min() >= 1
    for i in (0, 57):
        T = len(ep.states[i])
        assert_array_equal(demos.states[i, :T], ep.states[i])
        assert_array_equal(demos.actions[i, :T], ep.actions[i])
    demos.validate(mdp)
    # Seeded: the same episodes again.
    again = record(env, uniform, 100, max_steps=100, seed=0)
    for x, y in zip(
        ep.states + ep.actions + ep.next_states,
        again.states + again.actions + again.next_states,
        strict=True,
    ):
        assert_array_equal(x, y)
    other = record(env, uniform, 100, max_steps=100, seed=1)
    assert any(
        len(x) != len(y) or np.any(x != y) for x, y in zip(ep.states, other.states, strict=True)
    )
    # A model estimated from the logs: supported where the true one is at the pairs tried
    # (the rest stay put); holes and the goal, entered but never left, absorbing as
    # from_gymnasium makes them; the start empirical.
    est = TabularMDP.from_transitions(
        ep.states,
        ep.actions,
        ep.next_states,
        ep.num_states,
        ep.num_actions,
        discount=0.99,
        start="empirical",
    )
    E = np.asarray(est.to_dense())
    tried = np.zeros((16, 4), bool)
    tried[np.concatenate(ep.states), np.concatenate(ep.actions)] = True
    assert tried.sum() >= 40  # of the 44 pairs at the 11 non-terminal tiles
    assert np.all(model[tried][E[tried] > 0] > 0)
    assert_allclose(E[~tried], np.eye(16)[np.nonzero(~tried)[0]])
    terminal = np.flatnonzero(np.isin(desc, [b"H", b"G"]))
    assert_allclose(E[terminal], model[terminal])
    assert_allclose(est.start, mdp.start)


def test_record_policies_and_truncation(lake):
    env, mdp = lake
    model = np.asarray(mdp.to_dense())
    desc = env.unwrapped.desc.reshape(-1)
    # An (S,) array of actions, truncated at max_steps = 3.
    short = record(env, np.full(16, 1), 20, max_steps=3, seed=3)
    assert max(len(s) for s in short.states) <= 3
    assert all(np.all(a == 1) for a in short.actions)
    assert all(t or len(s) == 3 for s, t in zip(short.states, short.terminated, strict=True))
    _consistent(short, model, desc)
    # A callable sampling the (seeded) action space: deterministic too.
    runs = [
        record(env, lambda s: env.action_space.sample(), 10, max_steps=50, seed=7) for _ in "ab"
    ]
    for x, y in zip(runs[0].actions, runs[1].actions, strict=True):
        assert_array_equal(x, y)
    _consistent(runs[0], model, desc)


def test_record_errors(lake):
    env, _ = lake
    uniform = np.full((16, 4), 0.25)
    with pytest.raises(ValueError, match="num must be a positive integer"):
        record(env, uniform, 0, max_steps=10)
    with pytest.raises(ValueError, match="max_steps must be a positive integer"):
        record(env, uniform, 1, max_steps=0)
    with pytest.raises(ValueError, match="seed must be a non-negative integer or None; got -1"):
        record(env, uniform, 1, max_steps=10, seed=-1)
    with pytest.raises(ValueError, match=r"policy must be a callable .* got shape \(16, 3\)"):
        record(env, np.full((16, 3), 1 / 3), 1, max_steps=10)
    with pytest.raises(ValueError, match="policy rows must be probability distributions"):
        record(env, np.full((16, 4), 0.3), 1, max_steps=10)
    with pytest.raises(ValueError, match=r"policy actions must lie in \[0, 4\)"):
        record(env, np.full(16, 4), 1, max_steps=10)
    with pytest.raises(ValueError, match=r"policy returned action 9 in state 0, outside \[0, 4\)"):
        record(env, lambda s: 9, 1, max_steps=10, seed=0)
    with pytest.raises(TypeError, match="record needs discrete observations"):
        record(gym.make("CartPole-v1"), uniform, 1, max_steps=10)

    class Offset:  # Discrete(16, start=1) observations
        observation_space = gym.spaces.Discrete(16, start=1)
        action_space = gym.spaces.Discrete(4)

    with pytest.raises(ValueError, match="its observation_space starts at 1; record needs"):
        record(Offset(), uniform, 1, max_steps=10)
