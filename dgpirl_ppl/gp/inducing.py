"""Choosing the inducing states ``W`` (a subset of the state features).

Selection happens once, outside ``jit``, in NumPy; it is deterministic given
the seed. Methods:

* ``"examplesplus"`` (the toolkit's default, also the DGP-IRL authors'): every
  distinct demonstrated state, topped up with random other states to ``num``.
  When the demonstrations visit more than ``num`` distinct states the toolkit
  keeps them all, so K grows with the data; ``overflow`` chooses between that
  (``"keep"``, the default) and a hard cap (``"random"``: a random subset of
  the visited states; ``"visits"``: the ``num`` most visited, ties to the
  lower index, as in a later variant of the toolkit's code).
* ``"random"``: ``num`` states drawn uniformly without replacement.
* ``"kmeans"``: k-means (k-means++ start, Lloyd iterations) on the features;
  each centroid is replaced by the nearest state not already taken, so the
  indices are distinct.

All methods return the indices sorted ascending, as the toolkit does.

For state-action features (S, A, F) -- a GP over the S * A state-action
points -- :func:`select_inducing_pairs` chooses among the pairs instead: the
indices are ``s * A + a`` into the (S * A, F) flattened features, and
``"examplesplus"`` keeps every demonstrated *pair* (:func:`demonstrated_pairs`),
topped up with random other pairs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["INDUCING_METHODS", "demonstrated_pairs", "select_inducing", "select_inducing_pairs"]

#: The ``method`` names :func:`select_inducing` accepts.
INDUCING_METHODS = ("examplesplus", "random", "kmeans")
_OVERFLOW = ("keep", "random", "visits")


def _rng(key: Any) -> np.random.Generator:
    """A NumPy generator from an int seed, a Generator, or a JAX PRNG key."""
    if isinstance(key, np.random.Generator):
        return key
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        if key < 0:
            raise ValueError(f"key must be a non-negative seed, got {key}")
        return np.random.default_rng(int(key))
    try:
        import jax

        if isinstance(key, jax.Array):
            if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
                key = jax.random.key_data(key)
            data = np.asarray(key).astype(np.uint32).ravel()
            return np.random.default_rng(np.random.SeedSequence(data.tolist()))
    except ImportError:  # pragma: no cover - jax is a core dependency
        pass
    raise TypeError(
        f"key must be an int seed, a numpy Generator or a jax PRNG key, got {type(key).__name__}"
    )


def _demo_state_array(demo_states: Any, num_states: int) -> np.ndarray:
    """Flatten demonstrated states to a 1-d int array, dropping padding.

    Accepts an array of state indices of any shape, or an object with a
    ``states`` (N, T) attribute and optionally ``lengths`` (N,): only the first
    ``lengths[i]`` steps of trajectory i count.
    """
    if demo_states is None:
        return np.zeros(0, dtype=np.int64)
    if hasattr(demo_states, "states"):
        states = np.asarray(demo_states.states)
        lengths = getattr(demo_states, "lengths", None)
        if lengths is not None and states.ndim == 2:
            lengths = np.asarray(lengths)
            mask = np.arange(states.shape[1])[None, :] < lengths[:, None]
            states = states[mask]
    else:
        states = np.asarray(demo_states)
    states = states.ravel()
    if states.size and not np.issubdtype(states.dtype, np.integer):
        if not np.all(np.equal(np.mod(states, 1), 0)):
            raise ValueError("demo_states must hold integer state indices")
        states = states.astype(np.int64)
    states = states.astype(np.int64)
    if states.size and (states.min() < 0 or states.max() >= num_states):
        raise ValueError(
            f"demo_states must be state indices in [0, {num_states}), got values in "
            f"[{states.min()}, {states.max()}]"
        )
    return states


def _examplesplus(
    rng: np.random.Generator, visited: np.ndarray, num_states: int, num: int, overflow: str
) -> np.ndarray:
    distinct, counts = np.unique(visited, return_counts=True)
    if distinct.size > num:
        if overflow == "keep":
            return distinct
        if overflow == "random":
            return np.sort(rng.choice(distinct, size=num, replace=False))
        order = np.lexsort((distinct, -counts))  # most visited first, ties to lower index
        return np.sort(distinct[order[:num]])
    others = np.setdiff1d(np.arange(num_states), distinct, assume_unique=True)
    extra = rng.permutation(others)[: num - distinct.size]
    return np.sort(np.concatenate([distinct, extra]))


def _kmeans(rng: np.random.Generator, X: np.ndarray, num: int, iterations: int = 50) -> np.ndarray:
    n = X.shape[0]
    # k-means++ seeding
    centres = np.empty((num, X.shape[1]))
    centres[0] = X[rng.integers(n)]
    d2 = np.sum((X - centres[0]) ** 2, axis=1)
    for j in range(1, num):
        total = d2.sum()
        idx = rng.integers(n) if total <= 0 else rng.choice(n, p=d2 / total)
        centres[j] = X[idx]
        d2 = np.minimum(d2, np.sum((X - centres[j]) ** 2, axis=1))
    for _ in range(iterations):
        dist = _sq_dist(X, centres)
        assign = np.argmin(dist, axis=1)
        new = centres.copy()
        for j in range(num):
            members = assign == j
            if members.any():
                new[j] = X[members].mean(axis=0)
        if np.allclose(new, centres):
            centres = new
            break
        centres = new
    # Nearest distinct state to each centroid, greedily by closeness.
    dist = _sq_dist(centres, X)
    taken = np.zeros(n, dtype=bool)
    chosen = np.empty(num, dtype=np.int64)
    for j in np.argsort(dist.min(axis=1), kind="stable"):
        row = np.where(taken, np.inf, dist[j])
        chosen[j] = int(np.argmin(row))
        taken[chosen[j]] = True
    return np.sort(chosen)


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.maximum(
        np.sum(a * a, axis=1)[:, None] + np.sum(b * b, axis=1)[None, :] - 2.0 * a @ b.T, 0.0
    )


def select_inducing(
    key: Any,
    X: Any,
    demo_states: Any = None,
    num: int = 64,
    method: str = "examplesplus",
    *,
    overflow: str = "keep",
    kmeans_iterations: int = 50,
) -> np.ndarray:
    """Indices of the states whose features become the inducing inputs ``W``.

    Args:
        key: int seed, ``numpy.random.Generator``, or JAX PRNG key; the result
            is a deterministic function of it.
        X: (S, F) state features.
        demo_states: demonstrated states: an int array of any shape (e.g. the
            (N, T) ``states`` of the demonstrations, every entry a valid state),
            or an object with ``states`` (N, T) and optional ``lengths`` (N,)
            attributes (steps past a trajectory's length are ignored). Used by
            ``"examplesplus"`` only; ``None`` means no demonstrations.
        num: the number of inducing states K, 1 <= num <= S.
        method: ``"examplesplus"``, ``"random"`` or ``"kmeans"``.
        overflow: for ``"examplesplus"`` when more than ``num`` distinct
            states are demonstrated: ``"keep"`` all of them (K > num, the
            toolkit's behaviour), or cap at ``num`` with a ``"random"``
            subset or the most-``"visits"``-ed states.
        kmeans_iterations: the most Lloyd iterations for ``"kmeans"``.

    Returns:
        (K,) int64 array of distinct state indices, sorted ascending; K = num
        except for ``"examplesplus"`` with ``overflow="keep"`` and more than
        ``num`` distinct demonstrated states.

    Raises:
        ValueError: for ``num`` outside [1, S], an unknown ``method`` or
            ``overflow``, a malformed ``X``, or out-of-range ``demo_states``.
    """
    X = np.asarray(X)
    if X.ndim != 2:
        raise ValueError(f"X must be a 2-d (S, F) feature matrix, got shape {X.shape}")
    num_states = X.shape[0]
    if isinstance(num, bool) or not isinstance(num, (int, np.integer)):
        raise TypeError(f"num must be an int, got {type(num).__name__}")
    if num < 1 or num > num_states:
        raise ValueError(
            f"num must be between 1 and the number of states ({num_states}), got {num}"
        )
    if method not in INDUCING_METHODS:
        raise ValueError(f"method must be one of {INDUCING_METHODS}, got {method!r}")
    if overflow not in _OVERFLOW:
        raise ValueError(f"overflow must be one of {_OVERFLOW}, got {overflow!r}")
    visited = _demo_state_array(demo_states, num_states)
    rng = _rng(key)
    if method == "examplesplus":
        out = _examplesplus(rng, visited, num_states, int(num), overflow)
    elif method == "random":
        out = np.sort(rng.choice(num_states, size=int(num), replace=False))
    else:
        out = _kmeans(rng, X.astype(np.float64), int(num), kmeans_iterations)
    return out.astype(np.int64)


def demonstrated_pairs(demos: Any, num_actions: int) -> np.ndarray:
    """(n,) the flattened index ``s * A + a`` of every valid demonstrated step.

    Args:
        demos: an object with ``states`` and ``actions`` (N, T) and optional
            ``lengths`` (N,) attributes (:class:`~dgpirl_ppl.mdp.Demonstrations`;
            steps past a trajectory's length are ignored), or ``None``.
        num_actions: A.

    Returns:
        (n,) int64 array, one entry per valid step (repeats kept).
    """
    if demos is None:
        return np.zeros(0, dtype=np.int64)
    if not (hasattr(demos, "states") and hasattr(demos, "actions")):
        raise TypeError(
            "demos must have states and actions (N, T) arrays (e.g. Demonstrations); "
            f"got {type(demos).__name__}"
        )
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    lengths = getattr(demos, "lengths", None)
    if lengths is not None and states.ndim == 2:
        mask = np.arange(states.shape[1])[None, :] < np.asarray(lengths)[:, None]
        states, actions = states[mask], actions[mask]
    states, actions = states.ravel().astype(np.int64), actions.ravel().astype(np.int64)
    if actions.size and (actions.min() < 0 or actions.max() >= num_actions):
        raise ValueError(
            f"demos take actions in [{actions.min()}, {actions.max()}], outside [0, {num_actions})"
        )
    return states * int(num_actions) + actions


def select_inducing_pairs(
    key: Any,
    X: Any,
    demos: Any = None,
    num: int = 64,
    method: str = "examplesplus",
    *,
    overflow: str = "keep",
    kmeans_iterations: int = 50,
) -> np.ndarray:
    """Indices of the state-action pairs whose features become the inducing inputs.

    :func:`select_inducing` on the S * A points of state-action features:
    ``X`` (S, A, F) is flattened to (S * A, F) (row ``s * A + a`` the pair
    (s, a)), and ``"examplesplus"`` keeps every demonstrated pair
    (:func:`demonstrated_pairs`), topped up with random other pairs to ``num``.

    Args:
        key: as for :func:`select_inducing`.
        X: (S, A, F) state-action features.
        demos: the demonstrations (``states``, ``actions`` and optional
            ``lengths`` attributes), or ``None``.
        num: K, 1 <= num <= S * A.
        method: ``"examplesplus"``, ``"random"`` or ``"kmeans"`` (over the
            S * A pairs), as for :func:`select_inducing`.
        overflow: for ``"examplesplus"`` when more than ``num`` distinct
            pairs are demonstrated: ``"keep"`` all of them, or cap at ``num``
            with a ``"random"`` subset or the most-``"visits"``-ed pairs, as
            for :func:`select_inducing`.
        kmeans_iterations: the most Lloyd iterations for ``"kmeans"``.

    Returns:
        (K,) int64 array of distinct indices into the S * A flattened pairs,
        sorted ascending.
    """
    X = np.asarray(X)
    if X.ndim != 3:
        raise ValueError(f"X must be (S, A, F) state-action features, got shape {X.shape}")
    S, A, F = X.shape
    pairs = demonstrated_pairs(demos, A)
    if pairs.size and pairs.max() >= S * A:
        raise ValueError(f"demos visit states outside [0, {S})")
    return select_inducing(
        key, X.reshape(S * A, F), pairs, num, method, overflow=overflow,
        kmeans_iterations=kmeans_iterations,
    )  # fmt: skip
