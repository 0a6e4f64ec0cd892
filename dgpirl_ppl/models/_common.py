"""Pieces shared by the reward models: argument checks and the demonstrations site."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro

from ..likelihood import MaxEntIRL, as_demonstrations
from ..mdp import Demonstrations, TabularMDP

__all__ = ["concrete", "check_features", "check_demos", "observe_demonstrations", "frozen_param"]

#: Defaults used when a model simulates demonstrations (``demos=None``).
DEFAULT_NUM_DEMOS = 16
DEFAULT_LENGTH = 8


def concrete(x: Any) -> np.ndarray | None:
    """``x`` as a float64 numpy array, or ``None`` when it is traced.

    Data-driven initial values are computed in numpy from these; inside a
    trace ``jnp.asarray`` of a numpy array is itself traced, so keep the
    caller's concrete array.
    """
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x, dtype=np.float64)


def check_features(features: Any, mdp: Any) -> jax.Array:
    """Validate (S, F) features against the MDP (``None``: any row count); return a float array."""
    if mdp is not None and not isinstance(mdp, TabularMDP):
        raise TypeError(f"mdp must be a TabularMDP or None; got {type(mdp).__name__}")
    X_np = concrete(features)
    if X_np is not None and not np.all(np.isfinite(X_np)):
        raise ValueError("features contains non-finite values")
    X = jnp.asarray(features)
    if X.ndim != 2:
        raise ValueError(f"features must have shape (S, F); got {X.shape}")
    if mdp is not None and X.shape[0] != mdp.num_states:
        raise ValueError(f"features has {X.shape[0]} rows but the MDP has {mdp.num_states} states")
    if X.shape[1] < 1:
        raise ValueError("features must have at least one column")
    if not jnp.issubdtype(X.dtype, jnp.floating):
        X = X.astype(jnp.result_type(float))
    return X


def check_demos(demos: Any, mdp: TabularMDP | None) -> Demonstrations | None:
    """``None`` (simulate, or no site without an MDP) or validated :class:`Demonstrations`."""
    if demos is None:
        return None
    if mdp is None:
        raise ValueError(
            "demos: observing demonstrations needs their mdp (mdp=None only computes the reward)"
        )
    demos = as_demonstrations(demos, mdp, "demos")
    if not isinstance(demos.lengths, jax.core.Tracer) and int(np.asarray(demos.lengths).sum()) == 0:
        raise ValueError(
            f"demos hold no valid steps ({demos.num} demonstrations of length {demos.length}); "
            "pass demos=None to simulate them"
        )
    return demos


def observe_demonstrations(
    mdp: TabularMDP | None,
    reward: jax.Array,
    demos: Demonstrations | None,
    num_demos: int | None = None,
    length: int | None = None,
    **likelihood_options: Any,
) -> None:
    """The ``demos`` site: one :class:`MaxEntIRL` trajectory per demonstration.

    Observed when ``demos`` is given (the plate ``"demonstrations"`` makes
    per-demonstration log-likelihoods available); simulated otherwise, with
    ``num_demos`` trajectories of ``length`` steps. Without an MDP
    (``mdp=None``, demos ``None``) there is no site: the program is the
    reward's prior alone, which is all that predicting a reward on new
    states needs.
    """
    if mdp is None:
        if demos is not None:
            raise ValueError("demos: observing demonstrations needs their mdp")
        return
    if demos is not None:
        pairs = demos.as_array()
        num, steps = int(pairs.shape[0]), int(pairs.shape[1])
    else:
        pairs = None
        num = DEFAULT_NUM_DEMOS if num_demos is None else int(num_demos)
        steps = DEFAULT_LENGTH if length is None else int(length)
    with numpyro.plate("demonstrations", num):
        numpyro.sample(
            "demos", MaxEntIRL(mdp, reward, length=steps, **likelihood_options), obs=pairs
        )


def frozen_param(name: str, init: Any, **kwargs: Any) -> jax.Array:
    """A parameter that is stored (so a fit keeps it) but never trained.

    Used for data-driven quantities fixed at initialisation -- the inducing
    inputs W, fixed kernel hyperparameters and lambda -- so that a fitted model
    applied to a new world's features reuses the training values instead of
    recomputing them from the new features. ``init`` may be a callable taking
    a PRNG key (evaluated only when the parameter is first created).
    The site is marked ``frozen=True``, which
    :func:`~dgpirl_ppl.inference.fit` reads to keep it out of the optimiser
    state (so that no weight decay or momentum moves it).
    """
    return jax.lax.stop_gradient(numpyro.param(name, init, frozen=True, **kwargs))


def as_numpy(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)
