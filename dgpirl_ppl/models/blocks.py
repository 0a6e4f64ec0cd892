"""The pieces of a deep-GP reward model, as parts of a NumPyro program.

:func:`~dgpirl_ppl.models.dgpirl` is these two blocks and the demonstrations
site; a variant is the same blocks with other inputs, kernels or layers:

* :func:`latent_layer`: one latent layer (the paper's eq. 5), sites V, B, D;
* :func:`reward_gp`: the reward GP on the last layer, site f and the
  deterministic reward.

Each block takes any kernel object with ``kernel(x1, x2)``, ``kernel.gram(x)``,
``kernel.diag(x)`` and a scalar ``kernel.variance`` (which scales the jitter),
e.g. :class:`~dgpirl_ppl.gp.ARDSquaredExponential`. A program made of them
declares its sites in a :class:`~dgpirl_ppl.models.Structure`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from .. import gp
from ..distributions import GPConditional, InducingGaussian, MultivariateNormal, Normal
from .structure import STATE_PLATE, LatentLayer

__all__ = ["latent_layer", "reward_gp", "inducing_prior"]


def inducing_prior(L_WW: jax.Array, width: int) -> dist.Distribution:
    """p(V): ``width`` independent N(0, K_WW) rows, event shape (width, K)."""
    K = L_WW.shape[0]
    loc = jnp.zeros((width, K), L_WW.dtype)
    # The factor stays (K, K): broadcasting it to (width, K, K) would make every
    # log density a batched LAPACK call (see DESIGN-NOTES.md on jaxlib 0.10).
    return InducingGaussian(loc, L_WW).to_event(1)


def latent_layer(
    sites: LatentLayer,
    inputs: jax.Array,
    width: int,
    W: jax.Array,
    kernel: Any,
    lam: jax.Array,
    *,
    plate: str = STATE_PLATE,
    init: Any = None,
) -> jax.Array:
    """One deep-GP latent layer on ``inputs`` (S, d); returns its D (S, width).

    .. math::

        v^m \\sim N(0, K_{WW}), \\quad
        b^m | v^m \\sim N(A v^m, \\Sigma_B + \\epsilon), \\quad
        d^m | b^m \\sim N(b^m, \\lambda^{-1} I)

    with ``A = K_hW K_WW^-1`` and the FITC diagonal ``Sigma_B``, sites
    ``sites.inducing`` (width, K), and ``sites.conditional`` and
    ``sites.latent`` (S, width) inside the plate ``plate``.

    Args:
        sites: the layer's site names.
        inputs: (S, d) the layer's inputs (X, or the previous layer's D).
        width: m, the number of latent dimensions.
        W: (K, d) inducing inputs.
        kernel: the layer's covariance (see the module docstring).
        lam: scalar precision of D given B.
        plate: the plate over states.
        init: (width, K) where the paper's variational family starts its
            inducing means ṽ, or a function of no arguments returning them
            (called once, when the guide's parameter is created); recorded as
            the V site's ``infer["init"]``. Default: a draw from p(V).

    B's law is a :class:`~dgpirl_ppl.distributions.GPConditional`, which keeps
    ``A``: :class:`~dgpirl_ppl.inference.PaperGuide` reads the layer off
    these three sites, so a layer with any kernel keeps the paper's family.
    """
    mom = gp.layer_moments(inputs, W, kernel)
    infer = {} if init is None else {"init": init}
    V = numpyro.sample(sites.inducing, inducing_prior(mom.L_WW, width), infer=infer)
    with numpyro.plate(plate, inputs.shape[0], dim=-1):
        scale = gp.fitc_scale(mom.sigma_b, kernel.variance)
        B = numpyro.sample(sites.conditional, GPConditional.project(mom.A, V, scale).to_event(1))
        return numpyro.sample(sites.latent, Normal(B, jax.lax.rsqrt(lam)).to_event(1))


def reward_gp(
    inputs: jax.Array, Z: jax.Array, kernel: Any, *, site: str = "f", reward: str = "reward"
) -> jax.Array:
    """The reward GP on ``inputs`` (S, d): ``f ~ N(0, K_ZZ)``, ``r = K_hZ K_ZZ^-1 f`` (S,).

    Args:
        inputs: (S, d) the reward GP's inputs (the last latent layer's D).
        Z: (K_r, d) inducing inputs.
        kernel: the reward GP's covariance.
        site: the name of the inducing outputs' site.
        reward: the name of the deterministic reward site.
    """
    L_ZZ, K_hZ = gp.dtc_factors(inputs, Z, kernel)
    f = numpyro.sample(
        site, MultivariateNormal(jnp.zeros(Z.shape[0], inputs.dtype), scale_tril=L_ZZ)
    )
    return numpyro.deterministic(reward, gp.dtc_mean(K_hZ, L_ZZ, f))
