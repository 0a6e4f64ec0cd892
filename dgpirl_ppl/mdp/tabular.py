"""Tabular MDPs with sparse (successor-list) transitions.

The layout is the IRL toolkit's ``sa_s``/``sa_p``: for every state ``s`` and
action ``a`` a short list of ``K`` successor states and their probabilities,
0-based here.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["TabularMDP", "PROB_ATOL", "START_ATOL", "predecessor_index"]

#: Rows of ``probs`` must sum to one within this absolute tolerance.
PROB_ATOL = 1e-6


def _check_distributions(p: np.ndarray, name: str) -> None:
    """``ValueError`` naming ``name`` unless every (s, a) row of ``p`` (S, A, K) is a
    distribution: non-negative, summing to 1 within :data:`PROB_ATOL`."""
    if p.size and p.min() < 0:
        raise ValueError(f"{name} must be non-negative; found {p.min()}")
    row_sums = p.sum(-1)
    err = np.abs(row_sums - 1.0)
    if err.size and err.max() > PROB_ATOL:
        s, a = np.unravel_index(np.argmax(err), err.shape)
        raise ValueError(
            f"{name} rows must sum to 1 within {PROB_ATOL}; row (s={s}, a={a}) sums to "
            f"{row_sums[s, a]:.9g}"
        )


#: A start distribution must sum to one within this absolute tolerance (or, where
#: its dtype is coarser, ``S`` times its machine epsilon: float32's 1.2e-7 each).
START_ATOL = 1e-8


def is_tracer(x: Any) -> bool:
    return isinstance(x, jax.core.Tracer)


@jax.tree_util.register_pytree_node_class
class TabularMDP:
    """A finite MDP with ``S`` states, ``A`` actions and ``K`` successors per pair.

    Args:
        successors: (S, A, K) integer array; ``successors[s, a, k]`` is the k-th
            possible next state after taking action ``a`` in state ``s``.
            Repeated entries are allowed (their probabilities add).
        probs: (S, A, K) float array; ``probs[s, a, k]`` is the probability of
            moving to ``successors[s, a, k]``. Each (s, a) row sums to one
            within :data:`PROB_ATOL`.
        discount: the discount factor, in [0, 1).
        start: optional (S,) start distribution (finite, non-negative, summing
            to one within :data:`START_ATOL` in float64), kept as
            ``mdp.start``; ``None`` (the default) for none. Where one is needed and the caller gives
            none, :func:`~dgpirl_ppl.mdp.expected_value_difference`,
            :func:`~dgpirl_ppl.mdp.value_score`,
            :func:`~dgpirl_ppl.mdp.policy_return` and
            :func:`~dgpirl_ppl.mdp.sample_demonstrations` use ``mdp.start``,
            and the uniform distribution when it is ``None``.

    Built from concrete arrays, it also holds ``predecessors``
    (:func:`predecessor_index`), with which the planners' transposed maps
    gather instead of scatter; ``None`` when built from traced arrays.

    The MDP is a JAX pytree: it passes through ``jit`` and ``vmap`` (the
    discount is static, the arrays are leaves; ``start`` is a leaf too, and a
    ``None`` start is an empty subtree, so it adds no leaf). Inputs are
    validated eagerly on construction; a ``ValueError`` names the argument at
    fault.

    Example:
        >>> P = np.full((2, 1, 2), 0.5); succ = np.array([[[0, 1]], [[1, 0]]])
        >>> mdp = TabularMDP(succ, P, discount=0.9)
        >>> mdp.num_states, mdp.num_actions
        (2, 1)
    """

    def __init__(self, successors: Any, probs: Any, discount: float = 0.9, *, start: Any = None):
        successors, probs = _validate(successors, probs, discount)
        self.successors = successors
        self.probs = probs
        self.discount = float(discount)
        self.start = _validate_start(start, int(successors.shape[0]))
        # Grid worlds list the same successors under every action; the
        # planners then gather S*K values per backup instead of S*A*K.
        self.shared_successors = not is_tracer(successors) and bool(
            np.all(np.asarray(successors) == np.asarray(successors)[:, :1, :])
        )
        index = (
            None
            if is_tracer(successors)
            else predecessor_index(np.asarray(successors), self.shared_successors)
        )
        self.predecessors = None if index is None else jnp.asarray(index)

    # -- pytree protocol ---------------------------------------------------
    def tree_flatten(self):
        """The leaves ``(successors, probs, predecessors, start)`` and the aux data
        ``(discount, shared_successors)``."""
        children = (self.successors, self.probs, self.predecessors, self.start)
        return children, (self.discount, self.shared_successors)

    @classmethod
    def tree_unflatten(cls, aux, children):
        """From ``(discount, shared_successors)`` and ``(successors, probs[,
        predecessors[, start]])``; without the predecessor index (None) the
        transposed maps scatter; without a start (None) there is none.
        Nothing is validated."""
        obj = object.__new__(cls)
        obj.successors, obj.probs, *rest = children
        obj.predecessors = rest[0] if rest else None
        obj.start = rest[1] if len(rest) > 1 else None
        obj.discount, obj.shared_successors = aux
        return obj

    # -- constructors ------------------------------------------------------
    @classmethod
    def from_dense(
        cls,
        P: Any,
        discount: float = 0.9,
        *,
        max_successors: int | None = None,
        start: Any = None,
    ):
        """Build from a dense transition tensor.

        Args:
            P: (S, A, S) array, ``P[s, a, s2]`` the probability of ``s -> s2``
                under ``a``.
            discount: the discount factor, in [0, 1).
            max_successors: K, the successor-list width; by default the largest
                number of non-zero entries in any (s, a) row. A row with more
                non-zero entries than this is an error.
            start: optional (S,) start distribution (as for the constructor).

        Returns:
            The equivalent :class:`TabularMDP`.
        """
        P = np.asarray(P)
        if P.ndim != 3 or P.shape[0] != P.shape[2]:
            raise ValueError(f"P must have shape (S, A, S); got shape {P.shape}")
        if not np.issubdtype(P.dtype, np.number) or np.issubdtype(P.dtype, np.complexfloating):
            raise TypeError(f"P must be a real array; got dtype {P.dtype}")
        if not np.all(np.isfinite(P)):
            raise ValueError("P contains non-finite values")
        _check_distributions(P, "P")
        nnz = (P != 0).sum(-1)
        k = int(max(1, nnz.max())) if max_successors is None else int(max_successors)
        if nnz.max() > k:
            raise ValueError(
                f"P has a row with {nnz.max()} successors, more than max_successors={k}"
            )
        # Stable sort puts non-zero entries first, in increasing state order.
        order = np.argsort(P == 0, axis=-1, kind="stable")[..., :k]
        probs = np.take_along_axis(P, order, axis=-1)
        # Pad unused slots with a self-loop of probability zero.
        pad = probs == 0
        states = np.broadcast_to(np.arange(P.shape[0])[:, None, None], order.shape)
        successors = np.where(pad, states, order)
        return cls(successors, probs, discount, start=start)

    @classmethod
    def from_gymnasium(cls, env: Any, discount: float = 0.99, *, start: Any = "env") -> TabularMDP:
        """Build from a gymnasium environment that exposes its model (``env.unwrapped.P``).

        ``P[s][a]`` lists ``(probability, next_state, reward, terminated)``
        (FrozenLake, CliffWalking, Taxi, ...); terminal states become
        absorbing. The environment's reward is
        :func:`~dgpirl_ppl.mdp.gymnasium_reward` ((S, A), to score a learned
        reward against). gymnasium itself is not imported.

        Args:
            env: the environment (wrapped or not).
            discount: the discount factor, in [0, 1); 0.99 by default.
            start: ``"env"`` (the default): the environment's own start
                distribution, ``env.unwrapped.initial_state_distrib`` (which
                FrozenLake, CliffWalking and Taxi have), or none where it has
                none; ``None``: no start distribution (uniform where one is
                needed); or an (S,) start distribution of your own.

        Returns:
            The :class:`TabularMDP`, (S, A, K) with K the most distinct
            successors of any state-action pair, with ``start`` as above.
        """
        from .gymnasium import gymnasium_model, gymnasium_start

        successors, probs = gymnasium_model(env)
        if isinstance(start, str):
            if start != "env":
                raise ValueError(f"start must be 'env', None or an (S,) array; got {start!r}")
            start = gymnasium_start(env)
        return cls(successors, probs, discount, start=start)

    @classmethod
    def from_transitions(
        cls,
        states: Any,
        actions: Any,
        next_states: Any,
        num_states: int,
        num_actions: int,
        *,
        discount: float,
        prior: float = 1.0,
        start: Any = None,
    ) -> TabularMDP:
        """Estimate the transition model from logged transitions ``(s, a, s')``.

        With ``N(s, a, s')`` the number of times ``s'`` followed action ``a``
        in state ``s``, ``n(s, a) = sum_s' N(s, a, s')``, and ``m(s, a)`` the
        number of *distinct* successors observed after ``(s, a)``:

        * a visited pair (``n(s, a) > 0``) moves to each observed successor
          with probability ``(N(s, a, s') + prior) / (n(s, a) + prior m(s, a))``
          -- the posterior mean of a symmetric Dirichlet(``prior``) over the
          observed successors only -- and never to a successor it was not
          seen to reach. ``prior = 0`` is the maximum-likelihood estimate
          ``N / n``; the default 1 is Laplace smoothing on the observed
          support. The bias is at most ``prior m / n`` per entry, so the
          estimate converges to the true model as the counts grow (once every
          true successor has been seen, which it is with probability one).
        * an unvisited pair (``n(s, a) = 0``) stays put: ``s -> s`` with
          probability 1. So states that are only ever entered (e.g. the
          terminal states of episodes, which no action is taken in) become
          absorbing, as :meth:`from_gymnasium` makes terminal states.
          Planning in the estimate treats an untried pair as a way to stay:
          where a reward pays on pairs the logs never tried, a planner can
          loop on them (on slippery FrozenLake, 64 expert episodes left five of
          the six goal-side pairs untried, and the true reward planned in the
          estimate lost 0.32 of the optimal 0.41). Fitting IRL with the
          estimate is less exposed: the demonstrations' own pairs are tried.

        The successor lists have width ``K = max m(s, a)`` (at least 1), in
        increasing state order, padded with a zero-probability self-loop (as
        :meth:`from_dense`); no pseudo-count is spread over unobserved
        states, so the model stays as sparse as the data.

        Args:
            states: the transitions' states: either a 1-d integer array (one
                entry per transition, in any order), or a sequence of 1-d
                integer arrays, one per episode (e.g.
                :func:`~dgpirl_ppl.mdp.gymnasium.record`'s ``Episodes``).
            actions: the actions taken, in the same layout and of the same
                lengths as ``states``.
            next_states: the states that followed, in the same layout
                (``next_states[i][t]`` the state after ``actions[i][t]`` in
                ``states[i][t]``).
            num_states: S; every entry of ``states`` and ``next_states`` must
                lie in [0, S).
            num_actions: A; every entry of ``actions`` must lie in [0, A).
            discount: the discount factor, in [0, 1).
            prior: the Dirichlet pseudo-count per observed successor, finite
                and >= 0.
            start: ``None`` (no start distribution), ``"empirical"`` (the
                frequencies of the episodes' first states; needs episodes), or
                an (S,) start distribution.

        Returns:
            The estimated :class:`TabularMDP`.
        """
        from .logs import estimate_transitions

        successors, probs, start = estimate_transitions(
            states, actions, next_states, num_states, num_actions, prior, start
        )
        return cls(successors, probs, discount, start=start)

    # -- views -------------------------------------------------------------
    @property
    def num_states(self) -> int:
        """S, the number of states."""
        return int(self.successors.shape[-3])

    @property
    def num_actions(self) -> int:
        """A, the number of actions."""
        return int(self.successors.shape[-2])

    @property
    def num_successors(self) -> int:
        """K, the width of the successor lists."""
        return int(self.successors.shape[-1])

    def without_predecessors(self) -> TabularMDP:
        """The same MDP without its predecessor index: its transposed maps
        scatter (the same bits, :func:`~dgpirl_ppl.mdp.soft.push`)."""
        children = (self.successors, self.probs, None, self.start)
        return type(self).tree_unflatten((self.discount, self.shared_successors), children)

    def to_dense(self) -> jax.Array:
        """The (S, A, S) dense transition tensor (for small MDPs and tests)."""
        S = self.num_states
        onehot = jax.nn.one_hot(self.successors, S, dtype=self.probs.dtype)
        return jnp.einsum("sak,sakt->sat", self.probs, onehot)

    def __repr__(self) -> str:
        return (
            f"TabularMDP(num_states={self.num_states}, num_actions={self.num_actions}, "
            f"num_successors={self.num_successors}, discount={self.discount})"
        )


#: :func:`predecessor_index` gives up (returns None) on MDPs where some state has
#: more than this many times the mean number of (pair, successor) entries leading
#: to it: its padded index would be mostly padding, and the scatter (about 3x a
#: gather's time per entry on the 128x128 grid) cheaper.
PREDECESSOR_PAD_MAX = 3.0


def predecessor_index(
    successors: np.ndarray, shared: bool, pad_max: float = PREDECESSOR_PAD_MAX
) -> np.ndarray | None:
    """Where each state's incoming (pair, successor) entries lie, for a gather.

    The planners lay transitions out action-major (:mod:`.soft`): an array of
    weights over the entries ``(k, s)`` (shared successors, flattened from
    (K, S)) or ``(a, k, s)`` (from (A, K, S)), each leading to one successor.
    ``P_pi^T y`` sums, for every state ``t``, the entries that lead to ``t``;
    a scatter-add (``segment_sum``) does it serially, which on the 128x128
    grid took two to three times the forward map's gather over the same
    entries. With this index it is ``D`` gathers:
    row ``d`` holds, for every state ``t``, the flat position of the ``d``-th
    entry leading to ``t`` in increasing position -- the order the scatter
    adds them in, so the sums agree to the bit -- or the number of entries
    (one past the end, a zero) where ``t`` has fewer than ``d + 1``.

    Args:
        successors: (S, A, K) integer array.
        shared: whether every action lists the same successors (then only
            action 0's are laid out).
        pad_max: give up where ``D`` exceeds this many times the mean.

    Returns:
        (D, S) int32, ``D`` the largest number of entries leading to one
        state; or None where ``D`` exceeds ``pad_max`` times their mean
        (e.g. an absorbing hub that every state reaches).
    """
    S = successors.shape[0]
    laid = successors[:, 0, :].T if shared else np.transpose(successors, (1, 2, 0))
    flat = np.asarray(laid, np.int64).reshape(-1)
    counts = np.bincount(flat, minlength=S)
    depth = int(counts.max())
    if depth > pad_max * max(1.0, flat.size / S):
        return None
    order = np.argsort(flat, kind="stable")  # by successor, then by position
    rank = np.arange(flat.size) - np.repeat(np.cumsum(counts) - counts, counts)
    index = np.full((depth, S), flat.size, np.int32)
    index[rank, flat[order]] = order
    return index


def _validate(successors: Any, probs: Any, discount: Any):
    """Check shapes, ranges and types; return the arrays as JAX arrays."""
    if isinstance(discount, bool) or not isinstance(discount, (int, float, np.number)):
        if is_tracer(discount) or (hasattr(discount, "shape") and np.ndim(discount) == 0):
            if is_tracer(discount):
                raise TypeError("discount must be a concrete Python float, not a traced value")
            discount = float(discount)
        else:
            raise TypeError(f"discount must be a float; got {type(discount).__name__}")
    if not np.isfinite(discount) or not 0.0 <= float(discount) < 1.0:
        raise ValueError(f"discount must lie in [0, 1); got {discount}")

    traced = is_tracer(successors) or is_tracer(probs)
    succ_np = successors if traced else np.asarray(successors)
    probs_np = probs if traced else np.asarray(probs)
    if succ_np.ndim != 3:
        raise ValueError(f"successors must have rank 3 (S, A, K); got shape {succ_np.shape}")
    if probs_np.ndim != 3:
        raise ValueError(f"probs must have rank 3 (S, A, K); got shape {probs_np.shape}")
    if succ_np.shape != probs_np.shape:
        raise ValueError(
            f"successors and probs must have the same shape (S, A, K); got "
            f"{succ_np.shape} and {probs_np.shape}"
        )
    if min(succ_np.shape) == 0:
        raise ValueError(f"successors must have S, A, K >= 1; got shape {succ_np.shape}")
    S = succ_np.shape[0]

    if not traced:
        if succ_np.dtype == bool or not (
            np.issubdtype(succ_np.dtype, np.integer) or np.issubdtype(succ_np.dtype, np.floating)
        ):
            raise TypeError(f"successors must be an integer array; got dtype {succ_np.dtype}")
        if np.issubdtype(succ_np.dtype, np.floating):
            if not np.all(np.isfinite(succ_np)):
                raise ValueError("successors contains non-finite values")
            if not np.all(succ_np == np.round(succ_np)):
                raise ValueError("successors must hold integer state indices; found non-integers")
        if succ_np.min() < 0 or succ_np.max() >= S:
            bad = succ_np[(succ_np < 0) | (succ_np >= S)].ravel()[0]
            raise ValueError(f"successors must lie in [0, {S}); found index {bad}")
        if not (
            np.issubdtype(probs_np.dtype, np.floating) or np.issubdtype(probs_np.dtype, np.integer)
        ):
            raise TypeError(f"probs must be a float array; got dtype {probs_np.dtype}")
        if not np.all(np.isfinite(probs_np)):
            raise ValueError("probs contains non-finite values")
        _check_distributions(probs_np, "probs")
        succ_np = succ_np.astype(np.int32)
        if not np.issubdtype(probs_np.dtype, np.floating):
            probs_np = probs_np.astype(np.float64)
    return jnp.asarray(succ_np, dtype=jnp.int32), jnp.asarray(probs_np)


def _validate_start(start: Any, S: int):
    """``start`` as a JAX array after checking it is an (S,) distribution; None stays None."""
    if start is None:
        return None
    if is_tracer(start):
        if start.shape != (S,):
            raise ValueError(f"start must have shape (S,) = ({S},); got {start.shape}")
        return start
    arr = np.asarray(start)
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise TypeError(f"start must be a real array of probabilities; got dtype {arr.dtype}")
    if arr.shape != (S,):
        raise ValueError(f"start must have shape (S,) = ({S},); got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("start contains non-finite values")
    if arr.min() < 0:
        raise ValueError(f"start must be non-negative; found {arr.min()}")
    if not np.issubdtype(arr.dtype, np.floating):
        arr = arr.astype(np.float64)
    # 1e-8, or the rounding of S entries where the dtype is coarser (float32: 1.2e-7 * S)
    tol = max(START_ATOL, S * float(np.finfo(arr.dtype).eps))
    total = float(np.sum(arr, dtype=np.float64))
    if abs(total - 1.0) > tol:
        raise ValueError(f"start must sum to 1 within {tol:.3g}; it sums to {total:.12g}")
    return jnp.asarray(arr)
