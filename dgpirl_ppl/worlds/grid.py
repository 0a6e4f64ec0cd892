"""Grid transitions shared by the grid benchmarks (the toolkit's gridworld moves)."""

from __future__ import annotations

import numpy as np

__all__ = ["MOVES", "grid_transitions", "check_probability"]

#: Actions 0..4 as (dx, dy): stay, y+1, x+1, y-1, x-1.
MOVES = np.array([[0, 0], [0, 1], [1, 0], [0, -1], [-1, 0]])


def check_probability(name: str, value: float) -> float:
    """Return ``value`` as a float, or raise ``ValueError`` unless it lies in [0, 1]."""
    value = float(value)
    if not np.isfinite(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1]; got {value}")
    return value


def grid_transitions(size: int, determinism: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """Successor lists and probabilities of an ``size`` x ``size`` grid.

    State ``s = y * size + x``. Every action lists the five moves (stay, y+1,
    x+1, y-1, x-1, clipped at the walls) as its successors, in that order; the
    intended move has probability ``determinism`` and each other move
    ``(1 - determinism) / 4``, exactly as the toolkit's ``gridworldbuild``.

    Args:
        size: n, the side of the grid (n >= 2).
        determinism: probability of the intended move, in [0, 1].

    Returns:
        successors: (n*n, 5, 5) int array; probs: (n*n, 5, 5) float64 array.
    """
    if isinstance(size, bool) or int(size) != size or size < 2:
        raise ValueError(f"size must be an integer >= 2; got {size}")
    size = int(size)
    determinism = check_probability("determinism", determinism)
    y, x = np.divmod(np.arange(size * size), size)
    nx = np.clip(x[:, None] + MOVES[None, :, 0], 0, size - 1)
    ny = np.clip(y[:, None] + MOVES[None, :, 1], 0, size - 1)
    moves = ny * size + nx  # (S, 5): successor of each move
    successors = np.repeat(moves[:, None, :], 5, axis=1)
    probs = np.full((5, 5), (1.0 - determinism) / 4.0)
    np.fill_diagonal(probs, determinism)
    probs = np.broadcast_to(probs, successors.shape).copy()
    return successors, probs
