"""Eager, data-driven initialisation shared by the GP reward models and their guides.

Everything here runs in numpy on concrete arrays, once, when a parameter is
first created (as the lazy ``init`` of :func:`numpyro.param`); fitted values
are then substituted and none of it runs again, under ``jit`` or on transfer.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import gp
from ..gp.inducing import select_inducing_pairs

__all__ = [
    "check_num_inducing",
    "default_num_inducing",
    "choose_inducing",
    "latent_init",
    "check_layers",
    "num_points",
    "points_name",
]


#: Inducing states when ``num_inducing`` is not given (capped at the state count).
DEFAULT_NUM_INDUCING = 64


def default_num_inducing(features: Any) -> int:
    """DGP-IRL's inducing points on ``features`` when ``num_inducing`` is not given:
    ``min(64, S)`` for (S, F) state features (the toolkit's default), ``min(64 * A,
    S * A)`` pairs for (S, A, F) state-action features -- 64 states' pairs (with 64
    pairs, 16 states' worth, DGP-IRL's reward on CliffWalkingSlippery's pairs scored
    116.7 against the zero reward's 150.7, with every pair 0.0; DESIGN-NOTES.md,
    "State-action features: 64 states' pairs inducing"). GPIRL keeps the toolkit's
    ``min(64, S * A)``: at 192 pairs its ten L-BFGS starts took 4x as long there
    for the same EVD (0.0)."""
    shape = np.shape(features)
    per_state = shape[1] if len(shape) == 3 else 1
    return min(DEFAULT_NUM_INDUCING * per_state, num_points(features))


def check_num_inducing(
    num_inducing: Any, inducing: Any, num_states: int, points: str = "states", default=None
) -> int:
    """The inducing-point count to use; ``ValueError`` for a bad request (before any compilation).

    ``None`` means ``default`` (:func:`default_num_inducing`; when not given
    ``min(64, S)``, the toolkit's default). ``num_states`` is the number of
    points the GP lives on: S, or S * A state-action pairs
    (``points="state-action pairs"``, named in the messages).
    """
    what = "state" if points == "states" else "state-action pair"
    if inducing is not None:
        idx = np.asarray(inducing)
        if idx.ndim != 1 or idx.size < 1 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"inducing must be a non-empty 1-d array of {what} indices")
        if idx.min() < 0 or idx.max() >= num_states:
            raise ValueError(f"inducing must index {points} in [0, {num_states})")
        if len(np.unique(idx)) != idx.size:
            raise ValueError(f"inducing must not repeat a {what}")
        return int(idx.size)
    if num_inducing is None:
        return min(DEFAULT_NUM_INDUCING, num_states) if default is None else int(default)
    if isinstance(num_inducing, bool) or int(num_inducing) != num_inducing or num_inducing < 1:
        raise ValueError(f"num_inducing must be a positive integer; got {num_inducing}")
    if num_inducing > num_states:
        raise ValueError(
            f"num_inducing={num_inducing} is more inducing points than the {num_states} {points}"
        )
    return int(num_inducing)


def points_name(features: Any) -> str:
    """What the rows of ``features`` are: ``"states"`` ((S, F)) or ``"state-action pairs"``."""
    return "state-action pairs" if np.ndim(features) == 3 else "states"


def num_points(features: Any) -> int:
    """The points a GP on ``features`` lives on: S for (S, F), S * A for (S, A, F)."""
    shape = np.shape(features)
    return int(np.prod(shape[:-1]))


def choose_inducing(X: Any, demos: Any, num_inducing: int, inducing: Any, seed: int) -> np.ndarray:
    """(K,) inducing point indices: explicit, or the toolkit's "examplesplus".

    For (S, F) features, state indices: the demonstrated states topped up at
    random. For (S, A, F) state-action features, indices ``s * A + a`` into
    the S * A flattened pairs: the demonstrated pairs topped up at random
    (:func:`~dgpirl_ppl.gp.inducing.select_inducing_pairs`).
    """
    if inducing is not None:
        return np.asarray(inducing, np.int64)
    X = np.asarray(X)
    if X.ndim == 3:
        return select_inducing_pairs(seed, X, demos, int(num_inducing), "examplesplus")
    return gp.select_inducing(seed, X, demos, int(num_inducing), "examplesplus")


def check_layers(layers: Any) -> tuple[int, ...]:
    """Validate ``layers`` (latent widths m1, m2, ...)."""
    if isinstance(layers, (int, np.integer)) and not isinstance(layers, bool):
        layers = (int(layers),)
    try:
        layers = tuple(layers)
    except TypeError:
        raise ValueError(
            f"layers must be a sequence of positive integers; got {layers!r}"
        ) from None
    if len(layers) == 0:
        raise ValueError("layers must name at least one latent layer, e.g. layers=(4,)")
    for m in layers:
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise ValueError(f"layers must be positive integers; got {layers!r}")
    return tuple(int(m) for m in layers)


def latent_init(h: Any, width: int, seed: int) -> np.ndarray:
    """(S, width) initial latent coordinates: PCA of the standardised inputs.

    The authors initialise D by PPCA of X; with fewer input dimensions than
    ``width`` (object world: 4 features, m1 = 6) the extra columns are small
    random values (standard deviation 0.1 of the leading component's), so
    every width runs; so are the columns beyond the inputs' rank (all of
    them for constant inputs).
    """
    h = np.asarray(h, np.float64)
    sd = h.std(0)
    # Columns constant up to rounding carry no information (an empty object world).
    keep = sd > 1e-10 * max(1.0, float(np.abs(h).max(initial=0.0)))
    z = np.where(keep, (h - h.mean(0)) / np.where(keep, sd, 1.0), 0.0)
    _, s, vt = np.linalg.svd(z, full_matrices=False)
    rank = int(np.sum(s > 1e-8 * max(float(s.max(initial=0.0)), 1e-300)))
    k = min(width, rank)
    scores = z @ vt[:k].T
    if k < width:
        rng = np.random.default_rng(seed)
        scale = 0.1 * scores[:, 0].std() if k > 0 else 1.0
        scores = np.concatenate([scores, scale * rng.standard_normal((h.shape[0], width - k))], 1)
    return scores
