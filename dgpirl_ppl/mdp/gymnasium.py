"""Tabular MDPs from gymnasium environments that expose their model (the toy-text ones).

Gymnasium's discrete environments (FrozenLake, CliffWalking, Taxi, ...) keep
their dynamics in ``env.unwrapped.P``: ``P[s][a]`` is a list of
``(probability, next_state, reward, terminated)`` tuples. Nothing here imports
gymnasium: any object with that attribute works.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["gymnasium_model", "gymnasium_reward"]


def _model_table(env: Any) -> tuple[Mapping, int, int]:
    """``(P, S, A)`` of an environment exposing ``P[s][a]``; ``TypeError`` otherwise."""
    base = getattr(env, "unwrapped", env)
    P = getattr(base, "P", None)
    if not isinstance(P, Mapping) or not P:
        raise TypeError(
            "env: from_gymnasium needs an environment that exposes its model as "
            "env.unwrapped.P[s][a] = [(probability, next_state, reward, terminated), ...] "
            f"(gymnasium's toy-text environments do); {type(base).__name__} has none"
        )
    space = getattr(base, "observation_space", None)
    S = int(getattr(space, "n", len(P)))
    actions = getattr(getattr(base, "action_space", None), "n", None)
    A = int(actions) if actions is not None else len(P[next(iter(P))])
    if sorted(P) != list(range(S)):
        raise ValueError(f"env: P must have the states 0..{S - 1} as keys; got {len(P)} keys")
    for s in range(S):
        if not isinstance(P[s], Mapping) or sorted(P[s]) != list(range(A)):
            raise ValueError(f"env: P[{s}] must have the actions 0..{A - 1} as keys")
    return P, S, A


def _transitions(P: Mapping, S: int, A: int):
    """Per (s, a): ``{next_state: probability}``, expected reward, and the terminal states."""
    rows: list[list[dict[int, float]]] = []
    reward = np.zeros((S, A))
    terminal = np.zeros(S, bool)
    for s in range(S):
        row = []
        for a in range(A):
            outcomes = P[s][a]
            if len(outcomes) == 0:
                raise ValueError(f"env: P[{s}][{a}] lists no outcome")
            probs: dict[int, float] = {}
            for item in outcomes:
                if len(item) != 4:
                    raise ValueError(
                        f"env: P[{s}][{a}] entries must be (probability, next_state, reward, "
                        f"terminated); got {item!r}"
                    )
                p, s2, r, done = item
                p, r = float(p), float(r)
                if not (np.isfinite(p) and p >= 0) or not np.isfinite(r):
                    raise ValueError(f"env: P[{s}][{a}] has a bad probability or reward: {item!r}")
                if int(s2) != s2 or not 0 <= int(s2) < S:
                    raise ValueError(f"env: P[{s}][{a}] leads to {s2!r}, not a state in [0, {S})")
                s2 = int(s2)
                probs[s2] = probs.get(s2, 0.0) + p
                reward[s, a] += p * r
                if done:
                    terminal[s2] = True
            total = sum(probs.values())
            if abs(total - 1.0) > 1e-6:
                raise ValueError(f"env: P[{s}][{a}]'s probabilities sum to {total}, not 1")
            row.append(probs)
        rows.append(row)
    return rows, reward, terminal


def gymnasium_model(env: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(successors, probs)``, each (S, A, K), of a gymnasium environment's model.

    Terminal states (those a ``terminated`` transition enters) are made
    absorbing: every action keeps the agent there with probability 1, so
    occupancies and values are those of an episode that ends there.
    Successors are listed in increasing state order, padded with a
    zero-probability self-loop (as :meth:`TabularMDP.from_dense` does).
    """
    P, S, A = _model_table(env)
    rows, _, terminal = _transitions(P, S, A)
    for s in np.flatnonzero(terminal):
        rows[s] = [{int(s): 1.0} for _ in range(A)]
    K = max(len(d) for row in rows for d in row)
    successors = np.repeat(np.arange(S)[:, None, None], A, 1).repeat(K, 2)
    probs = np.zeros((S, A, K))
    for s, row in enumerate(rows):
        for a, d in enumerate(row):
            for k, s2 in enumerate(sorted(d)):
                successors[s, a, k], probs[s, a, k] = s2, d[s2]
    return successors, probs


def gymnasium_reward(env: Any) -> np.ndarray:
    """(S, A) expected immediate reward ``sum_s' P(s'|s,a) R(s,a,s')``, 0 in terminal states.

    The environment's own reward, to score a learned one against (e.g.
    :func:`~dgpirl_ppl.mdp.expected_value_difference`) or to demonstrate from.
    """
    P, S, A = _model_table(env)
    _, reward, terminal = _transitions(P, S, A)
    reward[terminal] = 0.0
    return reward
