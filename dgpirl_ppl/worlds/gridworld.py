"""A plain grid world with a reward of the user's choosing."""

from __future__ import annotations

import numpy as np

from dgpirl_ppl.mdp.tabular import TabularMDP
from dgpirl_ppl.worlds.base import World, check_discount, check_int
from dgpirl_ppl.worlds.grid import check_probability, grid_transitions

__all__ = ["gridworld"]


def gridworld(
    size: int = 4,
    reward=None,
    determinism: float = 0.7,
    discount: float = 0.9,
    features=None,
) -> World:
    """Build an n x n grid with the toolkit's noisy five-action moves.

    The smallest world, for examples and tests.

    Args:
        size: n, the side of the grid (n >= 2); S = n * n, state ``s = y*n + x``.
        reward: (S,) or (S, 5) array, or an (n, n) array indexed ``[y, x]``;
            by default 1 in the corner state ``S - 1`` (x = y = n-1), 0 elsewhere.
        determinism: probability of the intended move, in [0, 1].
        discount: the discount factor, in [0, 1).
        features: (S, F) array; by default the (S, S) one-hot state indicators.

    Returns:
        A :class:`World` named ``"gridworld"`` with ``shape = (n, n)``.
    """
    size = check_int("size", size, minimum=2)
    determinism = check_probability("determinism", determinism)
    discount = check_discount(discount)
    S = size * size
    if reward is None:
        reward = np.zeros(S)
        reward[-1] = 1.0
    reward = np.asarray(reward, dtype=np.float64)
    if reward.shape == (size, size):
        reward = reward.reshape(S)
    if reward.shape not in ((S,), (S, 5)):
        raise ValueError(
            f"reward must have shape (S,) = ({S},), (S, 5) or (n, n) = ({size}, {size}); "
            f"got {reward.shape}"
        )
    if not np.all(np.isfinite(reward)):
        raise ValueError("reward contains non-finite values")
    if features is None:
        features = np.eye(S)
    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2 or features.shape[0] != S:
        raise ValueError(f"features must have shape (S, F) with S = {S}; got {features.shape}")
    successors, probs = grid_transitions(size, determinism)
    params = dict(size=size, determinism=determinism, discount=discount)
    return World(
        name="gridworld",
        mdp=TabularMDP(successors, probs, discount),
        features=features,
        reward=reward,
        shape=(size, size),
        params=params,
    )
