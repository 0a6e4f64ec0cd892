"""Features of state-action pairs, from a state's features and an action's."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["state_action_features"]


def state_action_features(features: Any, num_actions: int, *, actions: Any = None) -> np.ndarray:
    """(S, A, F + G) features of each state-action pair: the state's next to the action's.

    A reward over these is an (S, A) reward (every model and baseline learns
    one from (S, A, F) features), so it can tell apart two actions that lead
    to the same next states but not at the same cost, which a state reward
    cannot (e.g. a step along a cliff and a step into it).

    Args:
        features: (S, F) state features.
        num_actions: A, the MDP's number of actions.
        actions: (A, G) action features; default the action's one-hot
            (G = A).

    Returns:
        (S, A, F + G) float64 array: ``out[s, a] = [features[s], actions[a]]``.

    Raises:
        ValueError: naming the argument, for features that are not a finite
            (S, F) array, a non-positive ``num_actions``, or action features
            that are not a finite (A, G) array.

    Example:
        >>> state_action_features(np.eye(2), 3).shape
        (2, 3, 5)
    """
    X = np.asarray(features, dtype=float)
    if X.ndim != 2:
        raise ValueError(f"features must have shape (S, F); got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("features must be finite")
    if (
        isinstance(num_actions, bool)
        or not isinstance(num_actions, (int, np.integer))
        or num_actions < 1
    ):
        raise ValueError(f"num_actions must be a positive integer; got {num_actions!r}")
    A = int(num_actions)
    G = np.eye(A) if actions is None else np.asarray(actions, dtype=float)
    if G.ndim != 2 or G.shape[0] != A:
        raise ValueError(f"actions must have shape (A, G) = ({A}, G); got {G.shape}")
    if not np.all(np.isfinite(G)):
        raise ValueError("actions must be finite")
    S = X.shape[0]
    return np.concatenate(
        [
            np.broadcast_to(X[:, None, :], (S, A, X.shape[1])),
            np.broadcast_to(G[None], (S, A, G.shape[1])),
        ],
        axis=-1,
    )
