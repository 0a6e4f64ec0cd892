"""GPIRL (Levine, Popovic & Koltun 2011) as a NumPyro program.

Inducing rewards ``u ~ N(0, K_uu)`` at inducing states X_u, reward
``r = K_Xu K_uu^-1 u`` (the deterministic training conditional), MaxEnt-IRL
likelihood. With ``AutoDelta`` this is the GPIRL method (MAP over u and, when
learned, the kernel hyperparameters).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from .. import gp
from ._common import check_demos, check_features, concrete, frozen_param, observe_demonstrations
from .setup import check_num_inducing, choose_inducing

__all__ = ["gpirl"]


def gpirl(
    features: Any,
    mdp: Any,
    demos: Any = None,
    *,
    num_inducing: int | None = None,
    inducing: Any = None,
    learn_kernel: bool = True,
    sparsity_prior: bool = True,
    noise: bool = True,
    seed: int = 0,
    num_demos: int | None = None,
    length: int | None = None,
) -> None:
    """GPIRL reward model.

    Sites: ``"u"`` (K,) inducing rewards; when ``learn_kernel``, the kernel's
    ``"kernel_variance"`` () and ``"kernel_inv_lengthscales"`` (F,) with
    log-normal priors centred on the data-driven defaults (scale 1 in log
    space) -- plus, with ``sparsity_prior``, GPIRL's log-sparsity term
    ``-sum_d log(1 + Lambda_d)`` on the inverse lengthscales; ``"reward"`` (S,)
    and ``"demos"``. Parameters: ``"Xu"`` (K, F), the inducing inputs (fixed,
    a subset of the training features), and the defaults.

    Args:
        features: (S, F) state features.
        mdp: the MDP.
        demos: demonstrations, or ``None`` to simulate.
        num_inducing: K, the number of inducing states: the demonstrated
            states topped up at random (the toolkit's "examplesplus"; all
            demonstrated states are kept, so K may exceed it). Default
            ``min(64, S)``.
        inducing: (K,) explicit inducing state indices instead.
        learn_kernel: treat the kernel hyperparameters as latent (with priors);
            otherwise they stay at the data-driven defaults.
        sparsity_prior: add GPIRL's log-sparsity prior on the inverse lengthscales.
        noise: use the toolkit's uniform-noise kernel variant.
        seed: seed of the random inducing-state top-up.
        num_demos, length: trajectory count and length when simulating.
    """
    X = check_features(features, mdp)
    X_np = concrete(features)
    demos = check_demos(demos, mdp)
    num_inducing = check_num_inducing(num_inducing, inducing, X.shape[0])

    def init_np():
        if X_np is None:
            raise ValueError("gpirl's parameters are initialised from concrete features")
        return X_np

    def init_inputs(_key):
        idx = choose_inducing(init_np(), demos, num_inducing, inducing, seed)
        return jnp.asarray(init_np()[idx], X.dtype)

    def default(field):
        return lambda _key: getattr(
            gp.default_hyperparameters(jnp.asarray(init_np(), X.dtype)), field
        )

    Xu = frozen_param("Xu", init_inputs)
    var0 = frozen_param("kernel_variance_default", default("variance"))
    ils0 = frozen_param("kernel_inv_lengthscales_default", default("inv_lengthscales"))
    noise_var = frozen_param("kernel_noise_default", default("noise_var")) if noise else 0.0
    if learn_kernel:
        variance = numpyro.sample("kernel_variance", dist.LogNormal(jnp.log(var0), 1.0))
        ils = numpyro.sample(
            "kernel_inv_lengthscales",
            dist.LogNormal(jnp.log(jnp.maximum(ils0, 1e-12)), 1.0).to_event(1),
        )
        if sparsity_prior:
            numpyro.factor("kernel_sparsity", -jnp.sum(jnp.log1p(ils)))
    else:
        variance, ils = var0, ils0
    K_uu = gp.add_jitter(gp.ard_se_gram(Xu, variance, ils, noise_var=noise_var), variance)
    L_uu = gp.cholesky(K_uu)
    u = numpyro.sample(
        "u", dist.MultivariateNormal(jnp.zeros(Xu.shape[0], X.dtype), scale_tril=L_uu)
    )
    K_Xu = gp.ard_se(X, Xu, variance, ils, noise_var=noise_var)
    r = gp.dtc_mean(K_Xu, L_uu, u)
    numpyro.deterministic("reward", r)
    observe_demonstrations(mdp, r, demos, num_demos, length)
