"""Object world against the toolkit's exported worlds, plus its own rules."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from dgpirl_ppl.worlds import objectworld

DATA = Path(__file__).resolve().parent.parent / "data"


def _reference(name):
    d = np.load(DATA / f"{name}.npz")
    placement = (d["map1"].astype(int), d["map2"].astype(int))
    return d, placement


@pytest.mark.parametrize("name", ["ow16_det07", "ow16_det10"])
def test_matches_toolkit_export(name):
    d, placement = _reference(name)
    n = int(d["n"])
    kwargs = dict(size=n, c1=int(d["c1"]), c2=int(d["c2"]), placement=placement)
    world = objectworld(
        determinism=float(d["determinism"]), discount=float(d["discount"]), **kwargs
    )
    # Exact rebuild: tolerance 1e-12 (the values agree bit for bit here).
    assert_allclose(world.features, d["features"], rtol=0, atol=1e-12)
    assert_allclose(world.alt_features, d["features_discrete"], rtol=0, atol=1e-12)
    assert_allclose(np.repeat(world.reward[:, None], 5, 1), d["r_true"], rtol=0, atol=1e-12)
    assert_array_equal(np.asarray(world.mdp.successors), d["sa_s_0based"])
    assert_allclose(np.asarray(world.mdp.probs), d["sa_p"], rtol=0, atol=1e-12)
    assert world.mdp.discount == float(d["discount"])
    assert world.shape == (n, n)
    discrete = objectworld(continuous=False, **kwargs)
    assert_allclose(discrete.features, d["features_discrete"], rtol=0, atol=1e-12)
    assert discrete.features.shape == (n * n, (n - 1) * 4)


def test_hand_placed_features_and_reward():
    n = 6
    primary = np.zeros(n * n, int)
    secondary = np.zeros(n * n, int)
    primary[0 * n + 0], secondary[0 * n + 0] = 1, 2  # (x, y) = (0, 0): primary 1
    primary[0 * n + 1], secondary[0 * n + 1] = 2, 1  # (1, 0): primary 2
    world = objectworld(size=n, placement=(primary, secondary))
    none = math.sqrt(2 * n * n)
    s = 2 * n + 2  # (x, y) = (2, 2)
    assert_allclose(world.features[s], [math.sqrt(8), math.sqrt(5), math.sqrt(5), math.sqrt(8)])
    assert_allclose(world.features[:, :2].max(), math.sqrt(5**2 + 5**2))
    assert none > world.features.max()
    r = world.reward.reshape(n, n)  # [y, x]
    assert r[0, 0] == 5.0  # d1 = 0 < 3, d2 = 1 < 2
    assert r[1, 1] == 5.0  # (x, y) = (1, 1): d1 = sqrt(2) < 3, d2 = 1 < 2
    assert r[2, 0] == -10.0  # (0, 2): d1 = 2 < 3, d2 = sqrt(5) >= 2
    assert r[0, 3] == 0.0  # (3, 0): d1 = 3 is not < 3
    # Discrete column (d-1)*4 + i is [feature i < d].
    assert_array_equal(
        world.alt_features[s].reshape(n - 1, 4), world.features[s] < np.arange(1, n)[:, None]
    )


def test_reward_tree_cells():
    n = 8
    primary = np.zeros(n * n, int)
    secondary = np.zeros(n * n, int)
    primary[0], secondary[0] = 1, 1  # primary 1 at (0, 0)
    primary[4 * n + 0], secondary[4 * n + 0] = 2, 1  # primary 2 at (0, 4)
    world = objectworld(size=n, placement=(primary, secondary))
    d1, d2 = world.features[:, 0], world.features[:, 1]
    expected = np.where(d1 < 3, np.where(d2 < 2, 5.0, -10.0), 0.0)
    assert_array_equal(world.reward, expected)
    r = world.reward.reshape(n, n)
    assert r[0, 2] == -10.0  # (x=2, y=0): d1 = 2, d2 = sqrt(20)
    assert r[0, 3] == 0.0  # d1 = 3 is not < 3
    assert r[2, 0] == -10.0  # (0, 2): d1 = 2, d2 = 2 is not < 2
    assert r[3, 0] == 0.0  # (0, 3): d1 = 3
    assert set(np.unique(world.reward)) <= {-10.0, 0.0, 5.0}


def test_empty_world_distances():
    world = objectworld(size=5, placement_prob=0.0)
    assert_allclose(world.features, math.sqrt(2 * 25))
    assert_array_equal(world.alt_features, 0.0)
    assert_array_equal(world.reward, 0.0)


def test_same_seed_same_world_bit_for_bit():
    a, b = objectworld(size=12, seed=7), objectworld(size=12, seed=7)
    for name in ("primary", "secondary"):
        assert_array_equal(a.layout[name], b.layout[name])
    assert a.features.tobytes() == b.features.tobytes()
    assert a.reward.tobytes() == b.reward.tobytes()
    assert np.asarray(a.mdp.probs).tobytes() == np.asarray(b.mdp.probs).tobytes()
    c = objectworld(size=12, seed=8)
    assert not np.array_equal(a.layout["primary"], c.layout["primary"])


def test_random_placement_rounds_and_colours():
    two = objectworld(size=20, c1=2, c2=3, placement_prob=0.1, seed=3)
    three = objectworld(size=20, c1=3, c2=3, placement_prob=0.1, seed=3)
    p2, p3 = two.layout["primary"], three.layout["primary"]
    # Colours 1 and 2 are placed in the first round, identically; colour 3 adds distractors.
    assert_array_equal(np.where(p3 <= 2, p3, 0), p2)
    assert set(np.unique(p3)) == {0, 1, 2, 3}
    assert set(np.unique(two.layout["secondary"])) == {0, 1, 2, 3}
    assert_array_equal(p2 > 0, two.layout["secondary"] > 0)
    assert three.features.shape == (400, 6)
    # About placement_prob of the cells hold an object (binomial, 6 sigma).
    frac = (p2 > 0).mean()
    assert abs(frac - 0.1) < 6 * math.sqrt(0.1 * 0.9 / 400)


def test_params_recorded():
    world = objectworld(size=4, seed=2, determinism=0.8)
    assert world.params["size"] == 4 and world.params["seed"] == 2
    assert world.params["determinism"] == 0.8 and world.name == "objectworld"


def test_demonstrations_follow_soft_policy():
    world = objectworld(size=4, placement_prob=0.3, seed=10)
    assert set(np.unique(world.reward)) == {-10.0, 0.0, 5.0}
    num, length = 2000, 8
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=num, length=length)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    assert states.shape == actions.shape == (num, length)
    assert states.min() >= 0 and states.max() < 16
    assert actions.min() >= 0 and actions.max() < 5
    policy = np.asarray(world.soft_solution.policy)
    counts = np.zeros((16, 5))
    np.add.at(counts, (states.ravel(), actions.ravel()), 1)
    visits = counts.sum(1)
    assert visits.min() > 100
    freq = counts / visits[:, None]
    # Binomial standard error per state; 5 sigma bounds over 80 entries.
    tol = 5 * np.sqrt(policy * (1 - policy) / visits[:, None]) + 1e-3
    assert np.all(np.abs(freq - policy) <= tol)
    # Starts are uniform over the 16 states.
    start = np.bincount(states[:, 0], minlength=16) / num
    assert np.all(np.abs(start - 1 / 16) <= 5 * math.sqrt((1 / 16) * (15 / 16) / num))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(size=1), "size"),
        (dict(size=0), "size"),
        (dict(size=2.5), "size"),
        (dict(c1=0), "c1"),
        (dict(c2=0), "c2"),
        (dict(placement_prob=1.5), "placement_prob"),
        (dict(placement_prob=-0.1), "placement_prob"),
        (dict(determinism=1.01), "determinism"),
        (dict(determinism=-1.0), "determinism"),
        (dict(discount=1.0), "discount"),
        (dict(seed=-1), "seed"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        objectworld(**{"size": 4, **kwargs})


def test_bad_placements():
    S = 16
    ok = np.zeros(S, int)
    with pytest.raises(ValueError, match="placement primary.*shape"):
        objectworld(size=4, placement=(np.zeros(15, int), ok))
    with pytest.raises(ValueError, match="placement secondary.*shape"):
        objectworld(size=4, placement=(ok, np.zeros((4, 4), int)))
    bad = ok.copy()
    bad[3] = 3
    with pytest.raises(ValueError, match="placement primary.*unknown colour"):
        objectworld(size=4, placement=(bad, np.where(bad > 0, 1, 0)))
    with pytest.raises(ValueError, match="placement secondary.*unknown colour"):
        objectworld(size=4, placement=(np.where(bad > 0, 1, 0), bad))
    with pytest.raises(ValueError, match="placement primary.*unknown colour"):
        objectworld(size=4, placement=(-np.where(bad > 0, 1, 0), ok))
    with pytest.raises(ValueError, match="placement.*same cells"):
        objectworld(size=4, placement=(np.where(bad > 0, 1, 0), ok))
    with pytest.raises(ValueError, match="placement primary.*integer"):
        objectworld(size=4, placement=(ok + 0.5, ok))
    with pytest.raises(ValueError, match="placement must be a pair"):
        objectworld(size=4, placement=(ok,))
