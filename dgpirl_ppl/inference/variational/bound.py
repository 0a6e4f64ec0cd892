"""The paper's lower bound as a deterministic SVI loss.

For the DGP-IRL model and :class:`~dgpirl_ppl.inference.PaperGuide` (paper eq. 9):

.. math::

    L = L_M + L_G - L_{KL} + L_B - \\frac{n m_1}{2} \\log(2\\pi/\\lambda),

    L_M = \\log p(M | r = K_{\\tilde D Z} K_{ZZ}^{-1} \\tilde f), \\quad
    L_G = \\log N(\\tilde f | 0, K_{ZZ}), \\quad
    L_{KL} = \\sum_m KL(N(\\tilde v^m, G_m) \\| N(0, K_{WW})),

    L_B = -\\frac{\\lambda}{2} \\sum_m tr(\\Sigma_B + \\epsilon I + A G_m A^T).

(:math:`\\epsilon` = ``gp.jitter(variance)`` is the jitter the model adds to
B's conditional variance, ``gp.fitc_scale``: the paper's L_B has none. It
lowers the bound by :math:`\\lambda n m_1 \\epsilon / 2` -- 0.0024 for a 6x6
objectworld with the default lambda -- and keeps it the exact expectation of
the Monte-Carlo ELBO.)

:class:`PaperBound` is NumPyro's ``TraceMeanField_ELBO`` with the
expectations the paper takes in closed form. It traces the guide with every
latent site at its point value under q -- ṽ for q(V), E_q[B] = A ṽ for q(B),
the value of a point mass -- replays the model against that trace,
checks that the two match (a guide site the model lacks, a model latent the
guide lacks or a shape that differs is a ``ValueError`` naming the site) and
then adds, site by site, with the site's ``scale`` (``numpyro.handlers.scale``)
and mask (``numpyro.handlers.mask``) applied to every term:

* an observed site (the demonstrations): its log-likelihood (L_M);
* a latent site whose q and p have a registered KL divergence
  (:func:`numpyro.distributions.kl.kl_divergence`): minus the KL. q(V) and
  p(V) are :class:`~dgpirl_ppl.distributions.InducingGaussian` rows sharing one Cholesky factor, whose
  KL is registered here in closed form with triangular solves (-L_KL);
  q(B) is :class:`~dgpirl_ppl.distributions.LayerConditional`, exactly p(B | V, X) -- the KL of the two
  diagonal Gaussians at V = ṽ is computed and is 0 when the guide's q(B) is
  the model's conditional (any other q(B) shows up as a non-zero term);
* a point mass: the model's log density at the point (L_G for f); if the site
  is a latent layer's D -- a Gaussian noisy copy of its B, as the model's
  :class:`~dgpirl_ppl.models.Structure` declares -- the expectation over B
  adds ``-sum(Var_q[B]) / (2 sigma^2)`` (L_B; the log density at the mean is
  the constant and the first term), with ``Var_q[B] = Sigma_B + eps +
  diag(A G A^T)`` read off q(B) (``LayerConditional.marginal_variance``).

Any other guide site (a Gaussian without a registered KL against its prior,
e.g. an ``AutoNormal`` site) is refused: the bound would not be exact.
Every term is exact, so the loss is deterministic and equals the Monte-Carlo
ELBO (``Trace_ELBO``) in expectation. Deeper stacks add one KL, one L_B and one
constant per layer. ``PaperBound(sum_sites=False).loss(...)`` returns the
(negated) terms by site, as NumPyro's ELBOs do;
:func:`~dgpirl_ppl.inference.bound_terms` gives the terms of a fit.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from numpyro.distributions.kl import kl_divergence
from numpyro.distributions.util import scale_and_mask
from numpyro.handlers import replay, seed, substitute, trace
from numpyro.infer.elbo import ELBO
from numpyro.primitives import Messenger

from dgpirl_ppl._compat import masked_distribution_mask
from dgpirl_ppl.distributions import InducingGaussian, LayerConditional
from dgpirl_ppl.models.structure import declared_structure, structure_from_trace

__all__ = ["PaperBound", "point_value"]


def _base(fn):
    while hasattr(fn, "base_dist"):
        fn = fn.base_dist
    return fn


def _mask(fn) -> Any:
    """The mask of a ``numpyro.handlers.mask``-ed distribution (None if unmasked)."""
    while True:
        if isinstance(fn, dist.MaskedDistribution):
            return masked_distribution_mask(fn)
        if not hasattr(fn, "base_dist"):
            return None
        fn = fn.base_dist


def _point(fn) -> jax.Array | None:
    """The point value of a guide distribution (None: it has none the bound knows)."""
    base = _base(fn)
    if isinstance(base, LayerConditional):
        value = base.marginal_mean
    elif isinstance(base, InducingGaussian):
        value = base.mean
    elif isinstance(base, dist.Delta):
        value = base.v
    else:
        return None
    return jnp.broadcast_to(value, fn.shape())


def _unmasked(fn):
    """``fn`` without a ``MaskedDistribution`` layer (its mask is applied by the caller)."""
    if isinstance(fn, dist.MaskedDistribution):
        return fn.base_dist
    if isinstance(fn, dist.Independent) and isinstance(fn.base_dist, dist.MaskedDistribution):
        return dist.Independent(fn.base_dist.base_dist, fn.reinterpreted_batch_ndims)
    return fn


def point_value(site) -> jax.Array:
    """A guide site's point value: q(B)'s mean under q(V), q(V)'s mean, a point mass's value."""
    value = _point(site["fn"])
    return site["value"] if value is None else value


class _AtPointValues(Messenger):
    """Run a guide with every latent site at its point value instead of a draw.

    Later sites see the point values (q(B) = p(B | V = ṽ), D~ = A ṽ), which is
    what the closed-form expectations of the bound are taken at.
    """

    def process_message(self, msg):
        if msg["type"] == "sample" and not msg["is_observed"] and msg["value"] is None:
            msg["value"] = _point(msg["fn"])


def _sum(x: jax.Array, site) -> jax.Array:
    """``x`` (the site's batch shape) with the site's mask and scale applied, summed."""
    mask = _mask(site["fn"])
    if mask is not None:
        mask = jnp.broadcast_to(mask, jnp.shape(x))
    return jnp.sum(scale_and_mask(x, scale=site.get("scale"), mask=mask))


def _log_prob_sum(site) -> jax.Array:
    return _sum(site["fn"].log_prob(site["value"]), site)


def _check_match(model_tr, guide_tr) -> None:
    """The guide's latent sites are the model's, with the model's shapes (NumPyro's check, strict)."""
    model_latent = {
        n for n, s in model_tr.items() if s["type"] == "sample" and not s["is_observed"]
    }
    guide_latent = {
        n for n, s in guide_tr.items() if s["type"] == "sample" and not s["is_observed"]
    }
    extra = sorted(guide_latent - model_latent)
    if extra:
        raise ValueError(
            f"PaperBound: the guide's site {extra[0]!r} is not a sample site of the model "
            f"(guide sites the model lacks: {extra})"
        )
    missing = sorted(model_latent - guide_latent)
    if missing:
        raise ValueError(
            f"PaperBound: the guide has no site {missing[0]!r} of the model (the model's latent "
            f"sites the guide lacks: {missing}); a guide must give every latent site of the "
            "model a law"
        )
    for name in sorted(model_latent):
        q, p = guide_tr[name], model_tr[name]
        shape_q, shape_p = tuple(jnp.shape(q["value"])), tuple(p["fn"].shape())
        if shape_q != shape_p:
            raise ValueError(
                f"PaperBound: the guide's q({name}) has shape {shape_q} "
                f"but the model's site {name!r} has shape {shape_p}"
            )


def _latent_term(name, q, p, noisy_copies, guide_tr) -> jax.Array:
    """The bound's term of one latent site (q: the guide's site, p: the model's)."""
    if not isinstance(_base(q["fn"]), dist.Delta):
        try:
            # a mask on either side masks the KL (below), so compare the unmasked laws
            kl = kl_divergence(_unmasked(q["fn"]), _unmasked(p["fn"]))
        except NotImplementedError:
            raise ValueError(
                f"PaperBound: no closed-form KL between the guide's q({name}) "
                f"({type(_base(q['fn'])).__name__}) and the model's "
                f"{type(_base(p['fn'])).__name__}; the bound takes point masses, "
                "InducingGaussian q(V) and LayerConditional q(B)"
            ) from None
        mask = _mask(q["fn"]), _mask(p["fn"])
        if mask != (None, None):
            mask = jnp.logical_and(*(True if m is None else m for m in mask))
            kl = jnp.where(jnp.broadcast_to(mask, jnp.shape(kl)), kl, 0.0)
        return -jnp.sum(scale_and_mask(kl, scale=q.get("scale")))
    term = _log_prob_sum(p)
    copy_of = noisy_copies.get(name)
    if copy_of is not None:
        qb = _base(guide_tr[copy_of]["fn"])
        if not isinstance(qb, LayerConditional):
            raise ValueError(
                f"PaperBound: {name!r} is a noisy copy of {copy_of!r}, whose q must be a "
                f"LayerConditional (it is {type(qb).__name__})"
            )
        noise_var = jnp.broadcast_to(_base(p["fn"]).scale ** 2, qb.marginal_variance.shape)
        # E_q[log N(D | B, sigma^2)] = log N(D | E_q B, sigma^2) - Var_q[B] / (2 sigma^2)
        per_state = -0.5 * jnp.sum(qb.marginal_variance / noise_var, -1)
        term = term + _sum(per_state, p)
    return term


def _noisy_copies(model, model_tr, kwargs) -> dict[str, str]:
    """``{D: B}`` of the model's latent layers: declared, else marked on its sites."""
    declared = declared_structure(model, **kwargs)
    if declared is not None:
        return declared.noisy_copies
    return structure_from_trace(model_tr).noisy_copies


class PaperBound(ELBO):
    """The paper's analytic lower bound as an SVI loss (deterministic, no sampling).

    Drops into ``numpyro.infer.SVI(model, guide, optimizer, loss=PaperBound())``
    like ``Trace_ELBO``; ``loss`` returns the negative bound. Use it with
    :class:`~dgpirl_ppl.inference.PaperGuide` on
    :func:`~dgpirl_ppl.models.dgpirl` (or a model declaring its latent
    layers); it also accepts guides made only of point masses (then it is the
    exact MAP objective).

    Args:
        sum_sites: return the loss summed (default) or, as NumPyro's
            ``Trace_ELBO(sum_sites=False)``, a dict ``{site: -term}``. For the
            two-layer model the terms are ``"demos"`` = L_M, ``"f"`` = L_G,
            ``"V"`` = -L_KL, ``"D"`` = L_B - (n m1 / 2) log(2 pi / lambda)
            and ``"B"`` = 0.
    """

    can_infer_discrete = False

    def __init__(self, sum_sites: bool = True):
        self.sum_sites = bool(sum_sites)
        super().__init__(num_particles=1)

    def loss_with_mutable_state(
        self, rng_key, param_map, model, guide, *args, **kwargs
    ) -> dict[str, Any]:
        """NumPyro's ELBO hook: ``{"loss": -bound (or its terms), "mutable_state": None}``."""
        key_g, key_m = jax.random.split(rng_key)
        guide_tr = trace(seed(_AtPointValues(substitute(guide, data=param_map)), key_g)).get_trace(
            *args, **kwargs
        )
        # Replay the model against the guide's trace (as TraceMeanField_ELBO
        # does), whose values are the point values rather than draws.
        model_tr = trace(
            seed(substitute(replay(model, trace=guide_tr), data=param_map), key_m)
        ).get_trace(*args, **kwargs)
        _check_match(model_tr, guide_tr)
        noisy_copies = _noisy_copies(model, model_tr, kwargs)  # D -> B
        terms = {}
        for name, site in model_tr.items():
            if site["type"] != "sample":
                continue
            if site["is_observed"]:
                terms[name] = _log_prob_sum(site)
            else:
                terms[name] = _latent_term(name, guide_tr[name], site, noisy_copies, guide_tr)
        if self.sum_sites:
            loss = -sum(terms.values(), start=jnp.zeros(()))
        else:
            loss = {name: -t for name, t in terms.items()}
        return {"loss": loss, "mutable_state": None}
