"""The paper's variational family for DGP-IRL, as a NumPyro guide.

.. math::

    q(f) = \\delta(f - \\tilde f), \\quad
    q(V) = \\prod_m N(v^m | \\tilde v^m, G_m), \\quad
    q(B) = p(B | V, X), \\quad
    q(D) = \\delta(D - A \\tilde V)

(paper eq. 7). ``covariance="optimal"`` uses the closed form that maximises
the bound in G, ``G_m = (K_WW^-1 + lambda A^T A)^-1`` (the same for every m;
the authors' code uses it); ``"full"`` learns a free lower-Cholesky factor per
m, ``"diagonal"`` a free diagonal. ``q(D)`` is recomputed from whatever
features the guide is called with, so a fitted guide predicts D* = A* v~ on a
transfer world. Every depth of :func:`~dgpirl_ppl.models.dgpirl` is supported
(each latent layer gets the same family; D of one layer is the input of the
next).

Its distributions tell :class:`~dgpirl_ppl.inference.PaperBound` what to do:
q(V) is an :class:`~dgpirl_ppl.distributions.InducingGaussian` (a registered
closed-form KL against p(V)), q(B) a
:class:`~dgpirl_ppl.distributions.LayerConditional` (p(B | V, X), carrying
B's mean and variance under q), and the deltas are point values.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints
from numpyro.handlers import block, condition, seed, substitute, trace

from .. import gp
from ..distributions import InducingGaussian, LayerConditional
from ..models import deepgp as dgp
from ..models.structure import structure_of
from .bound import _base, point_value

__all__ = ["PaperGuide", "COVARIANCES"]

COVARIANCES = ("optimal", "full", "diagonal")


class PaperGuide:
    """The paper's variational family for :func:`~dgpirl_ppl.models.dgpirl`.

    Behaves like an autoguide: ``PaperGuide(model)`` returns a callable with
    the model's signature; its parameters are prefixed ``"paper_"`` (the
    model's own parameters -- W, Z, the fixed defaults -- are shared by name);
    :meth:`sample_posterior` and :meth:`median` give draws and point values.

    Args:
        model: :func:`~dgpirl_ppl.models.dgpirl`, or a program declaring the
            same latent layers (its :class:`~dgpirl_ppl.models.Structure`)
            and building them as dgpirl does, e.g. a wrapper around it. The
            guide computes each layer's A, Sigma_B and lambda itself; on its
            first eager call it runs the model at ṽ and checks that the
            model's B | V and D | B are those, and raises ``TypeError``
            otherwise (a layer with another kernel needs an autoguide).
        covariance: ``"optimal"`` (closed form, default), ``"full"`` or ``"diagonal"``.
        init_scale: initial standard deviation of the free covariances.

    Parameters (for a two-layer model): ``paper_V_loc`` (m1, K) = v~ (rows
    v~^m), ``paper_f_loc`` (K_r,) = f~, and with a free covariance
    ``paper_V_scale_tril`` (m1, K, K) or ``paper_V_scale`` (m1, K).
    """

    def __init__(
        self, model: Any = dgp.dgpirl, *, covariance: str = "optimal", init_scale: float = 0.1
    ):
        if not structure_of(model).deep_gp:
            raise TypeError(
                "PaperGuide mirrors the latent layers of dgpirl_ppl.models.dgpirl; "
                f"{getattr(model, '__name__', model)!r} declares none (its Structure). "
                "Use an autoguide for other models."
            )
        if covariance not in COVARIANCES:
            raise ValueError(f"covariance must be one of {COVARIANCES}; got {covariance!r}")
        if not init_scale > 0:
            raise ValueError(f"init_scale must be positive; got {init_scale}")
        self.model = model
        self.covariance = covariance
        self.init_scale = float(init_scale)
        self.prefix = "paper"
        self._checked = False  # _check_mirrors has run

    def __call__(self, features: Any, mdp: Any, demos: Any = None, **options: Any) -> dict:
        cfg = dgp.configure(features, mdp, demos, **options)
        sites = structure_of(self.model, **options)
        points = {}  # the learned hyperparameters' point values, for _check_mirrors
        latent = functools.partial(self._point_mass, points)
        n = cfg.num_states
        h = cfg.X
        out, mirrored = {}, []
        for l, (layer, m) in enumerate(zip(sites.layers, cfg.layers, strict=True)):
            name_v, name_b, name_d = layer.inducing, layer.conditional, layer.latent
            hyper = dgp.layer_hyperparameters(cfg, l, latent=latent)
            mom = gp.layer_moments(h, hyper.W, hyper.kernel)
            K = mom.L_WW.shape[0]

            def v_init(_key, l=l):
                return jnp.asarray(cfg.init.latents[l][cfg.init.inducing].T, cfg.X.dtype)

            v_loc = numpyro.param(f"{self.prefix}_{name_v}_loc", v_init)
            chol = self._covariance(name_v, mom, hyper.lam, m, K)  # (K, K) or (m, K, K)
            AL = jnp.einsum("sk,...kj->...sj", mom.A, chol)
            # Var_q[B] (S, m): B's own variance given V (FITC diagonal plus the
            # jitter the model adds, i.e. its scale squared) plus diag(A G A^T).
            var_b = jnp.broadcast_to(
                gp.fitc_scale(mom.sigma_b, hyper.kernel.variance) ** 2
                + jnp.atleast_2d(jnp.sum(AL**2, -1)).T,
                (n, m),
            )
            d_mean = mom.A @ v_loc.T  # (S, m): D~ = A v~
            V = numpyro.sample(name_v, InducingGaussian(v_loc, chol).to_event(1))
            with numpyro.plate(sites.state_plate, n, dim=-1):
                numpyro.sample(
                    name_b,
                    LayerConditional(
                        mom.A @ V.T,
                        gp.fitc_scale(mom.sigma_b, hyper.kernel.variance),
                        marginal_mean=d_mean,
                        marginal_variance=var_b,
                    ).to_event(1),
                )
                h = numpyro.sample(name_d, dist.Delta(d_mean, event_dim=1))
            out[name_d] = h
            mirrored.append((layer, v_loc, d_mean, hyper.lam))
        # The reward GP's hyperparameters (shared parameters, or point masses
        # when learned); f is a point mass at f~.
        Z, _ = dgp.reward_hyperparameters(cfg, latent=latent)

        def f_init(_key):
            return jnp.zeros(Z.shape[0], cfg.X.dtype)

        f_loc = numpyro.param(f"{self.prefix}_f_loc", f_init)
        out["f"] = numpyro.sample("f", dist.Delta(f_loc, event_dim=1))
        if not self._checked and not isinstance(f_loc, jax.core.Tracer):
            self._check_mirrors(mirrored, points, (features, mdp, demos), options)
        return out

    def _check_mirrors(self, layers, points, args, options) -> None:
        """Once, eagerly: the model's B | V and D | B are the ones this guide computes.

        PaperGuide computes each layer's A, Sigma_B and lambda itself, as
        :func:`~dgpirl_ppl.models.dgpirl` does; a program that declares the
        same layers but builds them otherwise (another kernel, other inputs)
        would get a q(B) that is not its p(B | V, X). The model is run hidden,
        at V = ṽ and D = A ṽ, and its conditional means and noise compared.
        """
        values = dict(points)
        for layer, v_loc, d_mean, _ in layers:
            values[layer.inducing], values[layer.latent] = v_loc, d_mean
        # parameters pass (the model shares them, and sees the same values); nothing else
        name = getattr(self.model, "__name__", self.model)
        advice = "Use an autoguide (e.g. AutoNormal) for this program."
        try:
            with block(hide_fn=lambda msg: msg["type"] != "param"):
                tr = trace(seed(condition(self.model, data=values), 0)).get_trace(*args, **options)
        except (TypeError, ValueError) as err:  # e.g. another number of inducing points
            raise TypeError(
                f"PaperGuide mirrors dgpirl's latent layers, but {name!r} does not run at "
                f"this guide's values of them ({type(err).__name__}: {err}). {advice}"
            ) from err
        for layer, _, d_mean, lam in layers:
            b_mean = _base(tr[layer.conditional]["fn"]).loc
            noise = _base(tr[layer.latent]["fn"]).scale
            same = jnp.allclose(b_mean, d_mean, rtol=1e-6, atol=1e-9) and jnp.allclose(
                noise, jax.lax.rsqrt(lam), rtol=1e-6
            )
            if not bool(same):
                raise TypeError(
                    f"PaperGuide mirrors dgpirl's latent layers, but the layer of {name!r} "
                    f"with sites {layer.inducing}/{layer.conditional}/{layer.latent} has "
                    "another B | V or D | B (another kernel, inputs or lambda?); its q(B) "
                    f"would not be p(B | V, X). {advice}"
                )
        self._checked = True

    def _point_mass(self, points: dict, name: str, default: jax.Array, event_dim: int) -> jax.Array:
        """q of a learned hyperparameter: a point mass at ``{prefix}_{name}_loc`` (positive).

        Its value is also recorded in ``points``, for :meth:`_check_mirrors`.
        """
        loc = numpyro.param(f"{self.prefix}_{name}_loc", default, constraint=constraints.positive)
        value = numpyro.sample(name, dist.Delta(loc, event_dim=event_dim))
        points[name] = value
        return value

    def _covariance(self, name_v, mom, lam, m, K):
        """Lower Cholesky factors of G_m: (K, K) shared by the m columns, or (m, K, K).

        The shared optimal factor is not broadcast: a (m, K, K) stack would turn
        each solve against it into a batched LAPACK call (DESIGN-NOTES.md).
        """
        if self.covariance == "optimal":
            return gp.optimal_inducing_covariance(mom.L_WW, mom.A, lam).chol
        dtype = mom.L_WW.dtype
        if self.covariance == "full":
            init = jnp.broadcast_to(self.init_scale * jnp.eye(K, dtype=dtype), (m, K, K))
            return numpyro.param(
                f"{self.prefix}_{name_v}_scale_tril", init, constraint=constraints.lower_cholesky
            )
        scale = numpyro.param(
            f"{self.prefix}_{name_v}_scale",
            jnp.full((m, K), self.init_scale, dtype),
            constraint=constraints.positive,
        )
        return jax.vmap(jnp.diag)(scale)

    # -- restarts ---------------------------------------------------------
    def starts(
        self,
        rng_key: jax.Array,
        *args: Any,
        num: int,
        jitter: float = 0.5,
        **kwargs: Any,
    ) -> list[dict]:
        """``num`` different starting points for ``fit(..., init_params=...)`` restarts.

        Start 0 is the data-driven initialisation of ``kwargs`` (what a single
        fit starts from). Start ``r >= 1`` re-initialises with the model's
        ``seed`` option shifted by ``r`` -- another random top-up of the
        inducing states beyond the demonstrated ones (so other W and Z) and
        other random padding columns of the latent initialisation -- and adds
        Gaussian noise of ``jitter`` times each row's standard deviation to
        every inducing mean ``v~^m`` (the PCA coordinates of the inducing
        states), which moves the initial ``D~ = A v~``. The shapes agree
        across starts, so one compiled program serves every restart.

        Args:
            rng_key: key of the jitter.
            *args: the model's arguments (features, mdp, demos).
            num: the number of starts.
            jitter: relative scale of the noise on ``v~`` (0: none).
            **kwargs: the model's options (``seed`` is the base seed).

        Returns:
            list of ``num`` dicts ``{param name: constrained value}``.
        """
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ValueError(f"num must be a positive integer; got {num!r}")
        if not (jitter >= 0 and jnp.isfinite(jitter)):
            raise ValueError(f"jitter must be a finite number >= 0; got {jitter!r}")
        base = int(kwargs.pop("seed", 0))
        out = []
        for r, key in enumerate(jax.random.split(rng_key, num)):
            tr = trace(seed(self, key)).get_trace(*args, seed=base + r, **kwargs)
            params = {k: v["value"] for k, v in tr.items() if v["type"] == "param"}
            if r > 0 and jitter > 0:
                # The inducing means of every latent layer.
                layers = structure_of(self.model, **kwargs).layers
                names = [f"{self.prefix}_{layer.inducing}_loc" for layer in layers]
                for name, k in zip(names, jax.random.split(key, len(names)), strict=True):
                    v = params[name]
                    sd = jnp.std(v, axis=-1, keepdims=True)
                    params[name] = v + jitter * sd * jax.random.normal(k, v.shape, v.dtype)
            out.append(params)
        return out

    # -- autoguide-like helpers -------------------------------------------
    def sample_posterior(
        self, rng_key: jax.Array, params: dict, *args: Any, sample_shape: tuple = (), **kwargs: Any
    ) -> dict:
        """Draws of every latent site from the fitted guide (needs the model's arguments).

        Returns:
            dict site -> array of shape ``sample_shape + site shape``.
        """
        n = 1
        for d in sample_shape:
            n *= int(d)
        keys = jax.random.split(rng_key, max(n, 1))

        def one(key):
            tr = trace(seed(substitute(self, data=params), key)).get_trace(*args, **kwargs)
            return {k: s["value"] for k, s in tr.items() if s["type"] == "sample"}

        draws = jax.vmap(one)(keys)
        return {k: v.reshape(tuple(sample_shape) + v.shape[1:]) for k, v in draws.items()}

    def median(self, params: dict, *args: Any, **kwargs: Any) -> dict:
        """Point values: v~, E_q[B] = D~ = A v~, f~ (and learned hyperparameters).

        The model's arguments are needed because q(D) depends on the features.
        """
        if not args:
            raise TypeError("PaperGuide.median needs the model's arguments (features, mdp, ...)")
        tr = trace(seed(substitute(self, data=params), 0)).get_trace(*args, **kwargs)
        return {name: point_value(site) for name, site in tr.items() if site["type"] == "sample"}
