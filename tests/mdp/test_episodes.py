"""Demonstrations from ragged episodes, and the errors for what does not fit."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

import dgpirl_ppl as dp

from . import reference as ref


def test_from_episodes_pads_as_from_array():
    states = [[0, 1, 2, 3], np.array([4]), (5, 5)]
    actions = [np.array([1, 0, 2, 2]), [0], [2.0, 1.0]]  # integral floats are accepted
    demos = dp.Demonstrations.from_episodes(states, actions)
    assert (demos.num, demos.length) == (3, 4)
    assert_array_equal(demos.lengths, [4, 1, 2])
    arr = np.asarray(demos.as_array())
    assert_array_equal(arr[1], [[4, 0], [-1, -1], [-1, -1], [-1, -1]])
    assert_array_equal(arr[2, :2], [[5, 2], [5, 1]])
    assert_array_equal(arr[2, 2:], -1)
    back = dp.Demonstrations.from_array(arr)
    for x, y in zip(
        (back.states, back.actions, back.lengths), demos.tree_flatten()[0], strict=True
    ):
        assert_array_equal(x, y)
    # An (N, T) array is N episodes of T steps, as the constructor reads it.
    grid = dp.Demonstrations.from_episodes(np.zeros((2, 3), int), np.ones((2, 3), int))
    assert_array_equal(grid.lengths, [3, 3])
    # The likelihood reads it: padding contributes nothing.
    succ, probs = ref.random_mdp(3, 6, 3, 2)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    r = np.random.default_rng(0).normal(size=6)
    total = dp.maxent_log_likelihood(mdp, r, demos)
    parts = sum(
        dp.maxent_log_likelihood(mdp, r, dp.Demonstrations([s], [a]))
        for s, a in zip(states, actions, strict=True)
    )
    np.testing.assert_allclose(total, parts, rtol=1e-12)


@pytest.mark.parametrize(
    "states, actions, match",
    [
        ([[0, 1], [2]], [[0, 1], [2, 3]], r"actions\[1\] has 2 steps but states\[1\] has 1"),
        ([[0, 1], [2]], [[0, 1]], "actions has 1 episodes but states has 2"),
        ([[0, 1], []], [[0, 1], []], r"states\[1\] is empty"),
        ([], [], "states holds no episodes"),
        ([[0, -1]], [[0, 0]], r"states\[0\] holds a negative entry -1 at step 1"),
        ([[0, 1]], [[0, -2]], r"actions\[0\] holds a negative entry -2 at step 1"),
        ([[0, 1.5]], [[0, 0]], r"states\[0\] holds a non-integer entry 1.5 at step 1"),
        ([[0, np.nan]], [[0, 0]], r"states\[0\] holds a non-integer entry nan"),
        ([[True, False]], [[0, 0]], r"states\[0\] must hold integers; got dtype bool"),
        ([["a"]], [[0]], r"states\[0\] must hold integers"),
        (5, [[0]], "states must be a sequence of episodes"),
        (None, [[0]], "states must be a sequence of episodes"),
        ("0123", [[0]], "states must be a sequence of episodes"),
        ([0, 1, 2], [0, 1, 2], r"states\[0\] must be a 1-d sequence .* pass \[states\]"),
        ([[[0, 1]]], [[[0, 1]]], r"states\[0\] must be a 1-d sequence of integers; got shape"),
        ([[0, [1, 2]]], [[0, 0]], r"states\[0\] must be a 1-d sequence of integers; got nested"),
    ],
)
def test_from_episodes_errors(states, actions, match):
    with pytest.raises(ValueError, match=match):
        dp.Demonstrations.from_episodes(states, actions)


def test_ragged_input_to_the_rectangular_constructors():
    """numpy's 'setting an array element with a sequence' becomes a named error."""
    ragged = [[0, 1, 2], [3]]
    with pytest.raises(ValueError, match=r"states must be a rectangular \(N, T\).*from_episodes"):
        dp.Demonstrations(ragged, ragged)
    with pytest.raises(ValueError, match=r"actions must be a rectangular \(N, T\).*from_episodes"):
        dp.Demonstrations([[0, 1]], [[0, 1, 2], [3]])
    with pytest.raises(ValueError, match=r"trajectories must be a rectangular \(N, T, 2\).*"):
        dp.Demonstrations.from_array([[[0, 1], [2, 3]], [[0, 1, 2]]])  # not (T_i, 2) pairs
    objects = np.empty(2, object)
    objects[:] = [np.arange(3), np.arange(1)]
    with pytest.raises(ValueError, match="states must be a rectangular.*from_episodes"):
        dp.Demonstrations(objects, objects)
    # ... and from_episodes takes the same object array.
    assert_array_equal(dp.Demonstrations.from_episodes(objects, objects).lengths, [3, 1])


def test_validate_names_the_episode_and_step():
    succ, probs = ref.random_mdp(3, 6, 3, 2)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    demos = dp.Demonstrations.from_episodes([[0, 1], [2, 9, 7], [8]], [[0, 0], [0, 1, 0], [0]])
    with pytest.raises(
        ValueError,
        match=r"demos visit state 9, outside the MDP's 6 states \(episode 1, step 1, "
        r"and 2 more steps; demonstrations from another MDP\?\)",
    ):
        demos.validate(mdp)
    demos = dp.Demonstrations.from_episodes([[0, 1], [2, 3]], [[0, 0], [0, 5]])
    with pytest.raises(
        ValueError, match=r"trajs take action 5, outside the MDP's 3 actions \(episode 1, step 1\)"
    ):
        demos.validate(mdp, "trajs")
    # Padding is never checked.
    dp.Demonstrations([[0, 99]], [[0, 99]], lengths=[1]).validate(mdp)


def test_from_array_pads_episodes_of_pairs_as_they_come():
    """A list of (T_i, 2) (state, action) episodes of different lengths, as logs hold them."""
    episodes = [np.array([[0, 1], [2, 3], [4, 0]]), [[5, 2]], np.array([[1, 1], [3, 0]])]
    demos = dp.Demonstrations.from_array(episodes)
    want = dp.Demonstrations.from_episodes([[0, 2, 4], [5], [1, 3]], [[1, 3, 0], [2], [1, 0]])
    assert_array_equal(demos.as_array(), want.as_array())
    assert_array_equal(demos.lengths, [3, 1, 2])
    # ... and wherever demonstrations go, e.g. the likelihood.
    succ, probs = ref.random_mdp(3, 6, 4, 2)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    reward = np.linspace(-1.0, 1.0, 6)
    assert float(dp.maxent_log_likelihood(mdp, reward, episodes)) == pytest.approx(
        float(dp.maxent_log_likelihood(mdp, reward, want))
    )
    # run_method reads its demonstrations the same way.
    from dgpirl_ppl.experiments.diagnostics import as_demos

    assert_array_equal(as_demos(episodes).as_array(), want.as_array())
    # A negative entry in an episode is refused by name (no -1 padding inside episodes).
    with pytest.raises(ValueError, match=r"states\[1\]"):
        dp.Demonstrations.from_array([[[0, 1], [2, 3]], [[-1, 0]]])


def test_padded_demonstrations_keep_their_steps_and_likelihood():
    world = dp.worlds.objectworld(size=4, seed=1)
    demos = dp.Demonstrations.from_episodes([[0, 1, 2], [3]], [[1, 1, 0], [2]])
    assert dp.mdp.demonstration_bucket(demos.num, demos.length) == 256  # 512 pairs at least
    padded = demos.padded(8, 4)
    assert (padded.num, padded.length) == (8, 4)
    assert padded.as_array()[:2, :3].tolist() == demos.as_array().tolist()
    assert (np.asarray(padded.as_array())[2:] == -1).all()
    np.testing.assert_array_equal(
        dp.state_action_counts(padded, 16, 5), dp.state_action_counts(demos, 16, 5)
    )
    reward = np.linspace(-1.0, 1.0, 16)
    assert float(dp.maxent_log_likelihood(world.mdp, reward, padded)) == pytest.approx(
        float(dp.maxent_log_likelihood(world.mdp, reward, demos)), rel=1e-12
    )
    assert demos.padded(2, 3) is demos
    with pytest.raises(ValueError, match="smaller"):
        demos.padded(1, 3)
