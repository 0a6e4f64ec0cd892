"""The highway driving benchmark (Levine et al. 2010, 2011), as in the IRL toolkit.

A circular road of ``length`` cells and ``lanes`` lanes, in the frame of the
traffic: the other cars are static. A car has a class (1 civilian, 2 police)
and a category (1..``categories``, car or motorcycle). The agent's state is
(x, lane, speed) with speed 1..``speeds``; ``s = x*lanes*speeds + lane*speeds
+ (speed - 1)`` (0-based x and lane). Actions: 0 left, 1 right, 2 slow down,
3 speed up, 4 no-op; each action's outcome is the intended one with
probability ``determinism`` and each other action's with (1 - determinism)/4.

Rules of the toolkit's ``highwaybuild``: a lane change into a lane occupied at
the agent's x is refused (the agent stays in its lane); at speed v the agent
advances v - 1 cells, and if a car is in the way at i - 1 cells ahead it stops
behind it with its speed set to i - 1.
"""

from __future__ import annotations

import warnings

import numpy as np

from dgpirl_ppl.mdp.tabular import TabularMDP
from dgpirl_ppl.worlds.base import World, check_discount, check_int, check_labels
from dgpirl_ppl.worlds.grid import check_probability

__all__ = [
    "highway",
    "highway_distances",
    "highway_features",
    "highway_reward",
    "highway_transitions",
    "place_cars",
    "police_near",
    "speeding_probability",
]

#: The toolkit's reward scale (``R_SCALE``).
R_SCALE = 5.0
#: Feature blocks in the toolkit's order: (lane, direction), lane one of
#: "same", "left", "right", "any"; direction +1 front, -1 back.
BLOCKS = (
    ("same", 1),
    ("same", -1),
    ("left", 1),
    ("left", -1),
    ("right", 1),
    ("right", -1),
    ("any", 1),
    ("any", -1),
)
#: Distance thresholds of the discrete features: [dist < d] for d = 1..8.
THRESHOLDS = np.arange(1, 9)
#: Car class of the police.
POLICE = 2


def place_cars(
    length: int, lanes: int, num_cars, categories: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Random car placement with the toolkit's rejection of road-blocking cars.

    Cars are placed class by class (``num_cars[0]`` of class 1, then class 2,
    ...); each attempt draws a category uniform in 1..categories, a cell
    (x, lane) uniformly, and keeps the car only if the cell is free and either
    (a) no other car shares its x, the columns x-1 and x+1 hold at most one
    car together, and not both x+1 and x+2 (nor x-1 and x-2) hold cars; or
    (b) exactly one car shares its x and the columns x-1, x+1 are empty
    (columns wrap around). After ``400 * sum(num_cars)`` attempts it gives up,
    as the toolkit does, with a warning here.

    Returns:
        map1, map2: (length, lanes) int64 arrays of car class and category
        (0 = no car).
    """
    map1 = np.zeros((length, lanes), dtype=np.int64)
    map2 = np.zeros((length, lanes), dtype=np.int64)
    in_column = np.zeros(length, dtype=np.int64)
    total = int(sum(num_cars))
    bounds = np.cumsum(num_cars)
    placed = 0
    for _ in range(400 * total):
        if placed >= total:
            break
        cls = int(np.searchsorted(bounds, placed, side="right")) + 1
        cat = int(rng.integers(1, categories + 1))
        x = int(rng.integers(length))
        lane = int(rng.integers(lanes))
        here = in_column[x]
        b, f = in_column[(x - 1) % length], in_column[(x + 1) % length]
        bb, ff = in_column[(x - 2) % length], in_column[(x + 2) % length]
        lone = here == 0 and b + f <= 1 and (ff == 0 or f == 0) and (bb == 0 or b == 0)
        pair = here == 1 and b == 0 and f == 0
        if map1[x, lane] == 0 and (lone or pair):
            map1[x, lane], map2[x, lane] = cls, cat
            in_column[x] += 1
            placed += 1
    if placed < total:
        warnings.warn(
            f"highway: placed only {placed} of {total} cars within {400 * total} attempts "
            "(the toolkit gives up likewise)",
            RuntimeWarning,
            stacklevel=3,
        )
    return map1, map2


def highway_transitions(map1: np.ndarray, speeds: int, determinism: float):
    """Successor lists and probabilities of the highway (``highwaybuild``).

    Args:
        map1: (length, lanes) car classes (0 = free).
        speeds: the number of speeds.
        determinism: probability of the intended action's outcome.

    Returns:
        successors: (S, 5, 5) int array, ``successors[s, a, k]`` the outcome of
        action k (the same list for every a); probs: (S, 5, 5) float64,
        ``determinism`` on the diagonal, ``(1 - determinism)/4`` elsewhere.
    """
    length, lanes = map1.shape
    S = length * lanes * speeds
    outcome = np.zeros((S, 5), dtype=np.int64)
    for x in range(length):
        for lane in range(lanes):
            for spd in range(1, speeds + 1):
                s = (x * lanes + lane) * speeds + spd - 1
                for action in range(5):
                    new_lane, new_speed = lane, spd
                    if action == 0:
                        new_lane = max(0, lane - 1)
                    elif action == 1:
                        new_lane = min(lanes - 1, lane + 1)
                    elif action == 2:
                        new_speed = max(1, spd - 1)
                    elif action == 3:
                        new_speed = min(speeds, spd + 1)
                    if map1[x, new_lane] != 0:  # a car beside us blocks the change
                        new_lane = lane
                    reached, at = new_speed, x
                    for i in range(2, new_speed + 1):
                        ahead = (x + i - 1) % length
                        if map1[ahead, new_lane] != 0:  # stop behind the car
                            reached = i - 1
                            break
                        at = ahead
                    outcome[s, action] = (at * lanes + new_lane) * speeds + reached - 1
    successors = np.repeat(outcome[:, None, :], 5, axis=1)
    probs = np.full((5, 5), (1.0 - determinism) / 4.0)
    np.fill_diagonal(probs, determinism)
    return successors, np.broadcast_to(probs, successors.shape).copy()


def highway_distances(map1: np.ndarray, map2: np.ndarray, c1: int, c2: int) -> np.ndarray:
    """Distances to the nearest car of each class and category (``highwayclosestcar``).

    For each cell (x, lane) and each of the 8 :data:`BLOCKS` (the same lane,
    the lane to the left, to the right (the same lane at the road's edge) and
    any lane; in front and behind), the distance along the circular road to
    the nearest car of class 1..c1 and of category 1..c2, ``length`` where
    there is none. A car in the same column counts as distance 0.

    Returns:
        (length, lanes, 8, c1 + c2) float64 array.
    """
    length, lanes = map1.shape
    out = np.full((length, lanes, len(BLOCKS), c1 + c2), float(length))
    x = np.arange(length)[:, None]
    kinds = [(map1, c) for c in range(1, c1 + 1)] + [(map2, c) for c in range(1, c2 + 1)]
    for j, (arr, value) in enumerate(kinds):
        cx, cl = np.nonzero(arr == value)
        if cx.size == 0:
            continue
        d = cx[None, :] - x  # (length, cars)
        ahead = np.abs(np.where(d < 0, d + length, d))
        behind = np.abs(np.where(d > 0, d - length, d))
        for lane in range(lanes):
            sel = {
                "same": cl == lane,
                "left": cl == max(0, lane - 1),
                "right": cl == min(lanes - 1, lane + 1),
                "any": np.ones_like(cl, dtype=bool),
            }
            for b, (which, direction) in enumerate(BLOCKS):
                dist = ahead if direction == 1 else behind
                mask = sel[which]
                if mask.any():
                    out[:, lane, b, j] = np.minimum(length, dist[:, mask].min(axis=1))
    return out


def highway_features(distances: np.ndarray, speeds: int) -> tuple[np.ndarray, np.ndarray]:
    """The toolkit's continuous and discrete highway features (``highwayfeatures``).

    Args:
        distances: (length, lanes, 8, C) from :func:`highway_distances`.
        speeds: the number of speeds.

    Returns:
        continuous: (S, 2 + 8C): speed (1..speeds), lane (1..lanes), then the
        8 blocks' C distances;
        discrete: (S, speeds + lanes + 64C): ``[speed >= k]`` for k = 1..speeds,
        the lane's one-hot, then per block, for d = 1..8, ``[distance < d]``
        for the C classes/categories.
    """
    length, lanes, nb, C = distances.shape
    S = length * lanes * speeds
    x, lane, spd = np.unravel_index(np.arange(S), (length, lanes, speeds))
    speed = spd + 1
    dist = distances[x, lane].reshape(S, nb * C)
    continuous = np.concatenate([speed[:, None], lane[:, None] + 1, dist], axis=1)
    thermo = (np.arange(1, speeds + 1)[None, :] <= speed[:, None]).astype(np.float64)
    onehot = np.eye(lanes)[lane]
    ind = distances[x, lane][:, :, None, :] < THRESHOLDS[None, None, :, None]
    discrete = np.concatenate([thermo, onehot, ind.reshape(S, -1)], axis=1)
    return continuous.astype(np.float64), discrete.astype(np.float64)


def police_near(distances: np.ndarray, speeds: int) -> np.ndarray:
    """(S,) bool: a police car fewer than 3 cells ahead or behind, in any lane."""
    any_front, any_back = BLOCKS.index(("any", 1)), BLOCKS.index(("any", -1))
    police = distances[:, :, [any_front, any_back], POLICE - 1]
    near = (police < 3).any(axis=-1)  # (length, lanes)
    return np.repeat(near.reshape(-1), speeds)


def highway_reward(
    policy_type: str, near: np.ndarray, lanes: int, speeds: int, length: int
) -> np.ndarray:
    """The toolkit's outlaw and lawful reward trees, times :data:`R_SCALE`.

    Both trees first test a condition C, then speed. Where C holds: speed >= 3
    gives -10, speed 2 gives 0, speed 1 gives -2; elsewhere: speed >= 4 gives
    +6, 3 gives +2, 2 gives 0, 1 gives -2. "outlaw": C = police within distance
    < 3 in front or behind (any lane); "lawful": C = driving in the right-most
    lane (the last lane index).

    Returns:
        (S,) float64 reward in {-50, -10, 0, 10, 30}.
    """
    S = length * lanes * speeds
    _, lane, spd = np.unravel_index(np.arange(S), (length, lanes, speeds))
    speed = spd + 1
    cond = near if policy_type == "outlaw" else lane == lanes - 1
    careful = np.select([speed >= 3, speed == 2], [-10.0, 0.0], -2.0)
    free = np.select([speed >= 4, speed == 3, speed == 2], [6.0, 2.0, 0.0], -2.0)
    return R_SCALE * np.where(cond, careful, free)


def highway(
    length: int = 32,
    lanes: int = 3,
    speeds: int = 4,
    num_cars=(17, 3),
    determinism: float = 0.7,
    discount: float = 0.9,
    reward: str = "outlaw",
    continuous: bool = True,
    seed: int = 0,
    placement: tuple[np.ndarray, np.ndarray] | None = None,
    categories: int = 2,
) -> World:
    """Build a highway world.

    Args:
        length: cells along the circular road (>= 2).
        lanes: number of lanes (>= 2).
        speeds: number of speeds (>= 2); speed v advances v - 1 cells a step.
        num_cars: (civilian, police) numbers of cars to place at random (not
            more than length * lanes; unused when ``placement`` is given).
        determinism: probability of the intended action's outcome, in [0, 1].
        discount: the discount factor, in [0, 1).
        reward: ``"outlaw"`` (fast, but not near police) or ``"lawful"`` (fast,
            but not in the right-most lane).
        continuous: the features are the (S, 2 + 8C) distances if true, else
            the (S, speeds + lanes + 64C) indicators (C = 2 + categories); the
            other set is ``alt_features``.
        seed: seed of the numpy generator that places the cars (ignored when
            ``placement`` is given).
        placement: ``(map1, map2)``, two (length, lanes) integer arrays: car
            class (0 none, 1 civilian, 2 police) and category (0 none,
            1..categories), non-zero in the same cells.
        categories: number of car categories (c2; car and motorcycle).

    Returns:
        A :class:`World` with ``shape = (length, lanes, speeds)``, ``reward``
        (S,) (the toolkit's r_sa repeats it over the 5 actions) and
        ``layout = {"map1", "map2", "police_near"}``.
    """
    length = check_int("length", length, minimum=2)
    lanes = check_int("lanes", lanes, minimum=2)
    speeds = check_int("speeds", speeds, minimum=2)
    categories = check_int("categories", categories, minimum=1)
    num_cars = tuple(np.atleast_1d(np.asarray(num_cars)).tolist())
    if len(num_cars) != 2:
        raise ValueError(f"num_cars must be a pair (civilian, police); got {num_cars!r}")
    num_cars = tuple(check_int("num_cars", n, minimum=0) for n in num_cars)
    if placement is None and sum(num_cars) > length * lanes:
        raise ValueError(
            f"num_cars asks for {sum(num_cars)} cars, more than the {length * lanes} cells"
        )
    determinism = check_probability("determinism", determinism)
    discount = check_discount(discount)
    if reward not in ("outlaw", "lawful"):
        raise ValueError(f"reward must be 'outlaw' or 'lawful'; got {reward!r}")
    seed = check_int("seed", seed, minimum=0)
    c1 = len(num_cars)
    if placement is None:
        map1, map2 = place_cars(length, lanes, num_cars, categories, np.random.default_rng(seed))
    else:
        if len(placement) != 2:
            raise ValueError("placement must be a pair (map1, map2) of (length, lanes) arrays")
        map1 = check_labels("placement map1", placement[0], c1, (length, lanes))
        map2 = check_labels("placement map2", placement[1], categories, (length, lanes))
        if np.any((map1 > 0) != (map2 > 0)):
            raise ValueError("placement map1 and map2 must be non-zero in the same cells")
    distances = highway_distances(map1, map2, c1, categories)
    cont, disc = highway_features(distances, speeds)
    near = police_near(distances, speeds)
    successors, probs = highway_transitions(map1, speeds, determinism)
    params = dict(
        length=length,
        lanes=lanes,
        speeds=speeds,
        num_cars=num_cars,
        determinism=determinism,
        discount=discount,
        reward=reward,
        continuous=bool(continuous),
        seed=seed,
        placement=None if placement is None else "explicit",
        categories=categories,
    )
    return World(
        name="highway",
        mdp=TabularMDP(successors, probs, discount),
        features=cont if continuous else disc,
        reward=highway_reward(reward, near, lanes, speeds, length),
        shape=(length, lanes, speeds),
        params=params,
        layout={"map1": map1, "map2": map2, "police_near": near},
        alt_features=disc if continuous else cont,
    )


def speeding_probability(world: World, policy) -> float:
    """The probability of speeding near police (the toolkit's ``policescore``).

    The share of the policy's discounted occupancy (uniform start) spent at
    speed >= 3 with a police car fewer than 3 cells ahead or behind.

    Args:
        world: a highway :class:`World`.
        policy: (S, A) action probabilities, or (S,) greedy action indices.

    Returns:
        The probability, a float in [0, 1].
    """
    from dgpirl_ppl.mdp import occupancy

    if world.name != "highway":
        raise ValueError(f"world must be a highway world; got {world.name!r}")
    S, A = world.num_states, world.mdp.num_actions
    policy = np.asarray(policy)
    if policy.shape == (S,):
        if not np.issubdtype(policy.dtype, np.integer):
            raise ValueError("policy of shape (S,) must hold integer actions")
        policy = np.eye(A)[policy]
    if policy.shape != (S, A):
        raise ValueError(f"policy must have shape (S, A) = ({S}, {A}) or (S,); got {policy.shape}")
    om = np.asarray(occupancy(world.mdp, policy), dtype=np.float64)
    _, _, spd = np.unravel_index(np.arange(S), world.shape)
    speeding = (spd + 1 >= 3) & world.layout["police_near"]
    return float(om[speeding].sum() / om.sum())
