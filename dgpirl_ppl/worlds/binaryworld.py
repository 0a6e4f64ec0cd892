"""Binary world (Wulfmeier et al. 2015), as in the DGP-IRL authors' code.

An n x n grid with the toolkit's noisy five-action moves; each cell is blue
(1) or red (0). A state's 9 binary features are the colours of its 3 x 3
neighbourhood (cells outside the grid count as 0). The true reward (x5) is +1
where exactly 4 of the 9 are blue, -1 where exactly 5 are, 0 elsewhere.
"""

from __future__ import annotations

import numpy as np

from dgpirl_ppl.mdp.tabular import TabularMDP
from dgpirl_ppl.worlds.base import World, check_discount, check_int, check_labels
from dgpirl_ppl.worlds.grid import check_probability, grid_transitions

__all__ = ["binaryworld", "binaryworld_features", "binaryworld_reward"]

#: The reward scale of the authors' code.
R_SCALE = 5.0


def binaryworld_features(size: int, colors: np.ndarray) -> np.ndarray:
    """The 3 x 3 neighbourhood features.

    Args:
        size: n.
        colors: (n*n,) 0/1 array, ``colors[y*n + x] = 1`` where cell (x, y) is blue.

    Returns:
        (S, 9) float64 array; column ``j`` is the colour of the cell at offset
        ``(dx, dy) = (j // 3 - 1, j % 3 - 1)``, 0 outside the grid.
    """
    grid = np.zeros((size + 2, size + 2))  # [y + 1, x + 1], a border of zeros
    grid[1:-1, 1:-1] = np.asarray(colors).reshape(size, size)
    columns = []
    for j in range(9):
        dx, dy = j // 3 - 1, j % 3 - 1
        columns.append(grid[1 + dy : size + 1 + dy, 1 + dx : size + 1 + dx].reshape(-1))
    return np.stack(columns, axis=1)


def binaryworld_reward(features: np.ndarray) -> np.ndarray:
    """+5 for exactly 4 blue cells among the 9, -5 for exactly 5, else 0.

    Args:
        features: (S, 9) neighbourhood features.

    Returns:
        (S,) float64 reward.
    """
    blue = features.sum(axis=1)
    return R_SCALE * ((blue == 4).astype(np.float64) - (blue == 5).astype(np.float64))


def binaryworld(
    size: int = 32,
    p_blue: float = 0.5,
    determinism: float = 0.7,
    discount: float = 0.9,
    seed: int = 0,
    colors: np.ndarray | None = None,
) -> World:
    """Build a binary world.

    Args:
        size: n, the side of the grid (n >= 2); S = n * n, state ``s = y*n + x``.
        p_blue: probability that a cell is blue, in [0, 1].
        determinism: probability of the intended move, in [0, 1].
        discount: the discount factor, in [0, 1).
        seed: seed of the numpy generator that colours the cells (ignored when
            ``colors`` is given).
        colors: (S,) 0/1 array to rebuild a given world (from a reference
            file's ``map``, indexed ``map[x, y]``: ``map.T.reshape(-1)``).

    Returns:
        A :class:`World` with (S, 9) ``features``, ``reward`` (S,) in {-5, 0, 5}
        and ``layout = {"colors"}``.
    """
    size = check_int("size", size, minimum=2)
    p_blue = check_probability("p_blue", p_blue)
    determinism = check_probability("determinism", determinism)
    discount = check_discount(discount)
    seed = check_int("seed", seed, minimum=0)
    S = size * size
    explicit = colors is not None
    if not explicit:
        colors = (np.random.default_rng(seed).random(S) < p_blue).astype(np.int64)
    else:
        colors = check_labels("colors", colors, 1, (S,))
    features = binaryworld_features(size, colors)
    successors, probs = grid_transitions(size, determinism)
    params = dict(
        size=size,
        p_blue=p_blue,
        determinism=determinism,
        discount=discount,
        seed=seed,
        colors="explicit" if explicit else None,
    )
    return World(
        name="binaryworld",
        mdp=TabularMDP(successors, probs, discount),
        features=features,
        reward=binaryworld_reward(features),
        shape=(size, size),
        params=params,
        layout={"colors": colors},
    )
