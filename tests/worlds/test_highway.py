"""Highway against the toolkit's exported worlds and hand-built roads."""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from dgpirl_ppl import occupancy, soft_value_iteration
from dgpirl_ppl.mdp import expected_value_difference
from dgpirl_ppl.worlds import highway, speeding_probability, transfer_worlds

DATA = Path(__file__).resolve().parent.parent / "data"
REFERENCES = ["hw32_s0_cont_outlaw", "hw32_s1_disc_outlaw", "hw32_s2_cont_lawful"]


def _state(x, lane, speed, lanes, speeds):
    """Toolkit state index, 0-based x and lane, speed 1..speeds."""
    return (x * lanes + lane) * speeds + speed - 1


def _road(length, lanes, cars):
    """Placement from {(x, lane): (class, category)}."""
    map1 = np.zeros((length, lanes), int)
    map2 = np.zeros((length, lanes), int)
    for (x, lane), (cls, cat) in cars.items():
        map1[x, lane], map2[x, lane] = cls, cat
    return map1, map2


@pytest.mark.parametrize("name", REFERENCES)
def test_matches_toolkit_export(name):
    d = np.load(DATA / f"{name}.npz")
    world = highway(
        length=int(d["length"]),
        lanes=int(d["lanes"]),
        speeds=int(d["speeds"]),
        num_cars=tuple(int(n) for n in d["num_cars"]),
        determinism=float(d["determinism"]),
        discount=float(d["discount"]),
        reward=str(d["policy_type"]),
        continuous=bool(d["continuous"]),
        placement=(d["map1"].astype(int), d["map2"].astype(int)),
    )
    # Exact rebuild: tolerance 1e-12 (the values agree bit for bit here).
    assert_array_equal(np.asarray(world.mdp.successors), d["sa_s_0based"])
    assert_allclose(np.asarray(world.mdp.probs), d["sa_p"], rtol=0, atol=1e-12)
    assert_allclose(world.features, d["features"], rtol=0, atol=1e-12)
    assert_allclose(world.reward_sa, d["r_sa"], rtol=0, atol=1e-12)
    assert world.reward.shape == (384,)  # the toolkit's r_sa repeats a state reward
    assert world.num_states == 384 and world.shape == (32, 3, 4)
    assert world.features.shape[1] == (34 if bool(d["continuous"]) else 263)
    assert world.alt_features.shape[1] == (263 if bool(d["continuous"]) else 34)


def test_reference_soft_policy_agrees():
    d = np.load(DATA / "hw32_s0_cont_outlaw.npz")
    world = highway(placement=(d["map1"].astype(int), d["map2"].astype(int)))
    # The toolkit stops at max|dv| < 1e-4; its policy is that close to the fixed point.
    assert_allclose(np.asarray(world.soft_solution.policy), d["soft_p"], atol=1e-3)


# -- actions on a tiny road -------------------------------------------------------
TINY = dict(length=6, lanes=2, speeds=3)
TINY_CARS = {(3, 0): (1, 1), (1, 1): (2, 2)}  # civilian car in lane 0, police bike in lane 1
LEFT, RIGHT, SLOWER, FASTER, NOOP = range(5)


@pytest.mark.parametrize(
    ("start", "action", "end"),
    [
        ((1, 0, 1), RIGHT, (1, 0, 1)),  # lane change into the police car at x=1: refused
        ((0, 0, 1), RIGHT, (0, 1, 1)),  # free lane change; speed 1 does not advance
        ((0, 0, 2), LEFT, (1, 0, 2)),  # left of the leftmost lane: stay, advance 1
        ((0, 0, 3), NOOP, (2, 0, 3)),  # speed 3 advances 2 cells
        ((1, 0, 3), NOOP, (2, 0, 2)),  # stops behind the car at x=3, speed 2
        ((2, 0, 3), NOOP, (2, 0, 1)),  # right behind the car: speed 1, stays
        ((2, 0, 2), FASTER, (2, 0, 1)),  # speeding up into the car
        ((5, 0, 3), NOOP, (1, 0, 3)),  # wraps around the circular road
        ((5, 1, 3), NOOP, (0, 1, 2)),  # wraps, then stops behind the police at x=1
        ((0, 1, 2), LEFT, (1, 0, 2)),  # change lane, then advance in the new lane
        ((2, 1, 2), LEFT, (2, 0, 1)),  # change lane, then stop behind the car there
        ((0, 0, 1), SLOWER, (0, 0, 1)),  # no slower than 1
        ((3, 1, 3), FASTER, (5, 1, 3)),  # no faster than the top speed
        ((3, 1, 2), SLOWER, (3, 1, 1)),
        ((3, 1, 1), FASTER, (4, 1, 2)),
    ],
)
def test_action_effects_on_tiny_road(start, action, end):
    world = highway(**TINY, placement=_road(6, 2, TINY_CARS), determinism=0.7)
    succ, probs = np.asarray(world.mdp.successors), np.asarray(world.mdp.probs)
    s = _state(*start, 2, 3)
    # Every action lists the five outcomes; the intended one (k = a) has 0.7.
    assert succ[s, action, action] == _state(*end, 2, 3)
    assert_array_equal(succ[s], np.broadcast_to(succ[s, 0], (5, 5)))
    assert_allclose(probs[s, action], np.where(np.arange(5) == action, 0.7, 0.075))


def test_state_count_and_layout():
    world = highway(length=10, lanes=3, speeds=4, num_cars=(4, 1), seed=1)
    assert world.num_states == 120 and world.shape == (10, 3, 4)
    assert world.mdp.num_actions == 5 and world.features.shape == (120, 2 + 8 * 4)
    assert world.layout["map1"].shape == (10, 3)


# -- features of a hand-placed layout -------------------------------------------
FEATURE_CARS = {(3, 0): (1, 1), (7, 2): (2, 2)}  # civilian car, lane 0; police bike, lane 2


def _feature_world(**kwargs):
    return highway(length=10, lanes=3, speeds=4, placement=_road(10, 3, FEATURE_CARS), **kwargs)


def test_continuous_features_hand_placed():
    world = _feature_world()
    none = [10, 10, 10, 10]
    # Agent at x=1 in the middle lane, speed 2. Columns per block: civilian,
    # police, car, motorcycle. Blocks: same, left, right, any lane; front, back.
    expected = [2, 2]
    expected += none + none  # same lane (1): empty
    expected += [2, 10, 2, 10] + [8, 10, 8, 10]  # left lane (0): the car 2 ahead, 8 behind
    expected += [10, 6, 10, 6] + [10, 4, 10, 4]  # right lane (2): police 6 ahead, 4 behind
    expected += [2, 6, 2, 6] + [8, 4, 8, 4]  # any lane
    assert_array_equal(world.features[_state(1, 1, 2, 3, 4)], expected)
    # In the leftmost lane "left" is the same lane, as in the toolkit.
    row = world.features[_state(1, 0, 4, 3, 4)]
    assert_array_equal(row[:2], [4, 1])
    assert_array_equal(row[2:10], [2, 10, 2, 10, 8, 10, 8, 10])
    assert_array_equal(row[10:18], row[2:10])
    assert_array_equal(row[18:26], none + none)  # right = lane 1, empty
    # On a car's own cell the car is at distance 0.
    row = world.features[_state(3, 0, 1, 3, 4)]
    assert_array_equal(row[2:6], [0, 10, 0, 10])
    assert_array_equal(row[26:30], [0, 4, 0, 4])


def test_discrete_features_hand_placed():
    world = _feature_world(continuous=False)
    cont = world.alt_features
    assert world.features.shape == (120, 4 + 3 + 64 * 4)
    s = _state(1, 1, 2, 3, 4)
    row = world.features[s]
    assert_array_equal(row[:4], [1, 1, 0, 0])  # speed >= 1, 2, 3, 4
    assert_array_equal(row[4:7], [0, 1, 0])  # lane one-hot
    blocks = row[7:].reshape(8, 8, 4)  # block, d = 1..8, kind
    dist = cont[s, 2:].reshape(8, 4)
    assert_array_equal(blocks, dist[:, None, :] < np.arange(1, 9)[None, :, None])
    # The toolkit's police columns (1-based frnt_start + 9, back_start + 9).
    pf, pb = 4 + 3 + 4 * 8 * 6 + 9, 4 + 3 + 4 * 8 * 7 + 9
    assert world.features[_state(5, 1, 1, 3, 4), pf] == 1  # police 2 ahead
    assert world.features[_state(4, 1, 1, 3, 4), pf] == 0  # police 3 ahead
    assert world.features[_state(9, 0, 1, 3, 4), pb] == 1  # police 2 behind
    assert world.features[_state(0, 0, 1, 3, 4), pb] == 0  # police 3 behind (wrapped)


# -- reward table ------------------------------------------------------------------
NEAR = {4: -50.0, 3: -50.0, 2: 0.0, 1: -10.0}
FREE = {4: 30.0, 3: 10.0, 2: 0.0, 1: -10.0}


@pytest.mark.parametrize("speed", [1, 2, 3, 4])
def test_outlaw_reward_table(speed):
    world = highway(length=12, lanes=3, speeds=4, placement=_road(12, 3, {(6, 0): (2, 1)}))
    near_x = {4, 5, 6, 7, 8}  # police fewer than 3 cells ahead (x=4..6) or behind (7, 8)
    for x in range(12):
        for lane in range(3):
            r = world.reward[_state(x, lane, speed, 3, 4)]
            assert r == (NEAR if x in near_x else FREE)[speed], (x, lane, speed)


@pytest.mark.parametrize("speed", [1, 2, 3, 4])
def test_lawful_reward_table(speed):
    world = highway(
        length=12, lanes=3, speeds=4, reward="lawful", placement=_road(12, 3, {(6, 0): (2, 1)})
    )
    for x in range(12):
        for lane in range(3):
            r = world.reward[_state(x, lane, speed, 3, 4)]
            assert r == (NEAR if lane == 2 else FREE)[speed], (x, lane, speed)


@pytest.mark.parametrize("reward", ["outlaw", "lawful"])
def test_reward_is_the_toolkit_tree_on_discrete_columns(reward):
    world = highway(seed=3, reward=reward, continuous=False)
    f = world.features
    pf, pb = 4 + 3 + 4 * 8 * 6 + 9, 4 + 3 + 4 * 8 * 7 + 9
    cond = (f[:, pf] + f[:, pb] > 0) if reward == "outlaw" else f[:, 4 + 3 - 1] > 0
    careful = np.where(f[:, 2] > 0, -10, np.where(f[:, 1] > 0, 0, -2))
    free = np.where(f[:, 3] > 0, 6, np.where(f[:, 2] > 0, 2, np.where(f[:, 1] > 0, 0, -2)))
    assert_array_equal(world.reward, 5.0 * np.where(cond, careful, free))


# -- random placement ----------------------------------------------------------------
def _check_placement_rules(map1):
    per_column = (map1 > 0).sum(1)
    length = per_column.size
    assert per_column.max() <= 2
    for x in np.flatnonzero(per_column == 2):  # a second car only beside empty columns
        assert per_column[(x - 1) % length] == 0 and per_column[(x + 1) % length] == 0
    occupied = per_column > 0
    triples = occupied & np.roll(occupied, 1) & np.roll(occupied, -1)
    assert not triples.any()  # never three occupied columns in a row


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_placement_keeps_the_road_open(seed):
    world = highway(seed=seed)
    map1, map2 = world.layout["map1"], world.layout["map2"]
    assert (map1 == 1).sum() == 17 and (map1 == 2).sum() == 3
    assert_array_equal(map1 > 0, map2 > 0)
    assert set(np.unique(map2)) <= {0, 1, 2}
    _check_placement_rules(map1)


@pytest.mark.parametrize("name", REFERENCES)
def test_reference_placements_obey_the_same_rules(name):
    _check_placement_rules(np.load(DATA / f"{name}.npz")["map1"])


def test_placement_gives_up_like_the_toolkit():
    with pytest.warns(RuntimeWarning, match="placed only"):
        world = highway(length=3, lanes=3, num_cars=(9, 0))
    assert 0 < (world.layout["map1"] > 0).sum() < 9


def test_same_seed_same_world_bit_for_bit():
    a, b = (
        highway(length=16, num_cars=(8, 2), seed=11),
        highway(length=16, num_cars=(8, 2), seed=11),
    )
    assert_array_equal(a.layout["map1"], b.layout["map1"])
    assert_array_equal(a.layout["map2"], b.layout["map2"])
    assert a.features.tobytes() == b.features.tobytes()
    assert np.asarray(a.mdp.successors).tobytes() == np.asarray(b.mdp.successors).tobytes()
    c = highway(length=16, num_cars=(8, 2), seed=12)
    assert not np.array_equal(a.layout["map1"], c.layout["map1"])


# -- speeding probability and demonstrations ------------------------------------------
def test_speeding_probability():
    world = highway(length=12, lanes=3, speeds=4, num_cars=(3, 2), seed=5)
    policy = np.asarray(soft_value_iteration(world.mdp, world.reward).policy)
    p = speeding_probability(world, policy)
    om = np.asarray(occupancy(world.mdp, policy))
    speed = np.arange(world.num_states) % 4 + 1
    mask = (speed >= 3) & world.layout["police_near"]
    assert_allclose(p, om[mask].sum() / om.sum(), rtol=1e-12)
    assert 0.0 <= p <= 1.0
    # Greedy action indices are accepted; always speeding up speeds more than slowing down.
    faster = speeding_probability(world, np.full(world.num_states, FASTER))
    assert_allclose(faster, speeding_probability(world, np.eye(5)[np.full(world.num_states, 3)]))
    assert faster > speeding_probability(world, np.full(world.num_states, SLOWER))
    assert speeding_probability(highway(length=12, num_cars=(3, 0)), policy) == 0.0


def test_speeding_probability_bad_input():
    world = highway(length=6, lanes=2, speeds=2, num_cars=(1, 1))
    with pytest.raises(ValueError, match="policy"):
        speeding_probability(world, np.ones((5, 5)) / 5)
    with pytest.raises(ValueError, match="policy"):
        speeding_probability(world, np.zeros(world.num_states))


def test_demonstration_shapes():
    world = highway(length=8, num_cars=(3, 1), seed=1)
    demos = world.sample_demonstrations(jax.random.PRNGKey(2), num=5, length=7)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    assert states.shape == actions.shape == (5, 7)
    assert 0 <= states.min() and states.max() < world.num_states
    assert 0 <= actions.min() and actions.max() < 5


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(length=1), "length"),
        (dict(lanes=1), "lanes"),
        (dict(speeds=0), "speeds"),
        (dict(num_cars=(100, 3)), "num_cars"),
        (dict(num_cars=(-1, 3)), "num_cars"),
        (dict(num_cars=(1, 2, 3)), "num_cars"),
        (dict(determinism=1.5), "determinism"),
        (dict(discount=1.2), "discount"),
        (dict(reward="fast"), "reward"),
        (dict(categories=0), "categories"),
        (dict(placement=(np.zeros((5, 3), int), np.zeros((6, 3), int))), "placement map1.*shape"),
        (dict(placement=(np.zeros((6, 3), int), np.zeros((3, 6), int))), "placement map2.*shape"),
        (dict(placement=(np.full((6, 3), 3), np.ones((6, 3), int))), "placement map1.*unknown"),
        (dict(placement=(np.ones((6, 3), int), np.full((6, 3), 3))), "placement map2.*unknown"),
        (dict(placement=(np.ones((6, 3), int), np.zeros((6, 3), int))), "placement.*same cells"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        highway(**{"length": 6, "num_cars": (2, 1), **kwargs})


# -- transfer: a fresh road's reward is the same function of its features ------------------
#: The protocol's restart 0: training road seed 0, fresh roads 10001, 10002, ...
TRANSFER_BASE = 10_000


def _roads(count=3, **kwargs):
    fn = functools.partial(highway, determinism=0.7, **kwargs)
    return fn(seed=0), transfer_worlds(fn, TRANSFER_BASE, count)


def test_transfer_roads_change_only_the_seed():
    # As the toolkit's runtransferseries (mdpp.seed = seed + 1000 r + t): same
    # parameters, a new placement, features built from the new road's own cars.
    train, fresh = _roads()
    for t in fresh:
        assert {k: v for k, v in t.params.items() if k != "seed"} == {
            k: v for k, v in train.params.items() if k != "seed"
        }
        assert not np.array_equal(t.layout["map1"], train.layout["map1"])
        rebuilt = highway(determinism=0.7, placement=(t.layout["map1"], t.layout["map2"]))
        assert_array_equal(rebuilt.features, t.features)
        assert_array_equal(rebuilt.reward, t.reward)


def _truth_of_continuous_features(f, reward):
    """The reward tree written on the continuous columns only (C = 4 kinds)."""
    speed = f[:, 0]
    police_front, police_back = 2 + 4 * 6 + 1, 2 + 4 * 7 + 1  # "any lane" blocks, class 2
    if reward == "outlaw":
        cond = np.minimum(f[:, police_front], f[:, police_back]) < 3
    else:
        cond = f[:, 1] == 3  # lane 1..3: the right-most
    careful = np.select([speed >= 3, speed == 2], [-10.0, 0.0], -2.0)
    free = np.select([speed >= 4, speed == 3, speed == 2], [6.0, 2.0, 0.0], -2.0)
    return 5.0 * np.where(cond, careful, free)


@pytest.mark.parametrize("reward", ["outlaw", "lawful"])
def test_fresh_roads_reward_is_one_function_of_the_features(reward):
    train, fresh = _roads(reward=reward)
    roads = [train, *fresh]
    for w in roads:
        assert_array_equal(w.reward, _truth_of_continuous_features(w.features, reward))
    # Pooled over the roads, equal feature rows (either set) carry equal rewards.
    for which in ("features", "alt_features"):
        X = np.concatenate([getattr(w, which) for w in roads])
        r = np.concatenate([w.reward for w in roads])
        _, group = np.unique(X, axis=0, return_inverse=True)
        group = group.ravel()
        lo = np.full(group.max() + 1, np.inf)
        hi = np.full(group.max() + 1, -np.inf)
        np.minimum.at(lo, group, r)
        np.maximum.at(hi, group, r)
        assert_array_equal(lo, hi)


def _tree(X, y, depth):
    """A greedy least-squares regression tree (splits x_j <= t), as nested tuples."""
    if depth == 0 or np.ptp(y) == 0:
        return float(y.mean())
    best = (np.sum((y - y.mean()) ** 2) - 1e-9, None, None)
    for j in range(X.shape[1]):
        order = np.argsort(X[:, j], kind="stable")
        xs, ys = X[order, j], y[order]
        cut = np.flatnonzero(np.diff(xs) > 0) + 1
        if cut.size == 0:
            continue
        c1, c2 = np.cumsum(ys), np.cumsum(ys**2)
        left = c2[cut - 1] - c1[cut - 1] ** 2 / cut
        right = (c2[-1] - c2[cut - 1]) - (c1[-1] - c1[cut - 1]) ** 2 / (len(ys) - cut)
        k = int(np.argmin(left + right))
        if left[k] + right[k] < best[0]:
            best = (left[k] + right[k], j, 0.5 * (xs[cut[k] - 1] + xs[cut[k]]))
    _, j, t = best
    if j is None:
        return float(y.mean())
    m = X[:, j] <= t
    return (j, t, _tree(X[m], y[m], depth - 1), _tree(X[~m], y[~m], depth - 1))


def _apply(node, X):
    if not isinstance(node, tuple):
        return np.full(len(X), node)
    j, t, lo, hi = node
    m = X[:, j] <= t
    out = np.empty(len(X))
    out[m], out[~m] = _apply(lo, X[m]), _apply(hi, X[~m])
    return out


def test_true_reward_learned_from_training_features_transfers():
    # The world's side of the transfer test: a regression of the *true* reward
    # on the training road's continuous features (no demonstrations) scores
    # EVD 0 on fresh roads, where a constant reward scores 57-73. So the
    # features determine the reward across roads; a method whose transfer EVD
    # is near the constant reward's has not learned that function.
    train, fresh = _roads(count=2)
    tree = _tree(train.features, train.reward, depth=6)
    assert_array_equal(_apply(tree, train.features), train.reward)
    for t in fresh:
        evd = float(expected_value_difference(t.mdp, t.reward, _apply(tree, t.features)))
        zero = float(expected_value_difference(t.mdp, t.reward, np.zeros(t.num_states)))
        assert abs(evd) < 1e-8 and zero > 50.0
