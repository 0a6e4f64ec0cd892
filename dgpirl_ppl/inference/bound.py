"""The paper's lower bound as a deterministic SVI loss.

For the DGP-IRL model and :class:`~dgpirl_ppl.inference.PaperGuide` (paper eq. 9):

.. math::

    L = L_M + L_G - L_{KL} + L_B - \\frac{n m_1}{2} \\log(2\\pi/\\lambda),

    L_M = \\log p(M | r = K_{\\tilde D Z} K_{ZZ}^{-1} \\tilde f), \\quad
    L_G = \\log N(\\tilde f | 0, K_{ZZ}), \\quad
    L_{KL} = \\sum_m KL(N(\\tilde v^m, G_m) \\| N(0, K_{WW})),

    L_B = -\\frac{\\lambda}{2} \\sum_m tr(\\Sigma_B + \\epsilon I + A G_m A^T).

(:math:`\\epsilon` = ``gp.jitter(variance)`` is the jitter the model adds to
B's conditional variance, ``fitc_scale``: the paper's L_B has none. It lowers
the bound by :math:`\\lambda n m_1 \\epsilon / 2` -- 0.0024 for a 6x6
objectworld with the default lambda -- and keeps it the exact expectation of
the Monte-Carlo ELBO.)

It is computed through the model and the guide, site by site, rather than
re-implemented beside them: the guide is run once to read its point values
and moments, the model is run conditioned on those values, and then

* an observed site (the demonstrations) adds its log-likelihood (L_M);
* a latent site the guide marks ``kl`` (q(V)) subtracts the analytic KL;
* a latent site the guide marks with a ``mean`` and ``var`` (q(B) = p(B|V, X))
  adds nothing -- q and p cancel exactly;
* a point-mass site adds the model's log density at the point (L_G for f);
  if the model marks it as a Gaussian ``noisy_copy_of`` a site with q-variance
  ``var`` (D = B + noise), the expectation over that site adds
  ``-sum(var) / (2 sigma^2)`` (L_B; the constant is the log density at the mean).
  ``var`` must be the whole variance of that site under q,
  ``E_q[Var(B | V)] + Var_q[E(B | V)]`` = ``Sigma_B + eps + diag(A G A^T)``:
  the first term is q(B | V)'s own variance, jitter included.

A guide site that the model lacks is an error naming it (as NumPyro's
ELBOs check the model against the guide), and so is a q(B) whose shape is
not the model's B.

Every term is exact, so the loss is deterministic and equals the Monte-Carlo
ELBO (``Trace_ELBO``) in expectation. Deeper stacks add one KL, one L_B and one
constant per layer.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from numpyro.distributions import kl_divergence
from numpyro.handlers import condition, seed, substitute, trace
from numpyro.infer.elbo import ELBO

from dgpirl_ppl import gp

__all__ = ["PaperBound", "bound_terms", "point_value"]


def point_value(site) -> jax.Array:
    """A guide site's point value: its mean (q(V)), its marked mean (q(B)) or its value (deltas)."""
    meta = site["infer"].get("paper_bound", {})
    if meta.get("kl"):
        return site["fn"].mean
    if "mean" in meta:
        return meta["mean"]
    return site["value"]


def _site_log_prob(site) -> jax.Array:
    lp = site["fn"].log_prob(site["value"])
    if site.get("scale") is not None:
        lp = site["scale"] * lp
    return jnp.sum(lp)


def bound_terms(
    rng_key: jax.Array, param_map: dict, model: Any, guide: Any, *args: Any, **kwargs: Any
) -> dict[str, jax.Array]:
    """The bound's contributions by site (positive = adds to the bound).

    Returns:
        dict site name -> () array; their sum is the bound. For the two-layer
        model: ``"demos"`` = L_M, ``"f"`` = L_G, ``"V"`` = -L_KL, ``"D"`` =
        L_B - (n m1 / 2) log(2 pi / lambda), ``"B"`` = 0.
    """
    key_g, key_m = jax.random.split(rng_key)
    guide_tr = trace(seed(substitute(guide, data=param_map), key_g)).get_trace(*args, **kwargs)
    values, meta = {}, {}
    for name, site in guide_tr.items():
        if site["type"] != "sample" or site["is_observed"]:
            continue
        meta[name] = site["infer"].get("paper_bound", {})
        values[name] = point_value(site)
    model_tr = trace(
        seed(substitute(condition(model, data=values), data=param_map), key_m)
    ).get_trace(*args, **kwargs)
    extra = sorted(set(values) - {n for n, s in model_tr.items() if s["type"] == "sample"})
    if extra:
        raise ValueError(
            f"PaperBound: the guide's site {extra[0]!r} is not a sample site of the model "
            f"(guide sites the model lacks: {extra})"
        )
    terms = {}
    for name, site in model_tr.items():
        if site["type"] != "sample":
            continue
        if name not in values:
            if site["is_observed"]:
                terms[name] = _site_log_prob(site)
                continue
            raise ValueError(f"PaperBound: the guide has no site {name!r} of the model")
        m = meta[name]
        if m.get("kl"):
            terms[name] = -_kl(guide_tr[name]["fn"], site["fn"])
        elif "var" in m:
            if jnp.shape(m["mean"]) != jnp.shape(site["value"]):
                raise ValueError(
                    f"PaperBound: the guide's q({name}) has shape {jnp.shape(m['mean'])} but the "
                    f"model's site {name!r} has shape {jnp.shape(site['value'])}"
                )
            terms[name] = jnp.zeros(())  # q(B) = p(B | V, X): the terms cancel
        else:
            lp = _site_log_prob(site)
            copy_of = site["infer"].get("paper_bound", {}).get("noisy_copy_of")
            if copy_of is not None:
                var = meta[copy_of]["var"]  # Var_q[B], jitter included
                noise_var = jnp.broadcast_to(_base(site["fn"]).scale ** 2, var.shape)
                lp = lp - 0.5 * jnp.sum(var / noise_var)
            terms[name] = lp
    return terms


def _kl(q, p) -> jax.Array:
    """Summed KL(q || p); Gaussians in closed form with triangular solves.

    (NumPyro's registered MVN-MVN KL forms batched inverses and is ~1000x
    slower here.) When the prior's factor is shared by the batch (as p(V)'s
    is), the whole batch takes one triangular solve and no batched LAPACK call
    is made (see DESIGN-NOTES.md on jaxlib 0.10).
    """
    qb, pb = _base(q), _base(p)
    if isinstance(qb, dist.MultivariateNormal) and isinstance(pb, dist.MultivariateNormal):
        shape = jnp.broadcast_shapes(qb.loc.shape, pb.loc.shape)
        K = shape[-1]
        diff = jnp.broadcast_to(qb.loc - pb.loc, shape)
        Lp = _shared_factor(pb.scale_tril)
        if Lp is not None:
            means = diff.reshape(-1, K).T  # (K, M) columns
            Lq = _shared_factor(qb.scale_tril)
            if Lq is None:
                Lq = jnp.broadcast_to(qb.scale_tril, shape + (K,)).reshape(-1, K, K)
            return gp.kl_gaussians_sum(means, Lq, Lp)
        Lq = jnp.broadcast_to(qb.scale_tril, shape + (K,))
        Lp = jnp.broadcast_to(pb.scale_tril, shape + (K,))
        M = jax.scipy.linalg.solve_triangular(Lp, Lq, lower=True)
        z = jax.scipy.linalg.solve_triangular(Lp, diff[..., None], lower=True)[..., 0]
        logdet_p = jnp.sum(jnp.log(jnp.diagonal(Lp, axis1=-2, axis2=-1)), -1)
        logdet_q = jnp.sum(jnp.log(jnp.diagonal(Lq, axis1=-2, axis2=-1)), -1)
        kl = 0.5 * (jnp.sum(M**2, (-2, -1)) + jnp.sum(z**2, -1) - K) + logdet_p - logdet_q
        return jnp.sum(kl)
    return jnp.sum(kl_divergence(q, p))


def _shared_factor(L: jax.Array) -> jax.Array | None:
    """``L`` as one (K, K) factor when its batch dimensions are all 1, else None."""
    if all(d == 1 for d in L.shape[:-2]):
        return L.reshape(L.shape[-2:])
    return None


def _base(fn):
    while hasattr(fn, "base_dist"):
        fn = fn.base_dist
    return fn


class PaperBound(ELBO):
    """The paper's analytic lower bound as an SVI loss (deterministic, no sampling).

    Drops into ``numpyro.infer.SVI(model, guide, optimizer, loss=PaperBound())``
    like ``Trace_ELBO``; ``loss`` returns the negative bound. Use it with
    :class:`~dgpirl_ppl.inference.PaperGuide` on
    :func:`~dgpirl_ppl.models.dgpirl`; it also accepts guides made only of
    point masses (then it is the exact MAP objective).
    """

    can_infer_discrete = False

    def __init__(self):
        super().__init__(num_particles=1)

    def loss_with_mutable_state(
        self, rng_key, param_map, model, guide, *args, **kwargs
    ) -> dict[str, Any]:
        terms = bound_terms(rng_key, param_map, model, guide, *args, **kwargs)
        return {"loss": -sum(terms.values()), "mutable_state": None}
