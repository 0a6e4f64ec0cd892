"""MaxEnt IRL (Ziebart et al. 2008) as a NumPyro program: a linear reward."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from .common import check_demos, check_features, check_planner_tol, observe_demonstrations
from .structure import Structure

__all__ = ["maxent"]

_PRIORS = ("normal", "laplace")


def maxent(
    features: Any,
    mdp: Any,
    demos: Any = None,
    *,
    prior: str = "normal",
    prior_scale: float = 1.0,
    bias: bool = False,
    num_demos: int | None = None,
    length: int | None = None,
    planner_tol: float | None = None,
) -> None:
    """Linear-reward MaxEnt IRL: ``r = X w (+ b)``, ``w_f ~ Normal(0, s)`` or ``Laplace(0, s)``.

    Sites: ``"w"`` (F,), ``"b"`` () when ``bias``, ``"reward"`` (S,)
    (deterministic), ``"demos"`` (N, T, 2) in the plate ``"demonstrations"``.
    A constant reward offset does not change a soft policy, so ``b`` is
    informed by its prior only; it is off by default.

    Args:
        features: (S, F) state features X.
        mdp: the :class:`~dgpirl_ppl.mdp.TabularMDP`, or ``None`` for the
            reward alone (no demonstrations site; how a reward is predicted
            on new states).
        demos: demonstrations to condition on, or ``None`` to simulate.
        prior: ``"normal"`` or ``"laplace"`` (sparsity) prior on ``w``.
        prior_scale: s, the prior's scale.
        bias: include the offset ``b``.
        num_demos, length: trajectory count and length when simulating.
        planner_tol: tolerance of the soft value iteration in the likelihood
            (default: the planner's, 1e-8 in float64, 1e-5 in float32).
    """
    X = check_features(features, mdp)
    demos = check_demos(demos, mdp)
    if prior not in _PRIORS:
        raise ValueError(f"prior must be one of {_PRIORS}; got {prior!r}")
    if not prior_scale > 0:
        raise ValueError(f"prior_scale must be positive; got {prior_scale}")
    planner_tol = check_planner_tol(planner_tol)
    base = dist.Normal if prior == "normal" else dist.Laplace
    zero = jnp.zeros((), X.dtype)
    w = numpyro.sample("w", base(zero, prior_scale).expand([X.shape[1]]).to_event(1))
    r = X @ w
    if bias:
        r = r + numpyro.sample("b", base(zero, prior_scale))
    numpyro.deterministic("reward", r)
    observe_demonstrations(mdp, r, demos, num_demos, length, tol=planner_tol)


# With mdp=None the program is the reward alone (predict_reward uses this).
maxent.structure = Structure(predicts_without_mdp=True)
