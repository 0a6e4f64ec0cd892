"""MaxEnt IRL (Ziebart et al. 2008) as a NumPyro program: a linear reward."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from .common import (
    check_demos,
    check_features,
    check_planner_tol,
    check_rationality,
    observe_demonstrations,
    rationality_value,
)
from .structure import Structure

__all__ = ["maxent"]

_PRIORS = ("normal", "laplace", "horseshoe")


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
    rationality: Any = 1.0,
) -> None:
    """Linear-reward MaxEnt IRL: ``r = X w (+ b)``, a Normal, Laplace or horseshoe prior on ``w``.

    Sites, by ``prior``:

    * ``"normal"`` (default) / ``"laplace"``: ``"w"`` (F,), each
      ``w_f ~ Normal(0, s)`` / ``Laplace(0, s)``;
    * ``"horseshoe"`` (Carvalho, Polson & Scott 2010; shrinks most weights to
      ~0 and leaves a few large), non-centred so that NUTS mixes: the global
      scale ``"w_tau"`` () ``~ HalfCauchy(s)``, the local scales
      ``"w_lambda"`` (F,) ``~ HalfCauchy(1)``, the standardised weights
      ``"w_z"`` (F,) ``~ Normal(0, 1)``, and ``"w"`` (F,) the deterministic
      ``w_z * w_lambda * w_tau`` (so ``w_f | tau, lambda_f ~ Normal(0, tau
      lambda_f)``). These latent sites are global (none per state), so a fit
      transfers to new features as the other priors' does;

    then ``"b"`` () when ``bias`` (``Normal(0, s)`` under the normal and the
    horseshoe prior, ``Laplace(0, s)`` under the Laplace prior), ``"reward"``
    (S,) (deterministic; (S, A) for state-action features), ``"rationality"`` () when ``rationality="learned"``
    (after the reward), and ``"demos"`` (N, T, 2) in the plate
    ``"demonstrations"``. A constant reward offset does not change a soft
    policy, so ``b`` is informed by its prior only; it is off by default.

    State-action features (S, A, F) give the state-action reward ``r(s, a) =
    x(s, a) . w (+ b)`` (S, A): needed where the expert prefers one of two
    actions with the same next-state distribution, which no state reward
    can express.

    Args:
        features: (S, F) state features X, or (S, A, F) state-action features.
        mdp: the :class:`~dgpirl_ppl.mdp.TabularMDP`, or ``None`` for the
            reward alone (no demonstrations site; how a reward is predicted
            on new states).
        demos: demonstrations to condition on, or ``None`` to simulate.
        prior: ``"normal"``, ``"laplace"`` (sparsity) or ``"horseshoe"``
            (stronger sparsity, see above) prior on ``w``.
        prior_scale: s, the prior's scale (the horseshoe's global scale's:
            ``w_tau ~ HalfCauchy(s)``).
        bias: include the offset ``b``.
        num_demos: N, the number of trajectories when simulating (default 16).
        length: T, the steps per trajectory when simulating (default 8).
        planner_tol: tolerance of the soft value iteration in the likelihood
            (default: the planner's, 1e-8 in float64, 1e-5 in float32).
        rationality: the expert's inverse temperature beta (the likelihood
            is that of ``beta * reward``'s soft policy): a positive number
            (default 1, the plain MaxEnt likelihood), or ``"learned"``: the
            site ``"rationality"`` ~ LogNormal(0, 1), sampled after the reward.
    """
    X = check_features(features, mdp)
    demos = check_demos(demos, mdp)
    if prior not in _PRIORS:
        raise ValueError(f"prior must be one of {_PRIORS}; got {prior!r}")
    if not prior_scale > 0:
        raise ValueError(f"prior_scale must be positive; got {prior_scale}")
    planner_tol = check_planner_tol(planner_tol)
    rationality = check_rationality(rationality)
    zero = jnp.zeros((), X.dtype)
    if prior == "horseshoe":
        w = _horseshoe_weights(X.shape[-1], prior_scale, X.dtype)
        bias_prior = dist.Normal
    else:
        bias_prior = dist.Normal if prior == "normal" else dist.Laplace
        w = numpyro.sample("w", bias_prior(zero, prior_scale).expand([X.shape[-1]]).to_event(1))
    r = X @ w
    if bias:
        r = r + numpyro.sample("b", bias_prior(zero, prior_scale))
    numpyro.deterministic("reward", r)
    beta = rationality_value(rationality)
    observe_demonstrations(
        r, mdp, demos, rationality=beta, num_demos=num_demos, length=length, tol=planner_tol
    )


def _horseshoe_weights(num_features: int, prior_scale: float, dtype: Any) -> Any:
    """The non-centred horseshoe's sites ``w_tau``, ``w_lambda``, ``w_z``; returns ``w`` (F,)."""
    tau = numpyro.sample("w_tau", dist.HalfCauchy(jnp.asarray(prior_scale, dtype)))
    lam = numpyro.sample("w_lambda", dist.HalfCauchy(jnp.ones(num_features, dtype)).to_event(1))
    z = numpyro.sample("w_z", dist.Normal(jnp.zeros(num_features, dtype), 1.0).to_event(1))
    return numpyro.deterministic("w", z * lam * tau)


# With mdp=None the program is the reward alone (predict_reward uses this).
maxent.structure = Structure(predicts_without_mdp=True)
