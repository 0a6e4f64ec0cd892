"""The Gaussian families of a deep-GP latent layer, as NumPyro distributions.

* :class:`InducingGaussian`: rows ``v^m`` sharing one Cholesky factor -- the
  prior p(V) = N(0, K_WW) of a latent layer's inducing outputs and the paper's
  q(V) = N(ṽ, G). Their KL divergence is registered with
  ``numpyro.distributions.kl.kl_divergence`` (a multiple-dispatch function) in
  closed form.
* :class:`GPConditional`: p(B | V, X) = N(A V^T, Sigma_B + eps) of a latent
  layer, carrying the projection ``A = K_XW K_WW^-1`` (the model's site, from
  which :class:`~dgpirl_ppl.inference.PaperGuide` reads the layer);
* :class:`LayerConditional`: q(B) = p(B | V, X) carrying B's mean and
  variance with V integrated out under q(V), which the paper's bound needs.
* :class:`Normal`, :class:`MultivariateNormal`: NumPyro's, for the models'
  other Gaussian sites (a layer's D, the reward GP's f).

All are pure NumPyro distributions (pytrees; jit, vmap and grad pass through),
and all check their arguments as NumPyro does (when validation is on, its
default), with the same constraints, but in numpy when the arguments are
concrete: eagerly, every ``jax.numpy`` check is an XLA program compiled on
first use, and a first DGP-IRL fit's ``SVI.init`` spent about 4 of its 9-10
s on them (2 cores). Traced arguments (inside ``jit``) are skipped, as
NumPyro skips them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from numpyro.distributions import constraints
from numpyro.distributions.kl import kl_divergence

from dgpirl_ppl import gp

__all__ = [
    "GPConditional",
    "InducingGaussian",
    "LayerConditional",
    "MultivariateNormal",
    "Normal",
]


class _NumpyChecks:
    """NumPyro's argument validation with its constraints evaluated in numpy
    on concrete arguments (no XLA compilation); traced ones are skipped."""

    def validate_args(self, strict: bool = True) -> None:
        for param, value in self.get_args().items():
            constraint = self.arg_constraints[param]
            if constraints.is_dependent(constraint):
                continue
            if isinstance(value, jax.core.Tracer):
                if strict:
                    raise RuntimeError("Cannot validate arguments inside jitted code.")
                continue
            if not np.all(constraint(np.asarray(value))):
                raise ValueError(
                    f"{type(self).__name__} distribution got invalid {param} parameter."
                )


class Normal(_NumpyChecks, dist.Normal):
    """``numpyro.distributions.Normal``, its arguments checked in numpy (module docstring)."""


class MultivariateNormal(_NumpyChecks, dist.MultivariateNormal):
    """``numpyro.distributions.MultivariateNormal``, its arguments checked in numpy."""


class InducingGaussian(MultivariateNormal):
    """Rows ``v^m ~ N(loc_m, L L^T)`` sharing one lower Cholesky factor ``L`` (K, K).

    p(V) of a latent layer (``loc = 0``, ``L = L_WW``) and the paper's q(V)
    (``loc = ṽ``, ``L`` the factor of G) are both of this type, and the KL
    between two of them is registered in closed form: one triangular solve for
    all the rows, no batched LAPACK call (NumPyro's MVN-MVN KL forms batched
    inverses and is ~1000x slower here; DESIGN-NOTES.md on jaxlib 0.10). The
    factor may also be batched, (m, K, K), one per row.

    Args:
        loc: (m, K) the rows' means.
        scale_tril: (K, K) shared or (m, K, K) per-row lower Cholesky factors.
        validate_args: NumPyro's argument validation flag.
    """

    def __init__(self, loc: jax.Array, scale_tril: jax.Array, *, validate_args=None):
        super().__init__(loc, scale_tril=scale_tril, validate_args=validate_args)


@kl_divergence.register(InducingGaussian, InducingGaussian)
def _kl_inducing(q: InducingGaussian, p: InducingGaussian) -> jax.Array:
    """KL(q || p) of every row, shape ``batch_shape`` (m,).

    With the prior's factor shared by the rows (as p(V)'s is) the rows take
    one triangular solve (:func:`dgpirl_ppl.gp.kl_gaussians_columns`).
    """
    shape = jnp.broadcast_shapes(q.loc.shape, p.loc.shape)
    K = shape[-1]
    diff = jnp.broadcast_to(q.loc - p.loc, shape).reshape(-1, K)  # (M, K)
    Lp = _shared_factor(p.scale_tril)
    if Lp is not None:
        Lq = _shared_factor(q.scale_tril)
        if Lq is None:
            Lq = jnp.broadcast_to(q.scale_tril, shape + (K,)).reshape(-1, K, K)
        return gp.kl_gaussians_columns(diff.T, Lq, Lp).reshape(shape[:-1])
    Lq = jnp.broadcast_to(q.scale_tril, shape + (K,))
    Lp = jnp.broadcast_to(p.scale_tril, shape + (K,))
    M = jax.scipy.linalg.solve_triangular(Lp, Lq, lower=True)
    diff = jnp.broadcast_to(q.loc - p.loc, shape)[..., None]
    z = jax.scipy.linalg.solve_triangular(Lp, diff, lower=True)[..., 0]
    logdet_p = jnp.sum(jnp.log(jnp.diagonal(Lp, axis1=-2, axis2=-1)), -1)
    logdet_q = jnp.sum(jnp.log(jnp.diagonal(Lq, axis1=-2, axis2=-1)), -1)
    return 0.5 * (jnp.sum(M**2, (-2, -1)) + jnp.sum(z**2, -1) - K) + logdet_p - logdet_q


def _shared_factor(L: jax.Array) -> jax.Array | None:
    """``L`` as one (K, K) factor when its batch dimensions are all 1, else None."""
    if all(d == 1 for d in L.shape[:-2]):
        return L.reshape(L.shape[-2:])
    return None


class GPConditional(Normal):
    """p(B | V, X) of a latent layer: ``N(A V^T, scale^2)`` elementwise, keeping ``A``.

    The draws and densities are those of ``dist.Normal(A @ V.T, scale)``; the
    projection ``A`` (S, K) is kept so that the paper's variational family
    (:class:`~dgpirl_ppl.inference.PaperGuide`) can read the layer off the
    model instead of recomputing it: whatever kernel or inputs the layer has,
    ``A`` and ``scale`` here, ``K_WW`` from V's prior and lambda from D's
    noise are all the guide needs. Build it with :meth:`project`; the plain
    constructor (``loc``, ``scale``) is what reparameterisations such as
    NumPyro's ``LocScaleReparam`` call, and leaves ``A`` as ``None``.

    Args:
        loc: (S, m) ``A V^T``.
        scale: (S, 1) or (S, m) the conditional standard deviations
            (``sqrt(Sigma_B + eps)``).
        A: (S, K) ``K_XW K_WW^-1``, or None.
        validate_args: NumPyro's argument validation flag.
    """

    pytree_data_fields = ("A",)

    def __init__(self, loc=0.0, scale=1.0, A=None, *, validate_args=None):
        self.A = A
        super().__init__(loc, scale, validate_args=validate_args)

    @classmethod
    def project(cls, A: jax.Array, inducing: jax.Array, scale: jax.Array) -> GPConditional:
        """``N(A V^T, scale^2)`` for ``A`` (S, K) and V = ``inducing`` (m, K)."""
        return cls(A @ jnp.swapaxes(inducing, -1, -2), scale, A)


class LayerConditional(Normal):
    """q(B) = p(B | V, X): ``N(loc, scale^2)`` elementwise, with B's moments under q(V).

    Draws and densities are those of the model's conditional ``N(A V^T,
    Sigma_B + eps)`` (so Monte-Carlo ELBOs see the same guide);
    :attr:`marginal_mean` and :attr:`marginal_variance` are the mean and
    variance of B with V integrated out under q(V) = N(ṽ, G):
    ``A ṽ^T`` and ``Sigma_B + eps + diag(A G A^T)``, which
    :class:`PaperBound` needs for the expectation of log p(D | B).

    Args:
        loc: (S, m) ``A V^T`` at the guide's V.
        scale: (S, m) or (S, 1) the conditional standard deviations.
        marginal_mean: (S, m) ``E_q[B]``.
        marginal_variance: (S, m) ``Var_q[B]``.
        validate_args: NumPyro's argument validation flag.
    """

    arg_constraints = {
        "loc": constraints.real,
        "scale": constraints.positive,
        "marginal_mean": constraints.real,
        "marginal_variance": constraints.positive,
    }
    pytree_data_fields = ("marginal_mean", "marginal_variance")

    def __init__(self, loc, scale, marginal_mean, marginal_variance, *, validate_args=None):
        self.marginal_mean = jnp.broadcast_to(marginal_mean, jnp.shape(loc))
        self.marginal_variance = jnp.broadcast_to(marginal_variance, jnp.shape(loc))
        super().__init__(loc, scale, validate_args=validate_args)
