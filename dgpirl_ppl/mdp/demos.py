"""Demonstrations: a validated container and vectorised rollouts."""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .checks import check_mdp, check_policy, check_start, default_start, is_tracer
from .logs import _INT32_MAX, paired_episodes
from .tabular import TabularMDP

__all__ = [
    "Demonstrations",
    "demonstration_bucket",
    "sample_demonstrations",
    "state_action_counts",
]


@jax.tree_util.register_pytree_node_class
class Demonstrations:
    """N demonstrated trajectories of (up to) T steps.

    Args:
        states: (N, T) integer array of visited states.
        actions: (N, T) integer array of the actions taken there.
        lengths: (N,) integer array of valid lengths (default: all T). Steps at
            or beyond a trajectory's length are padding and ignored everywhere;
            their entries may hold anything (e.g. -1).

    Indices are checked against an MDP with :meth:`validate` (the likelihood
    and the models call it); construction checks shapes, integrality and that
    valid entries are non-negative. For episodes of different lengths (a list
    of per-episode arrays), use :meth:`from_episodes`.
    """

    def __init__(self, states: Any, actions: Any, lengths: Any = None):
        states_np = _rectangular(states, "states", "(N, T)")
        actions_np = _rectangular(actions, "actions", "(N, T)")
        if states_np.ndim == 1:
            states_np, actions_np = states_np[None], np.asarray(actions_np)[None]
        if states_np.ndim != 2:
            raise ValueError(f"states must have shape (N, T); got {states_np.shape}")
        if actions_np.shape != states_np.shape:
            raise ValueError(
                f"actions must have the same shape as states {states_np.shape}; got {actions_np.shape}"
            )
        N, T = states_np.shape
        if lengths is None:
            lengths_np = np.full((N,), T, np.int64)
        else:
            lengths_np = _whole(np.asarray(lengths), "lengths", "integers")
            if lengths_np.shape != (N,):
                raise ValueError(f"lengths must have shape (N,) = ({N},); got {lengths_np.shape}")
            if lengths_np.min(initial=0) < 0 or lengths_np.max(initial=0) > T:
                raise ValueError(f"lengths must lie in [0, T] = [0, {T}]")
        mask = np.arange(T)[None, :] < lengths_np[:, None]
        for name, arr in (("states", states_np), ("actions", actions_np)):
            valid = _whole(arr[mask], name, "an integer array")  # padding may hold anything
            if valid.size and (valid.min() < 0 or valid.max() > _INT32_MAX):
                i, t = np.argwhere(mask)[int(np.argmax((valid < 0) | (valid > _INT32_MAX)))]
                raise ValueError(
                    f"{name} must be non-negative at every valid step, and within the int32 "
                    f"range; got {arr[i, t].item()!r} (episode {i}, step {t})"
                )
        self.states = jnp.asarray(np.where(mask, states_np, 0), jnp.int32)
        self.actions = jnp.asarray(np.where(mask, actions_np, 0), jnp.int32)
        self.lengths = jnp.asarray(lengths_np, jnp.int32)

    def tree_flatten(self):
        """The pytree leaves ``(states, actions, lengths)`` and no aux data."""
        return (self.states, self.actions, self.lengths), None

    @classmethod
    def tree_unflatten(cls, _, children):
        """Demonstrations rebuilt from :meth:`tree_flatten`'s leaves, unchecked."""
        obj = object.__new__(cls)
        obj.states, obj.actions, obj.lengths = children
        return obj

    @classmethod
    def from_episodes(cls, states: Any, actions: Any) -> Demonstrations:
        """Build from episodes of any lengths, as they come.

        Args:
            states: a sequence of episodes, one 1-d sequence of state indices
                (non-negative integers) per episode, of any length >= 1: a
                list of lists or of 1-d arrays, or an (N, T) array.
            actions: the actions taken, in the same layout: ``actions[i]`` as
                long as ``states[i]``, ``actions[i][t]`` taken in
                ``states[i][t]``.

        Returns:
            :class:`Demonstrations` of ``N`` episodes padded to the longest,
            ``T``; ``lengths[i]`` is episode ``i``'s length, and
            :meth:`as_array` gives -1 at the padding (as :meth:`from_array`
            reads it).

        Raises:
            ValueError: naming the argument (and the episode and step) for a
                non-sequence, an empty episode, a non-integer or negative
                entry, or an episode whose states and actions differ in length.
                Indices are checked against an MDP by :meth:`validate`.

        Example:
            >>> d = Demonstrations.from_episodes([[0, 1, 2], [3]], [[1, 1, 0], [2]])
            >>> d.lengths.tolist(), d.as_array()[1].tolist()
            ([3, 1], [[3, 2], [-1, -1], [-1, -1]])
        """
        s_eps, a_eps = paired_episodes({"states": states, "actions": actions})
        lengths = np.array([len(e) for e in s_eps], np.int32)
        N, T = len(s_eps), int(lengths.max())
        s_pad = np.full((N, T), -1, np.int64)
        a_pad = np.full((N, T), -1, np.int64)
        for i, (s, a) in enumerate(zip(s_eps, a_eps, strict=True)):
            s_pad[i, : len(s)], a_pad[i, : len(a)] = s, a
        return cls(s_pad, a_pad, lengths)

    @classmethod
    def from_array(cls, trajectories: Any) -> Demonstrations:
        """Build from an (N, T, 2) array of (state, action) pairs, -1 marking padding.

        Padding must come at the end of a trajectory. A sequence of episodes
        of different lengths, each a (T_i, 2) sequence of (state, action)
        pairs, is padded here (as :meth:`from_episodes` pads states and
        actions given apart).

        Example:
            >>> Demonstrations.from_array([[[0, 1], [1, 2]], [[3, 0]]]).lengths.tolist()
            [2, 1]
        """
        episodes = _ragged_pairs(trajectories)
        if episodes is not None:
            return cls.from_episodes([e[:, 0] for e in episodes], [e[:, 1] for e in episodes])
        traj = _rectangular(trajectories, "trajectories", "(N, T, 2)")
        if traj.ndim != 3 or traj.shape[-1] != 2:
            raise ValueError(f"trajectories must have shape (N, T, 2); got {traj.shape}")
        valid = traj[..., 0] >= 0
        lengths = valid.sum(-1)
        if not np.array_equal(valid, np.arange(traj.shape[1])[None] < lengths[:, None]):
            raise ValueError("trajectories: padding (-1) must come after the valid steps")
        return cls(traj[..., 0], traj[..., 1], lengths.astype(np.int32))

    def padded(self, num: int, length: int | None = None) -> Demonstrations:
        """These demonstrations padded to ``num`` trajectories of ``length`` steps.

        The added trajectories are empty (length 0) and the added steps are
        padding, so every likelihood, count and check of the demonstrations
        is unchanged (a sum gains exact zeros). A fit pads its
        demonstrations to a few counts this way (:func:`demonstration_bucket`),
        so that its fits on one world with other numbers of demonstrations
        share one compiled program.

        Args:
            num: the number of trajectories, at least :attr:`num`.
            length: the padded length, at least :attr:`length` (default: it).

        Returns:
            :class:`Demonstrations` of shape (``num``, ``length``); ``self``
            where that is its shape already.
        """
        length = self.length if length is None else int(length)
        N, T = self.num, self.length
        if num < N or length < T:
            raise ValueError(
                f"padded: ({num}, {length}) is smaller than the demonstrations' ({N}, {T})"
            )
        if (num, length) == (N, T):
            return self
        widths = ((0, num - N), (0, length - T))
        # numpy where the arrays are concrete: an eager jnp.pad compiles a
        # program per shape, the cost padding is there to save
        pad = jnp.pad if any(is_tracer(x) for x in self.tree_flatten()[0]) else _np_pad
        obj = object.__new__(type(self))
        obj.states = pad(self.states, widths)
        obj.actions = pad(self.actions, widths)
        obj.lengths = pad(self.lengths, widths[:1])
        return obj

    @property
    def num(self) -> int:
        """N, the number of trajectories."""
        return int(self.states.shape[0])

    @property
    def length(self) -> int:
        """T, the padded trajectory length."""
        return int(self.states.shape[1])

    @property
    def mask(self) -> jax.Array:
        """(N, T) bool, True at valid steps."""
        return jnp.arange(self.length)[None, :] < self.lengths[:, None]

    def as_array(self) -> jax.Array:
        """(N, T, 2) int array of (state, action) pairs, -1 at padding."""
        pairs = jnp.stack([self.states, self.actions], axis=-1)
        return jnp.where(self.mask[..., None], pairs, -1)

    def validate(self, mdp: TabularMDP, name: str = "demos") -> Demonstrations:
        """Check the indices against ``mdp``; raise ``ValueError`` naming ``name``."""
        if any(is_tracer(x) for x in (self.states, self.actions, self.lengths)):
            return self
        mask = np.arange(self.length)[None, :] < np.asarray(self.lengths)[:, None]
        checks = (
            (np.asarray(self.states), mdp.num_states, "visit state", "states"),
            (np.asarray(self.actions), mdp.num_actions, "take action", "actions"),
        )
        for arr, n, verb, what in checks:
            bad = mask & ((arr < 0) | (arr >= n))
            if bad.any():
                i, t = np.argwhere(bad)[0]  # the first, in episode then step order
                more = int(bad.sum()) - 1
                raise ValueError(
                    f"{name} {verb} {arr[i, t]}, outside the MDP's {n} {what} "
                    f"(episode {i}, step {t}"
                    + (f", and {more} more step{'s' if more > 1 else ''}" if more else "")
                    + ("; demonstrations from another MDP?)" if what == "states" else ")")
                )
        return self

    def __len__(self) -> int:
        return self.num

    def __repr__(self) -> str:
        return (
            f"Demonstrations(num={self.num}, length={self.length}, steps={int(self.lengths.sum())})"
        )


#: The fewest (state, action) pairs a padded set of demonstrations holds
#: (:func:`demonstration_bucket`): below, padding costs a fit nothing measurable.
BUCKET_PAIRS = 512


def demonstration_bucket(num: int, length: int) -> int:
    """How many trajectories ``num`` demonstrations of ``length`` steps are padded to.

    The power of two at or above both ``num`` and ``BUCKET_PAIRS / length``
    (512 pairs): 4, 16 and 64 demonstrations of 8 steps are all padded to
    64, and fits on one world with any of them run one compiled program. The
    length is not padded: a model may fix it (a likelihood's event shape).

    Args:
        num: N, the number of demonstrations.
        length: T, their padded length.

    Returns:
        N', a Python int, for :meth:`Demonstrations.padded`.

    Example:
        >>> demonstration_bucket(4, 8), demonstration_bucket(100, 50), demonstration_bucket(3, 1000)
        (64, 128, 4)
    """
    return _power_of_two(max(int(num), -(-BUCKET_PAIRS // max(int(length), 1))))


def _power_of_two(n: int) -> int:
    return 1 << max(int(n) - 1, 0).bit_length()


def _np_pad(x: Any, widths: tuple) -> jax.Array:
    return jnp.asarray(np.pad(np.asarray(x), widths))


def state_action_counts(demos: Demonstrations, num_states: int, num_actions: int) -> jax.Array:
    """(S, A) visit counts of the valid demonstrated steps.

    Args:
        demos: the demonstrations.
        num_states: S, the number of states.
        num_actions: A, the number of actions.

    Returns:
        (S, A) float array: how many valid steps took action a in state s.
    """
    w = demos.mask.astype(jnp.result_type(float))
    flat = demos.states * num_actions + demos.actions
    counts = jax.ops.segment_sum(w.reshape(-1), flat.reshape(-1), num_states * num_actions)
    return counts.reshape(num_states, num_actions)


@partial(jax.jit, static_argnames=("num", "length"))
def rollout(key, mdp, policy, start, num, length):
    k0, kt = jax.random.split(key)
    s0 = jax.random.categorical(k0, jnp.log(start), shape=(num,)).astype(jnp.int32)
    log_policy = jnp.log(policy)
    log_probs = jnp.log(mdp.probs)

    def step(s, key):
        ka, ks = jax.random.split(key)
        a = jax.random.categorical(ka, log_policy[s]).astype(jnp.int32)  # (num,)
        k = jax.random.categorical(ks, log_probs[s, a])
        return mdp.successors[s, a, k], (s, a)

    _, (states, actions) = jax.lax.scan(step, s0, jax.random.split(kt, length))
    return states.T, actions.T


def sample_demonstrations(
    key: jax.Array,
    mdp: TabularMDP,
    policy: Any,
    num: int = 64,
    length: int = 8,
    start: Any = None,
) -> Demonstrations:
    """Roll out ``num`` trajectories of ``length`` steps, vectorised in JAX.

    Each trajectory starts from ``start``, takes ``a_t ~ policy(. | s_t)`` and
    moves to ``s_{t+1} ~ P(. | s_t, a_t)`` (the MDP's stochastic transitions).

    Args:
        key: a ``jax.random`` key.
        mdp: the MDP.
        policy: (S, A) action probabilities (e.g. ``soft_value_iteration(...).policy``).
        num: N, the number of trajectories.
        length: T, the steps per trajectory.
        start: (S,) start distribution, or an int start state (default: the
            MDP's ``mdp.start``, uniform where it is None).

    Returns:
        :class:`Demonstrations` with (N, T) states and actions.
    """
    check_mdp(mdp)
    dtype = getattr(key, "dtype", None)
    typed = dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)
    if not (typed or (np.shape(key) == (2,) and dtype == np.uint32)):
        raise TypeError(
            f"key must be a jax.random key (jax.random.key(0) or jax.random.PRNGKey(0)); got "
            f"{type(key).__name__}" + (f" of shape {key.shape}" if hasattr(key, "shape") else "")
        )
    for name, val in (("num", num), ("length", length)):
        if isinstance(val, bool) or int(val) != val or val < 1:
            raise ValueError(f"{name} must be a positive integer; got {val}")
    policy = check_policy(mdp, policy)
    if start is not None and np.ndim(start) == 0:
        s = int(start)
        if not 0 <= s < mdp.num_states:
            raise ValueError(f"start state must lie in [0, {mdp.num_states}); got {s}")
        start = jax.nn.one_hot(s, mdp.num_states, dtype=policy.dtype)
    start = check_start(mdp, default_start(mdp, start), policy.dtype)
    states, actions = rollout(key, mdp, policy, start, int(num), int(length))
    demos = object.__new__(Demonstrations)
    demos.states, demos.actions = states.astype(jnp.int32), actions.astype(jnp.int32)
    demos.lengths = jnp.full((int(num),), int(length), jnp.int32)
    return demos


def _ragged_pairs(x: Any) -> list[np.ndarray] | None:
    """The episodes of a sequence of (T_i, 2) pair sequences of different lengths
    (None for anything else, which :func:`_rectangular` then reads or refuses)."""
    if not isinstance(x, (list, tuple)) or len(x) < 2:
        return None
    try:
        episodes = [np.asarray(e) for e in x]
    except ValueError:
        return None
    if any(e.ndim != 2 or e.shape[-1] != 2 or e.dtype == object for e in episodes):
        return None
    if len({len(e) for e in episodes}) == 1:
        return None  # rectangular: read as an (N, T, 2) array
    return episodes


def _whole(arr: np.ndarray, name: str, kind: str) -> np.ndarray:
    """``arr`` as int64 where it holds whole numbers (integral finite floats too), else a
    ``TypeError`` naming ``name``."""
    if np.issubdtype(arr.dtype, np.integer) and arr.dtype != bool:
        return arr.astype(np.int64)
    if np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr)):
        if np.all(arr == np.round(arr)) and np.all(np.abs(arr) < 2.0**62):
            return arr.astype(np.int64)
    raise TypeError(
        f"{name} must be {kind}; got dtype {arr.dtype}"
        + (" holding non-integral or non-finite values" if arr.dtype.kind == "f" else "")
    )


def _rectangular(x: Any, name: str, shape: str) -> np.ndarray:
    """``np.asarray(x)``, with a ragged nesting refused by name (numpy says only
    'setting an array element with a sequence')."""
    try:
        arr = np.asarray(x)
    except ValueError:
        arr = None
    if arr is None or (arr.dtype == object and arr.ndim >= 1):
        raise ValueError(
            f"{name} must be a rectangular {shape} array; got sequences of different "
            "lengths (for episodes of different lengths, use "
            "Demonstrations.from_episodes(states, actions))"
        )
    return arr
