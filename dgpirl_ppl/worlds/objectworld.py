"""Object world (Levine et al. 2011), as in the IRL toolkit's ``Objectworld/``.

An n x n grid with the toolkit's noisy five-action moves. Objects sit in some
cells; each has a primary colour (1..c1) and a secondary colour (1..c2). The
features of a state are its Euclidean distances to the nearest object of each
primary and each secondary colour, or, discretised, indicators
``[dist < d]`` for d = 1..n-1. The true reward (x5) is the toolkit's published
regression tree: +1 within distance 3 of primary colour 1 and distance 2 of
primary colour 2; -2 within distance 3 of primary colour 1 otherwise; 0
elsewhere. (A later copy of the toolkit changed -2 to +2; we keep -2.)
"""

from __future__ import annotations

import math

import numpy as np

from dgpirl_ppl.mdp.tabular import TabularMDP
from dgpirl_ppl.worlds.base import World, check_discount, check_int, check_labels
from dgpirl_ppl.worlds.grid import check_probability, grid_transitions

__all__ = ["objectworld", "objectworld_features", "objectworld_reward", "place_objects"]

#: The toolkit's reward scale (``R_SCALE``).
R_SCALE = 5.0


def place_objects(
    size: int, c1: int, c2: int, placement_prob: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Random object placement in rounds of two primary colours.

    As ``objectworldbuild``: round ``k`` (k = 0 .. ceil(c1/2) - 1) visits every
    empty cell and places an object with probability ``placement_prob``
    (``placement_prob / 2`` in a last round holding a single leftover colour),
    its primary colour uniform over the round's colours ``2k+1, 2k+2`` and its
    secondary colour uniform over ``1..c2``. Rounds keep the objects of the
    first colours when c1 grows: more colours add distractors.

    Args:
        size: n.
        c1: the number of primary colours.
        c2: the number of secondary colours.
        placement_prob: probability of an object in a cell, per round.
        rng: the numpy generator to draw from.

    Returns:
        primary, secondary: two (n*n,) int64 arrays (0 = no object).
    """
    S = size * size
    primary = np.zeros(S, dtype=np.int64)
    secondary = np.zeros(S, dtype=np.int64)
    for k in range(math.ceil(c1 / 2)):
        first = 2 * k
        single = first + 1 == c1
        prob = placement_prob * 0.5 if single else placement_prob
        colours = 1 if single else 2
        u = rng.random(S)
        place = (u < prob) & (primary == 0)
        count = int(place.sum())
        primary[place] = first + 1 + rng.integers(0, colours, size=count)
        secondary[place] = 1 + rng.integers(0, c2, size=count)
    return primary, secondary


def objectworld_features(
    size: int, c1: int, c2: int, primary: np.ndarray, secondary: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The toolkit's continuous and discrete object-world features.

    Args:
        size: n.
        c1: the number of primary colours.
        c2: the number of secondary colours.
        primary: (n*n,) int array of the cells' primary colours (0 = no object).
        secondary: (n*n,) int array of the cells' secondary colours (0 = no
            object).

    Returns:
        continuous: (S, c1 + c2) distances ``[d(p_1)..d(p_c1), d(s_1)..d(s_c2)]``
        to the nearest object of each colour, ``sqrt(2 n^2)`` where there is none;
        discrete: (S, (n-1)(c1+c2)) indicators, column ``(d-1)(c1+c2) + i`` is
        ``continuous[:, i] < d`` for d = 1..n-1.
    """
    S = size * size
    y, x = np.divmod(np.arange(S), size)
    labels = [(primary, c) for c in range(1, c1 + 1)] + [(secondary, c) for c in range(1, c2 + 1)]
    dist = np.full((S, c1 + c2), math.sqrt(2.0 * size**2))
    for j, (arr, colour) in enumerate(labels):
        where = np.flatnonzero(arr == colour)
        if where.size:
            oy, ox = np.divmod(where, size)
            # sqrt of the exact integer sum of squares, as the toolkit computes it.
            sq = (ox[None, :] - x[:, None]) ** 2 + (oy[None, :] - y[:, None]) ** 2
            dist[:, j] = np.minimum(dist[:, j], np.sqrt(sq.min(axis=1).astype(np.float64)))
    thresholds = np.arange(1, size, dtype=np.float64)
    discrete = (dist[:, None, :] < thresholds[None, :, None]).reshape(S, -1)
    return dist, discrete.astype(np.float64)


def objectworld_reward(distances: np.ndarray) -> np.ndarray:
    """The toolkit's published reward tree, times :data:`R_SCALE`.

    The tree tests discrete columns ``1 + 2(c1+c2)`` and ``2 + (c1+c2)``
    (1-based): ``d(colour 1) < 3`` and ``d(colour 2) < 2``, where colour 2 is
    the second column of the distance table (primary colour 2 when c1 >= 2;
    with c1 = 1 the toolkit's test lands on secondary colour 1, as here).

    Args:
        distances: (S, c1 + c2) continuous features.

    Returns:
        (S,) float64 reward in {-10, 0, 5}.
    """
    near1 = distances[:, 0] < 3
    near2 = distances[:, 1] < 2
    return R_SCALE * np.where(near1, np.where(near2, 1.0, -2.0), 0.0)


def objectworld(
    size: int = 32,
    c1: int = 2,
    c2: int = 2,
    placement_prob: float = 0.05,
    determinism: float = 0.7,
    discount: float = 0.9,
    continuous: bool = True,
    seed: int = 0,
    placement: tuple[np.ndarray, np.ndarray] | None = None,
) -> World:
    """Build an object world.

    Args:
        size: n, the side of the grid (n >= 2); S = n * n, state ``s = y*n + x``.
        c1: number of primary colours (>= 1).
        c2: number of secondary colours (>= 1).
        placement_prob: probability of an object in a cell per placement round.
        determinism: probability of the intended move, in [0, 1].
        discount: the discount factor, in [0, 1).
        continuous: the features are the (S, c1+c2) distances if true, else
            the (S, (n-1)(c1+c2)) indicators; the other set is ``alt_features``.
        seed: seed of the numpy generator that places the objects (ignored
            when ``placement`` is given).
        placement: ``(primary, secondary)``, two (S,) integer arrays of colours
            (0 = empty, 1..c1 resp. 1..c2, non-zero in the same cells), to
            rebuild a given world instead of placing objects at random.

    Returns:
        A :class:`World` with ``reward`` (S,) in {-10, 0, 5} and
        ``layout = {"primary", "secondary"}``.
    """
    size = check_int("size", size, minimum=2)
    c1 = check_int("c1", c1, minimum=1)
    c2 = check_int("c2", c2, minimum=1)
    placement_prob = check_probability("placement_prob", placement_prob)
    determinism = check_probability("determinism", determinism)
    discount = check_discount(discount)
    seed = check_int("seed", seed, minimum=0)
    S = size * size
    if placement is None:
        primary, secondary = place_objects(
            size, c1, c2, placement_prob, np.random.default_rng(seed)
        )
    else:
        if len(placement) != 2:
            raise ValueError("placement must be a pair (primary, secondary) of (S,) arrays")
        primary = check_labels("placement primary", placement[0], c1, (S,))
        secondary = check_labels("placement secondary", placement[1], c2, (S,))
        if np.any((primary > 0) != (secondary > 0)):
            raise ValueError(
                "placement primary and secondary must be non-zero in the same cells "
                "(every object has both colours)"
            )
    dist, discrete = objectworld_features(size, c1, c2, primary, secondary)
    successors, probs = grid_transitions(size, determinism)
    params = dict(
        size=size,
        c1=c1,
        c2=c2,
        placement_prob=placement_prob,
        determinism=determinism,
        discount=discount,
        continuous=bool(continuous),
        seed=seed,
        placement=None if placement is None else "explicit",
    )
    return World(
        name="objectworld",
        mdp=TabularMDP(successors, probs, discount),
        features=dist if continuous else discrete,
        reward=objectworld_reward(dist),
        shape=(size, size),
        params=params,
        layout={"primary": primary, "secondary": secondary},
        alt_features=discrete if continuous else dist,
    )
