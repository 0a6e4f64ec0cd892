"""Logged data as it comes: ragged episodes, and transition models estimated from them.

The parsers here turn a user's logs -- a list of per-episode state (or action)
sequences of any lengths, or one flat array of logged transitions -- into
checked int64 NumPy arrays, raising a ``ValueError`` that names the argument,
the episode and the step at fault. :meth:`Demonstrations.from_episodes
<dgpirl_ppl.mdp.Demonstrations.from_episodes>` and
:meth:`TabularMDP.from_transitions <dgpirl_ppl.mdp.TabularMDP.from_transitions>`
are built on them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["episode_list", "estimate_transitions", "transition_counts"]

_INT32_MAX = int(np.iinfo(np.int32).max)


def _is_sequence(x: Any) -> bool:
    """A list/tuple/other sequence or an array of rank >= 1 (not a string or a mapping)."""
    if isinstance(x, (str, bytes)):
        return False
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        return len(x.shape) >= 1
    return isinstance(x, Sequence)


def int_vector(x: Any, label: str, *, allow_empty: bool = False) -> np.ndarray:
    """``x`` as a 1-d int64 array of non-negative integers; ``ValueError`` naming ``label``.

    Integral floats (``2.0``) are accepted; booleans, strings, non-integral or
    non-finite floats and negative entries are not.
    """
    if not _is_sequence(x):
        raise ValueError(
            f"{label} must be a 1-d sequence of integers; got {type(x).__name__}"
            + (" (for a single episode, pass [states])" if np.ndim(x) == 0 else "")
        )
    try:
        arr = np.asarray(x)
    except ValueError:  # a ragged nesting
        raise ValueError(
            f"{label} must be a 1-d sequence of integers; got nested sequences"
        ) from None
    if arr.dtype == object:  # e.g. Python ints in an object array
        try:
            arr = np.asarray(arr.tolist())
        except ValueError:
            raise ValueError(
                f"{label} must be a 1-d sequence of integers; got nested sequences"
            ) from None
    if arr.ndim != 1:
        raise ValueError(f"{label} must be a 1-d sequence of integers; got shape {arr.shape}")
    if arr.size == 0:
        if allow_empty:
            return np.zeros((0,), np.int64)
        raise ValueError(f"{label} is empty: every episode needs at least one step")
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ValueError(f"{label} must hold integers; got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating):
        bad = ~np.isfinite(arr) | (arr != np.round(np.where(np.isfinite(arr), arr, 0)))
        if bad.any():
            t = int(np.argmax(bad))
            raise ValueError(f"{label} holds a non-integer entry {arr[t].item()!r} at step {t}")
    if arr.min() < 0:
        t = int(np.argmax(arr < 0))
        raise ValueError(f"{label} holds a negative entry {arr[t].item()!r} at step {t}")
    if arr.max() > _INT32_MAX:
        t = int(np.argmax(arr > _INT32_MAX))
        raise ValueError(
            f"{label} holds entry {arr[t].item()!r} at step {t}, beyond the int32 range"
        )
    return arr.astype(np.int64)


def episode_list(x: Any, name: str) -> list[np.ndarray]:
    """Per-episode sequences (a list of 1-d integer sequences of any lengths, or an
    (N, T) array) as a list of 1-d int64 arrays; ``ValueError`` naming ``name[i]``."""
    if not _is_sequence(x):
        raise ValueError(
            f"{name} must be a sequence of episodes (one 1-d sequence of integers per "
            f"episode); got {type(x).__name__}"
        )
    episodes = [int_vector(e, f"{name}[{i}]") for i, e in enumerate(x)]
    if not episodes:
        raise ValueError(f"{name} holds no episodes")
    return episodes


def paired_episodes(named: dict[str, Any]) -> list[list[np.ndarray]]:
    """Several per-episode arguments that pair up step by step (states, actions, ...):
    the same number of episodes, and of steps in each."""
    (first, x0), *rest = named.items()
    e0 = episode_list(x0, first)
    out = [e0]
    for name, x in rest:
        e = episode_list(x, name)
        if len(e) != len(e0):
            raise ValueError(f"{name} has {len(e)} episodes but {first} has {len(e0)}")
        for i, (a, b) in enumerate(zip(e0, e, strict=True)):
            if len(b) != len(a):
                raise ValueError(
                    f"{name}[{i}] has {len(b)} steps but {first}[{i}] has {len(a)}: "
                    f"episode {i}'s {first} and {name} must pair up step by step"
                )
        out.append(e)
    return out


def _is_flat(x: Any) -> bool:
    """A 1-d array, or a sequence of scalars: one pool of transitions, not episodes."""
    if hasattr(x, "shape") and hasattr(x, "dtype") and x.dtype != object:
        return len(x.shape) == 1
    return _is_sequence(x) and len(x) > 0 and all(np.ndim(e) == 0 for e in x)


def _check_range(episodes: list[np.ndarray], name: str, n: int, what: str, flat: bool) -> None:
    for i, e in enumerate(episodes):
        if e.size and e.max() >= n:
            t = int(np.argmax(e >= n))
            where = f"{name}[{t}]" if flat else f"{name}[{i}][{t}]"
            raise ValueError(f"{where} = {e[t]} lies outside [0, {n}) ({what} = {n})")


def _count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")
    return int(value)


def parse_transitions(
    states: Any, actions: Any, next_states: Any, num_states: Any, num_actions: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray] | None]:
    """Flat ``(s, a, s2)`` int64 arrays of checked transitions, and the episodes'
    state sequences (None for flat input)."""
    S, A = _count("num_states", num_states), _count("num_actions", num_actions)
    named = {"states": states, "actions": actions, "next_states": next_states}
    flat = [_is_flat(x) for x in named.values()]
    if all(flat):
        arrays = [int_vector(x, name, allow_empty=True) for name, x in named.items()]
        for name, arr in zip(("actions", "next_states"), arrays[1:], strict=True):
            if len(arr) != len(arrays[0]):
                raise ValueError(
                    f"{name} has {len(arr)} entries but states has {len(arrays[0])}: "
                    "each transition needs a state, an action and a next state"
                )
        if len(arrays[0]) == 0:
            raise ValueError("states holds no transitions")
        episodes = None
        split = [[a] for a in arrays]
    elif not any(flat):
        split = paired_episodes(named)
        episodes = split[0]
    else:
        raise ValueError(
            "states, actions and next_states must all be 1-d arrays of transitions or all "
            "sequences of episodes (one 1-d array per episode); got a mix"
        )
    for (name, _), eps, n, what in zip(
        named.items(), split, (S, A, S), ("num_states", "num_actions", "num_states"), strict=True
    ):
        _check_range(eps, name, n, what, episodes is None)
    s, a, s2 = (np.concatenate(eps) for eps in split)
    return s, a, s2, episodes


def transition_counts(
    states: Any, actions: Any, next_states: Any, num_states: int, num_actions: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The observed transitions, grouped: ``(pair, successor, count)``, three 1-d arrays
    sorted by pair ``s * A + a`` then successor, one entry per distinct ``(s, a, s')``.

    Arguments as for :meth:`TabularMDP.from_transitions
    <dgpirl_ppl.mdp.TabularMDP.from_transitions>`.
    """
    s, a, s2, _ = parse_transitions(states, actions, next_states, num_states, num_actions)
    return _group(s, a, s2, int(num_states), int(num_actions))


def _group(s, a, s2, S: int, A: int):
    keys, counts = np.unique((s * A + a) * S + s2, return_counts=True)
    pair, succ = np.divmod(keys, S)
    return pair, succ, counts


def estimate_transitions(
    states: Any,
    actions: Any,
    next_states: Any,
    num_states: Any,
    num_actions: Any,
    prior: Any,
    start: Any,
) -> tuple[np.ndarray, np.ndarray, Any]:
    """``(successors, probs, start)`` of :meth:`TabularMDP.from_transitions
    <dgpirl_ppl.mdp.TabularMDP.from_transitions>` (which states the rule)."""
    if isinstance(prior, bool) or not isinstance(prior, (int, float, np.integer, np.floating)):
        raise ValueError(f"prior must be a finite number >= 0; got {prior!r}")
    if not (np.isfinite(prior) and prior >= 0):
        raise ValueError(f"prior must be a finite number >= 0; got {prior!r}")
    s, a, s2, episodes = parse_transitions(states, actions, next_states, num_states, num_actions)
    S, A = int(num_states), int(num_actions)

    if isinstance(start, str):
        if start != "empirical":
            raise ValueError(f"start must be None, 'empirical' or an (S,) array; got {start!r}")
        if episodes is None:
            raise ValueError(
                "start='empirical' needs episodes (sequences of per-episode arrays, whose "
                "first states it counts), not 1-d arrays of transitions"
            )
        first = np.array([e[0] for e in episodes])
        start = np.bincount(first, minlength=S) / len(first)

    pair, succ, counts = _group(s, a, s2, S, A)
    distinct = np.bincount(pair, minlength=S * A)  # m(s, a)
    visits = np.bincount(pair, weights=counts, minlength=S * A)  # n(s, a)
    K = int(max(1, distinct.max()))
    # rank of each distinct successor within its pair (sorted: pair, then successor)
    rank = np.arange(len(pair)) - (np.cumsum(distinct) - distinct)[pair]
    successors = np.repeat(np.arange(S), A)[:, None].repeat(K, 1)  # (S*A, K) self-loops
    probs = np.zeros((S * A, K))
    successors[pair, rank] = succ
    probs[pair, rank] = (counts + prior) / (visits[pair] + prior * distinct[pair])
    probs[visits == 0, 0] = 1.0  # unvisited: stay put
    return successors.reshape(S, A, K), probs.reshape(S, A, K), start
