"""Tabular MDPs from gymnasium environments that expose their model (the toy-text ones).

Gymnasium's discrete environments (FrozenLake, CliffWalking, Taxi, ...) keep
their dynamics in ``env.unwrapped.P``: ``P[s][a]`` is a list of
``(probability, next_state, reward, terminated)`` tuples, and their start
distribution in ``env.unwrapped.initial_state_distrib``. :func:`record` rolls a
policy in any environment with discrete observations and actions, through its
own ``reset``/``step``; :func:`gymnasium_features` gives state features for
FrozenLake, CliffWalking and Taxi (one-hot states elsewhere). Nothing here
imports gymnasium (an optional dependency, ``pip install "dgpirl_ppl[gym]"``):
any object with those attributes works.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._compat import cliff_cells
from .demos import Demonstrations

__all__ = [
    "Episodes",
    "gymnasium_features",
    "gymnasium_model",
    "gymnasium_reward",
    "gymnasium_start",
    "record",
]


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

    Args:
        env: a gymnasium toy-text environment (wrapped or not) with a model
            table ``env.unwrapped.P``.

    Returns:
        (S, A) float64 numpy array.
    """
    P, S, A = _model_table(env)
    _, reward, terminal = _transitions(P, S, A)
    reward[terminal] = 0.0
    return reward


def gymnasium_start(env: Any) -> np.ndarray | None:
    """The environment's own (S,) start distribution, ``env.unwrapped.initial_state_distrib``
    (FrozenLake, CliffWalking and Taxi have one), as float64; None where it has none."""
    base = getattr(env, "unwrapped", env)
    d0 = getattr(base, "initial_state_distrib", None)
    return None if d0 is None else np.asarray(d0, dtype=np.float64)


#: The kinds of :func:`gymnasium_features`.
FEATURE_KINDS = ("auto", "onehot")


def _cells(n_rows: int, n_cols: int) -> np.ndarray:
    """(n_rows * n_cols, 2): each cell's row and column (row-major), scaled to [0, 1]."""
    row, col = np.divmod(np.arange(n_rows * n_cols), n_cols)
    return np.column_stack([row / max(n_rows - 1, 1), col / max(n_cols - 1, 1)])


def _num_states(base: Any) -> int:
    n = getattr(getattr(base, "observation_space", None), "n", None)
    if n is None or int(n) != n or int(n) < 1:
        raise TypeError(
            "env: gymnasium_features needs discrete observations (a Discrete space, with .n); "
            f"{type(base).__name__} has {type(getattr(base, 'observation_space', None)).__name__}"
        )
    return int(n)


def gymnasium_features(env: Any, kind: str = "auto") -> np.ndarray:
    """(S, F) float64 state features of a gymnasium toy-text environment.

    Args:
        env: the environment (wrapped or not); its state count is
            ``env.unwrapped.observation_space.n``.
        kind: ``"auto"`` (the default): the features below for the
            environments it knows, one-hot states for any other;
            ``"onehot"``: the (S, S) one-hot state indicators.

    ``"auto"`` gives, where the environment's class is (gymnasium itself is
    not imported):

    * ``FrozenLakeEnv`` (S = rows x cols): (S, 6), the cell's tile one-hot
      (``S``, ``F``, ``H``, ``G`` of ``env.unwrapped.desc``) next to its row
      and column scaled to [0, 1] (``row / (rows - 1)``, ``col / (cols - 1)``);
    * ``CliffWalkingEnv`` (S = 4 x 12): (S, 6), a one-hot of start / other /
      cliff / goal next to the row and column scaled to [0, 1];
    * ``TaxiEnv`` (S = 500): (S, 11), the taxi's row and column scaled to
      [0, 1], the passenger's place one-hot (5: four stands or in the taxi) and
      the destination one-hot (4);
    * any other: (S, S) one-hot states.

    A state-action model takes (S, A, F + A) features: these next to the
    action's one-hot (``dgpirl-ppl fit --state-action``).

    Returns:
        (S, F) float64 numpy array: F = 6 (FrozenLake, CliffWalking), 11
        (Taxi) or S (one-hot).

    Example:
        >>> env = gymnasium.make("FrozenLake-v1", map_name="8x8")
        >>> gymnasium_features(env).shape
        (64, 6)
    """
    if kind not in FEATURE_KINDS:
        raise ValueError(f"kind must be one of {FEATURE_KINDS}; got {kind!r}")
    base = getattr(env, "unwrapped", env)
    S = _num_states(base)
    name = type(base).__name__
    if kind == "onehot" or name not in ("FrozenLakeEnv", "CliffWalkingEnv", "TaxiEnv"):
        return np.eye(S)
    if name == "FrozenLakeEnv":
        desc = np.asarray(base.desc)
        tiles = np.stack([desc.reshape(-1) == t for t in (b"S", b"F", b"H", b"G")], 1)
        X = np.column_stack([tiles, _cells(*desc.shape)])
    elif name == "CliffWalkingEnv":
        n_rows, n_cols = (int(v) for v in base.shape)
        states = np.arange(n_rows * n_cols)
        cliff = np.asarray(cliff_cells(base)).reshape(-1).astype(bool)
        is_start = states == int(base.start_state_index)
        is_goal = states == n_rows * n_cols - 1
        other = ~(cliff | is_start | is_goal)
        X = np.column_stack([is_start, other, cliff, is_goal, _cells(n_rows, n_cols)])
    else:  # TaxiEnv: decode(s) = (taxi row, taxi col, passenger place, destination)
        dec = np.array([list(base.decode(s)) for s in range(S)])
        n_rows, n_cols = base.desc.shape[0] - 2, (base.desc.shape[1] - 1) // 2
        X = np.column_stack([
            dec[:, 0] / max(n_rows - 1, 1), dec[:, 1] / max(n_cols - 1, 1),
            np.eye(5)[dec[:, 2]], np.eye(4)[dec[:, 3]],
        ])  # fmt: skip
    X = X.astype(np.float64)
    if X.shape[0] != S:
        raise ValueError(f"env: {name}'s layout gives {X.shape[0]} cells, not its {S} states")
    return X


@dataclass(frozen=True, eq=False)
class Episodes:
    """Episodes rolled in an environment by :func:`record`: the demonstrations, and
    the logged transitions to estimate a model from.

    Attributes:
        demonstrations: the visited (state, action) pairs as
            :class:`~dgpirl_ppl.mdp.Demonstrations` (from
            :meth:`~dgpirl_ppl.mdp.Demonstrations.from_episodes`).
        states, actions, next_states: tuples of 1-d int64 arrays, one per
            episode, of equal length within an episode: in step ``t`` of
            episode ``i`` the agent took ``actions[i][t]`` in ``states[i][t]``
            and the environment moved it to ``next_states[i][t]``. The state
            an episode ends in is ``next_states[i][-1]`` (no action is taken
            there, so it is not among the demonstrations).
        rewards: tuple of 1-d float64 arrays, the rewards of those steps.
        terminated: (num,) bool, whether episode ``i`` ended in a terminal
            state (else it was truncated: by the environment's time limit or
            at ``max_steps``).
        num_states, num_actions: the environment's S and A.

    ``TabularMDP.from_transitions(ep.states, ep.actions, ep.next_states,
    ep.num_states, ep.num_actions, discount=..., start="empirical")`` estimates
    the model from them.
    """

    demonstrations: Demonstrations
    states: tuple[np.ndarray, ...]
    actions: tuple[np.ndarray, ...]
    next_states: tuple[np.ndarray, ...]
    rewards: tuple[np.ndarray, ...]
    terminated: np.ndarray
    num_states: int
    num_actions: int

    @property
    def num(self) -> int:
        """The number of episodes."""
        return len(self.states)

    @property
    def lengths(self) -> np.ndarray:
        """(num,) int64: each episode's number of steps (``len(states[i])``)."""
        return np.array([len(s) for s in self.states], np.int64)

    @property
    def ends(self) -> np.ndarray:
        """(num,) int64: the terminal state each episode ended in
        (``next_states[i][-1]``) where it ``terminated``, -1 where it was
        truncated. Not among the demonstrations (no action is taken there):
        :func:`~dgpirl_ppl.experiments.run_method`, given the episodes
        themselves, reads these for its ``"reach"`` check."""
        return np.array(
            [int(n[-1]) if t and len(n) else -1 for n, t in zip(self.next_states, self.terminated,
                                                              strict=True)],
            np.int64,
        )  # fmt: skip

    def __repr__(self) -> str:
        steps = sum(len(s) for s in self.states)
        return (
            f"Episodes(num={self.num}, steps={steps}, terminated={int(self.terminated.sum())}, "
            f"num_states={self.num_states}, num_actions={self.num_actions})"
        )


def _space_size(env: Any, name: str) -> int:
    space = getattr(env, name, None)
    n = getattr(space, "n", None)
    if n is None or int(n) != n or int(n) < 1:
        raise TypeError(
            "env: record needs discrete observations and actions (gymnasium's Discrete "
            f"spaces, with .n); its {name} is {type(space).__name__}"
        )
    offset = getattr(space, "start", 0)
    if np.ndim(offset) == 0 and offset != 0:
        raise ValueError(f"env: its {name} starts at {offset}; record needs indices from 0")
    return int(n)


def _positive(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")
    return int(value)


def _actor(policy: Any, S: int, A: int, rng: np.random.Generator) -> Callable[[int], int]:
    """``state -> action`` from a callable, (S,) integer actions or (S, A) probabilities."""
    if callable(policy):
        return policy
    arr = np.asarray(policy)
    if arr.shape == (S,) and np.issubdtype(arr.dtype, np.integer):
        if arr.min() < 0 or arr.max() >= A:
            raise ValueError(f"policy actions must lie in [0, {A})")
        return lambda s: arr[s]
    numeric = np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    if arr.shape != (S, A) or arr.dtype == bool or not numeric:
        raise ValueError(
            f"policy must be a callable state -> action, (S,) = ({S},) integer actions or "
            f"(S, A) = ({S}, {A}) action probabilities; got shape {arr.shape}, dtype {arr.dtype}"
        )
    p = arr.astype(np.float64)
    if not np.all(np.isfinite(p)) or p.min() < 0 or np.abs(p.sum(-1) - 1).max() > 1e-6:
        raise ValueError("policy rows must be probability distributions (summing to 1 within 1e-6)")
    cdf = np.cumsum(p, -1)
    return lambda s: min(int(np.searchsorted(cdf[s], rng.random() * cdf[s, -1], "right")), A - 1)


def _state(obs: Any, S: int, where: str) -> int:
    if isinstance(obs, (bool, np.bool_)) or np.ndim(obs) != 0 or int(obs) != obs:
        raise TypeError(f"env: {where} returned observation {obs!r}, not a discrete state")
    if not 0 <= int(obs) < S:
        raise ValueError(f"env: {where} returned state {obs!r}, outside [0, {S})")
    return int(obs)


def record(env: Any, policy: Any, num: int, *, max_steps: int, seed: int | None = None) -> Episodes:
    """Roll ``policy`` in the environment for ``num`` episodes, as logged data.

    Each episode starts with ``env.reset`` and steps with ``env.step`` until
    the environment says ``terminated`` or ``truncated`` (e.g. gymnasium's
    ``TimeLimit``), or ``max_steps`` steps have been taken. The environment
    is used as it is -- its own dynamics, start and randomness -- so the
    result is what a user's logs of that environment would be; no model
    (``env.unwrapped.P``) is needed.

    Args:
        env: an environment with discrete observation and action spaces
            (gymnasium's API: ``reset(seed=...) -> (obs, info)``,
            ``step(a) -> (obs, reward, terminated, truncated, info)``).
        policy: a callable ``state -> action`` (ints), an (S,) integer array
            of actions, or an (S, A) array of action probabilities (sampled
            with a generator seeded by ``seed``).
        num: the number of episodes, >= 1.
        max_steps: the most steps per episode, >= 1.
        seed: seeds the first ``env.reset`` (later episodes continue the
            environment's generator, as gymnasium recommends), the action
            space (``env.action_space.seed``, for callables that sample from
            it) and the (S, A) policy's sampling; the same seed gives the same
            episodes. None: unseeded.

    Returns:
        :class:`Episodes`: ``.demonstrations`` (a
        :class:`~dgpirl_ppl.mdp.Demonstrations` of the visited state-action
        pairs) and the per-episode ``states``, ``actions``, ``next_states``,
        ``rewards`` and ``terminated`` flags.

    Example:
        >>> env = gymnasium.make("FrozenLake-v1")
        >>> ep = record(env, np.full((16, 4), 0.25), 100, max_steps=100, seed=0)
        >>> mdp = TabularMDP.from_transitions(ep.states, ep.actions, ep.next_states,
        ...     16, 4, discount=0.99, start="empirical")
    """
    S, A = _space_size(env, "observation_space"), _space_size(env, "action_space")
    num, max_steps = _positive("num", num), _positive("max_steps", max_steps)
    if seed is not None and (isinstance(seed, bool) or int(seed) != seed or seed < 0):
        raise ValueError(f"seed must be a non-negative integer or None; got {seed!r}")
    rng = np.random.default_rng(seed)
    act = _actor(policy, S, A, rng)
    if seed is not None and hasattr(getattr(env, "action_space", None), "seed"):
        env.action_space.seed(int(seed))
    logs: dict[str, list] = {k: [] for k in ("states", "actions", "next_states", "rewards")}
    terminated = np.zeros(num, bool)
    for i in range(num):
        obs, _ = env.reset(seed=None if seed is None or i > 0 else int(seed))
        s = _state(obs, S, "reset")
        ep: dict[str, list] = {k: [] for k in logs}
        for _ in range(max_steps):
            a = act(s)
            if isinstance(a, (bool, np.bool_)) or np.ndim(a) != 0 or int(a) != a:
                raise TypeError(f"policy returned {a!r} in state {s}, not an action index")
            if not 0 <= int(a) < A:
                raise ValueError(f"policy returned action {a!r} in state {s}, outside [0, {A})")
            a = int(a)
            obs, reward, term, trunc, _ = env.step(a)
            s2 = _state(obs, S, "step")
            for k, v in zip(logs, (s, a, s2, float(reward)), strict=True):
                ep[k].append(v)
            s = s2
            if term or trunc:
                terminated[i] = bool(term)
                break
        for k in logs:
            logs[k].append(np.asarray(ep[k], np.float64 if k == "rewards" else np.int64))
    demos = Demonstrations.from_episodes(logs["states"], logs["actions"])
    return Episodes(
        demos, *(tuple(logs[k]) for k in logs), terminated=terminated, num_states=S, num_actions=A
    )
