"""Which points are a GP's inducing points, and their inputs.

:func:`inducing_states` chooses them as :func:`~dgpirl_ppl.models.dgpirl`
does (every demonstrated state, topped up at random), lazily
(:class:`InducingStates`), so that a program asks only when its parameters are
created. :func:`inert_points` pads an inducing set to a common size with
points no state's kernel reaches, so that problems whose demonstrations visit
different numbers of states share one compiled program.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from ..distributions import InducingGaussian
from .common import concrete
from .setup import (
    check_num_inducing,
    choose_inducing,
    default_num_inducing,
    num_points,
    points_name,
)

__all__ = ["InducingStates", "inducing_prior", "inducing_states", "inert_points"]


class InducingStates:
    """(K,) inducing state indices, chosen when first asked for (:func:`inducing_states`).

    For (S, A, F) state-action features: indices ``s * A + a`` into the S * A
    flattened state-action pairs.

    Choosing them needs concrete features and demonstrations; a program asks
    only when its parameters are created (the inducing inputs are then fixed
    or fitted parameters), so the same program runs inside ``jit`` and on a
    transfer world, where nothing is chosen again. ``np.asarray(states)``,
    ``len(states)`` and ``states()`` give the indices.

    Args:
        features: (S, F) or (S, A, F) features (concrete, to choose from).
        demos: the demonstrations, whose states (pairs) are always inducing.
        num: K, the size of the set (None: ``min(64, S)``, or ``min(64 * A, S * A)``).
        seed: the seed of the random top-up.
        inducing: (K,) explicit indices instead (then nothing is chosen).
    """

    def __init__(self, features: Any, demos: Any, num: int | None, seed: int, inducing: Any):
        self._features = concrete(features)
        self._demos, self._num, self._seed, self._inducing = demos, num, int(seed), inducing
        self._indices: np.ndarray | None = None
        if inducing is not None and self._features is not None:
            X = self._features
            check_num_inducing(None, inducing, num_points(X), points_name(X))

    def __call__(self) -> np.ndarray:
        """The (K,) int indices, chosen on the first call and kept."""
        if self._indices is None:
            if self._features is None:
                raise ValueError(
                    "inducing_states: choosing inducing states needs concrete features; pass "
                    "the fitted parameters (the inducing inputs) when features are traced"
                )
            X = self._features
            num = check_num_inducing(
                self._num, self._inducing, num_points(X), points_name(X), default_num_inducing(X)
            )
            self._indices = choose_inducing(X, self._demos, num, self._inducing, self._seed)
        return self._indices

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self(), dtype=dtype)

    def __len__(self) -> int:
        return len(self())

    def __repr__(self) -> str:
        chosen = "not chosen yet" if self._indices is None else f"{len(self._indices)} states"
        return f"InducingStates({chosen})"


def inducing_states(
    features: Any, demos: Any = None, num: int | None = None, *, seed: int = 0, inducing: Any = None
) -> InducingStates:
    """The states whose inputs become a GP's inducing inputs, as ``dgpirl`` chooses them.

    Every demonstrated state, topped up at random to ``num`` (the toolkit's
    "examplesplus"; when more states are demonstrated, all are kept, so K may
    exceed ``num``). Chosen lazily (see :class:`InducingStates`).

    For (S, A, F) state-action features the points are the S * A state-action
    pairs: every demonstrated pair, topped up at random with other pairs, as
    indices ``s * A + a`` into the flattened (S * A, F) features (what the
    blocks flatten state-action inputs to).

    Args:
        features: (S, F) state features or (S, A, F) state-action features.
        demos: the demonstrations (:class:`~dgpirl_ppl.mdp.Demonstrations`, an
            (N, T, 2) array) or ``None``.
        num: K, default ``min(64, S)`` (``min(64 * A, S * A)`` for state-action
            features).
        seed: seed of the random top-up.
        inducing: (K,) explicit state indices instead (pair indices ``s * A +
            a`` for state-action features; checked, returned as given).

    Returns:
        :class:`InducingStates`, (K,) indices when asked for.
    """
    if num is not None and (isinstance(num, bool) or int(num) != num or num < 1):
        raise ValueError(f"num must be a positive integer or None; got {num!r}")
    if demos is not None and not hasattr(demos, "states"):
        arr = np.asarray(demos)
        if arr.ndim == 3 and arr.shape[-1] == 2:
            from ..mdp import Demonstrations

            demos = Demonstrations.from_array(arr)
    return InducingStates(features, demos, num, seed, inducing)


def _indices(inducing: Any) -> np.ndarray:
    idx = inducing() if callable(inducing) else inducing
    idx = np.asarray(idx)
    if idx.ndim != 1 or idx.size < 1 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError("inducing must be a non-empty 1-d array of state indices")
    return idx.astype(np.int64)


def inert_points(inputs: np.ndarray, num: int) -> np.ndarray:
    """(num, d) inducing inputs that no state's kernel reaches.

    Point j sits ``1000 (j + 1)`` input ranges beyond the inputs' maximum in
    every dimension: with the data-driven inverse squared lengthscales
    (10 / range^2) its covariance with every state and with every other point
    underflows to exactly 0, so its column of A = K_XW K_WW^-1 is 0, its
    inducing output stays at 0 (no gradient reaches it) and the reward and
    every other parameter are those of the unpadded model. What changes is
    the bound, by a constant: the padded f's prior normaliser. Exact for fixed
    kernel hyperparameters (the default); a learned reward-kernel variance
    would feel that normaliser.
    """
    span = np.maximum(np.ptp(inputs, axis=0), 1.0)
    steps = 1000.0 * np.arange(1, num + 1)[:, None]
    return inputs.max(0)[None, :] + steps * span[None, :]


def _padding(idx: np.ndarray, inducing_size: int | None) -> int:
    if inducing_size is None:
        return 0
    if inducing_size < len(idx):
        raise ValueError(
            f"inducing_size={inducing_size} is below the {len(idx)} inducing states chosen "
            "(every demonstrated state is kept); pad to at least that many"
        )
    return int(inducing_size) - len(idx)


def _rows(inputs: Any, inducing: Any, inducing_size: int | None, dtype: Any) -> jax.Array:
    """(K + pad, d) the inputs at the inducing states, then the inert points."""
    idx = _indices(inducing)
    pad = _padding(idx, inducing_size)
    x = concrete(inputs)
    if x is None:  # traced inputs (a trace for shapes only): the same rows, in jnp
        x = jnp.asarray(inputs)
        if pad:
            raise ValueError("inducing_size: padding needs concrete inputs")
        return x[jnp.asarray(idx)].astype(dtype)
    return jnp.asarray(np.concatenate([x[idx], inert_points(x, pad)]), dtype)


def inducing_prior(L_WW: jax.Array, width: int) -> dist.Distribution:
    """p(V): ``width`` independent N(0, K_WW) rows, event shape (width, K).

    Args:
        L_WW: (K, K) lower Cholesky factor of ``K_WW``.
        width: m, the number of rows (latent dimensions).

    Returns:
        An :class:`~dgpirl_ppl.distributions.InducingGaussian` with event
        shape (width, K).
    """
    K = L_WW.shape[0]
    loc = jnp.zeros((width, K), L_WW.dtype)
    # The factor stays (K, K): broadcasting it to (width, K, K) would make every
    # log density a batched LAPACK call (see DESIGN-NOTES.md on jaxlib 0.10).
    return InducingGaussian(loc, L_WW).to_event(1)
