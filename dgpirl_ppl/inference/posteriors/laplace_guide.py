"""The Laplace posterior as NumPyro programs: its guide and its linearised predictive.

:class:`LaplaceGuide` is the Gaussian that
:func:`~dgpirl_ppl.inference.laplace_posterior` fits (one multivariate normal
over the flattened global sites, the rest as point masses), and
:class:`LinearizedReward` the model it is run with by default: the reward
linearised at the mode, one Jacobian-vector product per draw.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from numpyro.handlers import block, seed, trace

from ...models.structure import Structure
from .predict import at_point

__all__ = ["LaplaceGuide", "LinearizedReward"]


class LaplaceGuide:
    """A fixed Gaussian over a model's global latent sites (a NumPyro guide).

    Args:
        model: the model it approximates the posterior of.
        loc: (d,) mean of the flattened global sites.
        scale_tril: (d, d) lower Cholesky factor of their covariance.
        shapes: ``{site: shape}`` of the Gaussian sites, in flattening order.
        fixed: ``{site: value}`` latent sites held at a point.
        transforms: ``{site: transform}`` from the Gaussian's (unconstrained)
            space to the site's support, for sites whose support is not the
            real line (a positive scale: ``exp``); the others are the
            Gaussian's slices themselves.

    Calling it samples ``"_laplace_latent"`` (auxiliary) and sets every
    Gaussian site to its (constrained) slice and every fixed site to its
    value (point masses). It takes and ignores the model's arguments.
    """

    def __init__(
        self,
        model: Any,
        loc: Any,
        scale_tril: Any,
        shapes: dict[str, tuple[int, ...]],
        fixed: dict[str, Any] | None = None,
        transforms: dict[str, Any] | None = None,
    ):
        self.model = model
        self.transforms = dict(transforms or {})
        self.loc = jnp.asarray(loc)
        self.scale_tril = jnp.asarray(scale_tril)
        self.shapes = {k: tuple(v) for k, v in shapes.items()}
        self.fixed = {k: jnp.asarray(v) for k, v in (fixed or {}).items()}
        d = sum(int(np.prod(s)) for s in self.shapes.values())
        if self.loc.shape != (d,) or self.scale_tril.shape != (d, d):
            raise ValueError(
                f"loc must be ({d},) and scale_tril ({d}, {d}) for sites {self.shapes}; "
                f"got {self.loc.shape} and {self.scale_tril.shape}"
            )

    def _slices(self) -> dict[str, slice]:
        """Each Gaussian site's slice of the flattened vector."""
        out, start = {}, 0
        for name, shape in self.shapes.items():
            size = int(np.prod(shape))
            out[name] = slice(start, start + size)
            start += size
        return out

    def _unpack(self, z: jax.Array) -> dict[str, jax.Array]:
        return {
            name: z[..., part].reshape(z.shape[:-1] + self.shapes[name])
            for name, part in self._slices().items()
        }

    def _constrained(self, z: jax.Array) -> dict[str, jax.Array]:
        """The Gaussian sites' values at a flattened (unconstrained) point ``z``."""
        out = self._unpack(z)
        return {k: self.transforms[k](v) if k in self.transforms else v for k, v in out.items()}

    def marginals(self) -> dict[str, tuple[jax.Array, jax.Array]]:
        """``{site: (mean, covariance)}`` of each Gaussian site alone: the mean in the
        site's shape, the (size, size) covariance of its flattened values -- in the
        Gaussian's space, the log of a positive site (see ``transforms``)."""
        cov, mean = self.covariance, self._unpack(self.loc)
        return {name: (mean[name], cov[part, part]) for name, part in self._slices().items()}

    def __call__(self, *args: Any, **kwargs: Any) -> dict[str, jax.Array]:
        """One draw of the Gaussian: every site's value (the model's arguments are unused)."""
        z = numpyro.sample(
            "_laplace_latent",
            dist.MultivariateNormal(self.loc, scale_tril=self.scale_tril),
            infer={"is_auxiliary": True},
        )
        out = {}
        for name, value in {**self._constrained(z), **self.fixed}.items():
            out[name] = numpyro.sample(name, dist.Delta(value, event_dim=jnp.ndim(value)))
        return out

    def median(self, params: dict | None = None) -> dict[str, jax.Array]:
        """The mode: every Gaussian site at its mean, every fixed site at its value."""
        return {**self._constrained(self.loc), **self.fixed}

    @property
    def covariance(self) -> jax.Array:
        """(d, d) covariance of the flattened Gaussian sites."""
        return self.scale_tril @ self.scale_tril.T

    def __repr__(self) -> str:
        return f"LaplaceGuide(sites={list(self.shapes)}, fixed={list(self.fixed)})"


class LinearizedReward:
    """The posterior predictive of a Laplace fit with the reward linearised at the mode.

    A NumPyro program ``(features, mdp=None, demos=None, **options)``: it draws
    the flattened Gaussian sites ``z ~ N(mode, Sigma)`` (site
    ``"_laplace_latent"``; the sites themselves as point masses on its
    slices, so a :class:`LaplaceGuide` given to ``Predictive`` fills them),
    and records ``reward = r(mode) + J (z - mode)`` on ``features``, where
    ``r`` is the model's reward as a function of the Gaussian sites (per-state
    latents at their conditional means, everything else at the fit) and ``J``
    its Jacobian -- one Jacobian-vector product per draw. It has no
    likelihood site. This is the "GLM predictive" of a Laplace
    approximation: the Gaussian's width is pushed through the tangent of the
    reward map rather than through its curvature.

    Args:
        model: the fitted model.
        guide: the :class:`LaplaceGuide` at the fit.
        params: the fit's parameters.
        sites: the model's :class:`~dgpirl_ppl.models.Structure` (its reward
            site and plate over states).
    """

    def __init__(self, model: Any, guide: LaplaceGuide, params: dict, sites: Structure):
        self.model, self.guide, self.params, self.plate = model, guide, params, sites.state_plate
        self.sites = sites
        self.structure = dataclasses.replace(sites, layers=())

    def reward_at(self, z: jax.Array, features: Any, mdp: Any = None, *args: Any, **kwargs: Any):
        """(S*,) the model's reward at flattened Gaussian sites ``z`` on ``features``."""
        values = {**self.guide.fixed, **self.guide._constrained(z)}
        run = at_point(self.model, self.params, values, self.plate)
        with block():
            tr = trace(seed(run, 0)).get_trace(features, mdp, None, *args, **kwargs)
        return tr[self.sites.reward]["value"]

    def __call__(self, features: Any, mdp: Any = None, demos: Any = None, *args, **kwargs):
        """Draw ``z ~ N(mode, Sigma)`` and record the linearised ``reward`` on ``features``."""
        g = self.guide
        z = numpyro.sample(
            "_laplace_latent", dist.MultivariateNormal(g.loc, scale_tril=g.scale_tril)
        )
        for name, value in g.fixed.items():
            numpyro.sample(name, dist.Delta(value, event_dim=jnp.ndim(value)))
        # The sites' values, not z itself: a conditioned or substituted site wins.
        theta = jnp.concatenate(
            [
                jnp.reshape(
                    _unconstrain(g, k, numpyro.sample(k, dist.Delta(v, event_dim=jnp.ndim(v)))),
                    (-1,),
                )
                for k, v in g._constrained(z).items()
            ]
        )
        sites = self.sites
        if sites.predicts_without_mdp:
            mdp = None  # the reward alone: nothing to simulate
        r0, dr = jax.jvp(
            lambda t: self.reward_at(t, features, mdp, *args, **kwargs), (g.loc,), (theta - g.loc,)
        )
        return numpyro.deterministic(sites.reward, r0 + dr)


def _unconstrain(guide: LaplaceGuide, name: str, value: jax.Array) -> jax.Array:
    """A Gaussian site's value in the Gaussian's (unconstrained) space."""
    transform = guide.transforms.get(name)
    return value if transform is None else transform.inv(value)
