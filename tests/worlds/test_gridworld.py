"""The plain grid world, the World record and transfer_worlds."""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from dgpirl_ppl.worlds import (
    World,
    binaryworld,
    grid_transitions,
    gridworld,
    highway,
    objectworld,
    transfer_worlds,
)


def test_gridworld_defaults():
    world = gridworld(3)
    succ, probs = grid_transitions(3, 0.7)
    assert_array_equal(np.asarray(world.mdp.successors), succ)
    assert_allclose(np.asarray(world.mdp.probs), probs, rtol=0, atol=1e-12)
    assert world.shape == (3, 3) and world.name == "gridworld"
    assert_array_equal(world.features, np.eye(9))
    assert_array_equal(world.reward, np.eye(9)[8])  # 1 in the corner state
    assert world.mdp.discount == 0.9


def test_gridworld_user_reward_and_features():
    image = np.arange(16.0).reshape(4, 4)  # [y, x]
    world = gridworld(4, reward=image, features=np.ones((16, 2)), determinism=1.0)
    assert world.reward[1 * 4 + 2] == image[1, 2]
    assert world.features.shape == (16, 2)
    r_sa = np.arange(80.0).reshape(16, 5)
    assert_array_equal(gridworld(4, reward=r_sa).reward, r_sa)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(size=1), "size"),
        (dict(determinism=-0.1), "determinism"),
        (dict(discount=1.0), "discount"),
        (dict(reward=np.zeros(5)), "reward"),
        (dict(reward=np.array([np.nan] + [0.0] * 15)), "reward"),
        (dict(features=np.zeros((5, 2))), "features"),
    ],
)
def test_gridworld_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gridworld(**{"size": 4, **kwargs})


def test_world_is_frozen_and_read_only():
    world = gridworld(3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        world.reward = np.zeros(9)
    with pytest.raises(ValueError):
        world.features[0, 0] = 5.0
    with pytest.raises(ValueError):
        objectworld(size=4).layout["primary"][0] = 1
    assert "gridworld" in repr(world)
    assert world.num_states == 9 and world.num_features == 9


def test_world_checks_shapes():
    mdp = gridworld(2).mdp
    with pytest.raises(ValueError, match="features"):
        World("x", mdp, np.zeros((3, 1)), np.zeros(4), (2, 2), {})
    with pytest.raises(ValueError, match="reward"):
        World("x", mdp, np.zeros((4, 1)), np.zeros(3), (2, 2), {})


def test_soft_solution_is_cached_and_demos_follow_it():
    world = gridworld(3, reward=np.linspace(-1, 1, 9))
    assert world.soft_solution is world.soft_solution
    policy = np.asarray(world.soft_solution.policy)
    assert_allclose(policy.sum(1), 1.0, atol=1e-12)
    num = 3000
    demos = world.sample_demonstrations(jax.random.PRNGKey(3), num=num, length=4)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    assert states.shape == actions.shape == (num, 4)
    counts = np.zeros((9, 5))
    np.add.at(counts, (states.ravel(), actions.ravel()), 1)
    visits = counts.sum(1, keepdims=True)
    # 5 binomial standard errors per entry.
    tol = 5 * np.sqrt(policy * (1 - policy) / visits) + 1e-3
    assert np.all(np.abs(counts / visits - policy) <= tol)
    # The same key gives the same demonstrations.
    again = world.sample_demonstrations(jax.random.PRNGKey(3), num=num, length=4)
    assert_array_equal(np.asarray(again.states), states)


def test_transfer_worlds_seeds():
    make = functools.partial(objectworld, size=8)
    worlds = transfer_worlds(make, base_seed=10, count=3)
    assert [w.params["seed"] for w in worlds] == [11, 12, 13]
    assert not np.array_equal(worlds[0].layout["primary"], worlds[1].layout["primary"])
    assert_array_equal(worlds[0].features, objectworld(size=8, seed=11).features)
    assert transfer_worlds(make, 0, 0) == []
    assert len(transfer_worlds(functools.partial(binaryworld, size=4), 5, 2)) == 2
    assert len(transfer_worlds(functools.partial(highway, length=8, num_cars=(3, 1)), 0, 1)) == 1
    with pytest.raises(ValueError, match="count"):
        transfer_worlds(make, 0, -1)
    with pytest.raises(ValueError, match="base_seed"):
        transfer_worlds(make, 0.5, 1)
