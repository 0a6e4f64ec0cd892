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
next), and so is any program built from :func:`~dgpirl_ppl.models.latent_layer`
with any kernel: the guide reads A, K_WW and lambda off the model's sites.

Its distributions tell :class:`~dgpirl_ppl.inference.PaperBound` what to do:
q(V) is an :class:`~dgpirl_ppl.distributions.InducingGaussian` (a registered
closed-form KL against p(V)), q(B) a
:class:`~dgpirl_ppl.distributions.LayerConditional` (p(B | V, X), carrying
B's mean and variance under q), and the deltas are point values.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints
from numpyro.handlers import block, seed, substitute, trace
from numpyro.primitives import Messenger

from ... import gp
from ..._compat import lapack_unbatched
from ...distributions import GPConditional, InducingGaussian, LayerConditional
from ...likelihood import MaxEntIRL
from ...models import deepgp as dgp
from ...models.starts import MARK, create_at_starts, mark_of, prior_point
from ...models.structure import (
    STATE_PLATE,
    LatentLayer,
    Structure,
    declared_structure,
    structure_of,
)
from .bound import _AtPointValues, point_value

__all__ = ["PaperGuide", "COVARIANCES"]

COVARIANCES = ("optimal", "full", "diagonal")


class PaperGuide:
    """The paper's variational family for a deep-GP reward model.

    Behaves like an autoguide: ``PaperGuide(model)`` returns a callable with
    the model's signature; its parameters are prefixed ``"paper_"`` (the
    model's own parameters -- W, Z, the fixed defaults -- are shared by name);
    :meth:`sample_posterior` and :meth:`median` give draws and point values.

    The guide follows the model rather than knowing it: on every call it runs
    the whole model hidden, at the guide's point values, and reads each latent
    layer off its three sites -- ``K_WW`` from V's prior, ``A`` and B's
    conditional scale from B's
    :class:`~dgpirl_ppl.distributions.GPConditional`, lambda from D's noise --
    so q(B) is the model's own p(B | V, X) whatever the layer's kernel or
    inputs. Every other continuous latent site, before or after the reward
    (the reward GP's f, learned kernel hyperparameters, a rationality, a
    user's extra priors), gets a point mass ``{prefix}_{name}_loc``, started
    at its prior's median (log-normal, normal, Cauchy, Laplace, half-Cauchy,
    half-normal) or mean; a discrete one is refused with its name. The
    model's parameters are created at its starts
    (:class:`~dgpirl_ppl.models.starts.create_at_starts`).

    Args:
        model: :func:`~dgpirl_ppl.models.dgpirl`, or any program building
            its layers with :func:`~dgpirl_ppl.models.latent_layer` (read off
            the sites' marks), or declaring hand-written ones (the same three
            laws) in a :class:`~dgpirl_ppl.models.Structure`; a layer the
            guide cannot read raises a ``TypeError`` naming the site. ṽ starts
            at the V site's declared start (``latent_layer``'s ``init``; dgpirl:
            the PCA coordinates of the inducing states), a hand-written layer's
            ``infer["init"]``, else a draw from p(V).
        covariance: ``"optimal"`` (closed form, default), ``"full"`` or ``"diagonal"``.
        init_scale: initial standard deviation of the free covariances.

    Parameters (for a two-layer model): ``paper_V_loc`` (m1, K) = v~ (rows
    v~^m), ``paper_f_loc`` (K_r,) = f~, and with a free covariance
    ``paper_V_scale_tril`` (m1, K, K) or ``paper_V_scale`` (m1, K).
    """

    def __init__(
        self, model: Any = dgp.dgpirl, *, covariance: str = "optimal", init_scale: float = 0.1
    ):
        declared = declared_structure(model)
        if declared is not None and not declared.deep_gp:
            raise TypeError(
                "PaperGuide is the variational family of a deep-GP model's latent layers; "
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

    def __call__(self, *args: Any, **options: Any) -> dict:
        """Run the guide on the model's arguments: a ``{site: value}`` dict of its latent sites."""
        declared = declared_structure(self.model, **options)
        program = create_at_starts(self.model)
        read = _ReadLayers(self.prefix, declared, program)
        # The whole model runs hidden at the guide's point values (its parameters
        # pass, shared by name, created at the program's starts); it says what each
        # layer is.
        with block(hide_fn=lambda msg: msg["type"] != "param"), read:
            program(*args, **options)
        layers = declared.layers if declared is not None else tuple(read.found)
        if not layers:
            raise TypeError(
                f"PaperGuide: {getattr(self.model, '__name__', self.model)!r} has no latent "
                "layers (no sites made by dgpirl_ppl.models.latent_layer, and no Structure "
                "declaring any); use an autoguide for other models"
            )
        by_v = {layer.inducing: layer for layer in layers}
        for layer in layers:
            read.layer(layer)  # each declared layer was read, or a TypeError
        out = {}
        for name in read.order:  # the model's order, so the bound sums its terms alike
            if name in read.points:
                loc, fn = read.points[name]
                out[name] = numpyro.sample(
                    name, dist.Delta(loc, event_dim=fn.event_dim), infer=read.infer.get(name, {})
                )
            else:
                lay = read.layer(by_v[name])
                out.update(self._layer(by_v[name], lay, lay.plate, read.infer))
        return out

    def _layer(self, layer: LatentLayer, lay: _Layer, plate: str, infer: dict) -> dict:
        """q(V), q(B) = p(B | V, X) and q(D) = delta(D - A ṽ) of one latent layer."""
        (n, m), K = lay.d_mean.shape, lay.L_WW.shape[-1]
        chol = self._covariance(layer.inducing, lay, m, K)  # (K, K) or (m, K, K)
        AL = jnp.einsum("sk,...kj->...sj", lay.A, chol)
        # Var_q[B] (S, m): B's own variance given V (its scale squared: the
        # FITC diagonal plus the model's jitter) plus diag(A G A^T).
        var_b = jnp.broadcast_to(lay.scale**2 + jnp.atleast_2d(jnp.sum(AL**2, -1)).T, (n, m))
        # The model's marks go with the guide's sites (a replay copies the guide's infer).
        V = numpyro.sample(
            layer.inducing,
            InducingGaussian(lay.v_loc, chol).to_event(1),
            infer=infer.get(layer.inducing, {}),
        )
        with numpyro.plate(plate, n, dim=-1):
            B = numpyro.sample(
                layer.conditional,
                LayerConditional(
                    lay.A @ V.T, lay.scale, marginal_mean=lay.d_mean, marginal_variance=var_b
                ).to_event(1),
                infer=infer.get(layer.conditional, {}),
            )
            D = numpyro.sample(
                layer.latent,
                dist.Delta(lay.d_mean, event_dim=1),
                infer=infer.get(layer.latent, {}),
            )
        return {layer.inducing: V, layer.conditional: B, layer.latent: D}

    def _covariance(self, name_v, lay, m, K):
        """Lower Cholesky factors of G_m: (K, K) shared by the m columns, or (m, K, K).

        The shared optimal factor is not broadcast: a (m, K, K) stack would turn
        each solve against it into a batched LAPACK call (DESIGN-NOTES.md).
        """
        if self.covariance == "optimal":
            return gp.optimal_inducing_covariance(lay.L_WW, lay.A, lay.lam).chol
        dtype = lay.L_WW.dtype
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
                layers = structure_of(self.model, *args, **kwargs).layers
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

        with lapack_unbatched():  # batched LAPACK on XLA:CPU (jaxlib 0.10): see _compat
            draws = jax.vmap(one)(keys)
        return {k: v.reshape(tuple(sample_shape) + v.shape[1:]) for k, v in draws.items()}

    def median(self, params: dict, *args: Any, **kwargs: Any) -> dict:
        """Point values: v~, E_q[B] = D~ = A v~, f~ (and learned hyperparameters).

        The model's arguments are needed because q(D) depends on the features.
        """
        if not args:
            raise TypeError("PaperGuide.median needs the model's arguments (features, mdp, ...)")
        # At the point values, not draws: nothing is sampled (nor a sampler compiled).
        point = _AtPointValues(substitute(self, data=params))
        tr = trace(seed(point, 0)).get_trace(*args, **kwargs)
        return {name: point_value(site) for name, site in tr.items() if site["type"] == "sample"}


# -- reading the model's layers ---------------------------------------------
@dataclasses.dataclass
class _Layer:
    """One latent layer as the model builds it, at the guide's ṽ."""

    v_loc: jax.Array  # (m, K) ṽ, the guide's parameter
    L_WW: jax.Array  # (K, K) the Cholesky factor of p(V)'s covariance
    plate: str = "states"  # the plate over states of B and D
    A: jax.Array | None = None  # (S, K) K_XW K_WW^-1
    scale: jax.Array | None = None  # (S, 1) or (S, m) B's conditional standard deviation
    lam: jax.Array | None = None  # () the precision of D given B
    d_mean: jax.Array | None = None  # (S, m) D~ = E_q[B] = A ṽ^T


def _unwrap(fn):
    """``fn`` without its Independent / Expanded / Masked layers (not a transform's base)."""
    while isinstance(fn, (dist.Independent, dist.ExpandedDistribution, dist.MaskedDistribution)):
        fn = fn.base_dist
    return fn


_ROLES = {"inducing": "V", "conditional": "B", "latent": "D"}


class _ReadLayers(Messenger):
    """Run the model at the guide's point values, reading its latent layers off their sites.

    Every latent site of the model is given a value: a layer's V its inducing
    means ṽ (the parameter ``{prefix}_{V}_loc``), B and D the mean ``A ṽ^T``,
    any other site its point mass (``{prefix}_{name}_loc``). From the sites'
    laws it records each layer's ``K_WW`` (V's prior), ``A`` and B's scale (a
    :class:`~dgpirl_ppl.distributions.GPConditional`) and lambda (D's noise),
    so the guide builds q(B) = p(B | V, X) from the model's own layer,
    whatever its kernel. The layers are those ``structure`` declares, or (when
    it is ``None``) those the blocks mark on their sites. ṽ starts at the V
    site's declared start in the program's starts run (``program.starts()``),
    a prior draw where it declares none.
    """

    def __init__(self, prefix: str, structure: Structure | None, program: Any):
        super().__init__()
        self.prefix, self.structure, self.program = prefix, structure, program
        self.roles = {}
        for layer in structure.layers if structure is not None else ():
            for role, name in zip(
                "VBD", (layer.inducing, layer.conditional, layer.latent), strict=True
            ):
                self.roles[name] = (role, layer, structure.state_plate)
        self.layers: dict[str, _Layer] = {}  # by V's name
        self.found: list[LatentLayer] = []  # the layers met, in order
        self.points: dict[str, tuple[jax.Array, Any]] = {}  # name -> (value, prior)
        self.order: list[str] = []  # point masses and layers (by V's name), as sampled
        self.infer: dict[str, dict] = {}  # the model's blocks' marks, by site

    def layer(self, layer: LatentLayer) -> _Layer:
        lay = self.layers.get(layer.inducing)
        if lay is None or lay.lam is None:
            raise TypeError(
                f"PaperGuide: the model declares a latent layer with sites {layer.inducing}/"
                f"{layer.conditional}/{layer.latent} but did not sample all three"
            )
        return lay

    def _role(self, msg):
        if self.structure is not None:
            return self.roles.get(msg["name"], (None, None, None))
        mark = mark_of(msg)
        role = _ROLES.get(mark.get("role"))
        if role is None:
            return None, None, None
        return role, mark["layer"], mark.get("plate", STATE_PLATE)

    def process_message(self, msg):
        if msg["type"] != "sample" or msg["is_observed"] or msg["value"] is not None:
            return
        name, fn = msg["name"], msg["fn"]
        if mark_of(msg).get("role") == "demonstrations" or isinstance(_unwrap(fn), MaxEntIRL):
            # unobserved (the program run without data, as for prediction): nothing
            # of the guide's; a placeholder, the run is hidden and ends here. A
            # MaxEntIRL site written by hand is demonstrations too.
            msg["value"] = jnp.zeros(fn.shape(), jnp.int32)
            return
        role, layer, plate = self._role(msg)
        if MARK in msg["infer"]:
            self.infer[name] = {MARK: msg["infer"][MARK]}
        if role is None:
            msg["value"] = self._point(name, fn)
            return
        base = _unwrap(fn)
        if role == "V":
            L = getattr(base, "scale_tril", None)  # (..., K, K): one factor for every row?
            if isinstance(base, dist.MultivariateNormal) and all(d == 1 for d in L.shape[:-2]):
                L = L.reshape(L.shape[-2:])
            else:
                raise TypeError(
                    f"PaperGuide: the prior of {name!r} must be rows N(0, K_WW) sharing one "
                    f"(K, K) factor (dgpirl_ppl.models.inducing_prior); got {type(base).__name__}"
                )
            init = msg["infer"].get("init")  # a hand-written layer's start of ṽ
            if init is not None:
                init_fn = functools.partial(_declared_init, init, L.dtype)
            elif mark_of(msg).get("start") is not None:
                init_fn = functools.partial(self._declared_start, name, L.dtype)
            else:
                init_fn = functools.partial(_prior_draw, fn)
            v_loc = numpyro.param(f"{self.prefix}_{name}_loc", init_fn)
            self.layers[name] = _Layer(v_loc, L, plate)
            self.found.append(layer)
            self.order.append(name)
            msg["value"] = v_loc
            return
        lay = self.layers.get(layer.inducing)
        if lay is None:
            raise TypeError(
                f"PaperGuide: {name!r} is sampled before its layer's {layer.inducing!r}"
            )
        if role == "B":
            if not isinstance(base, GPConditional) or base.A is None:
                raise TypeError(
                    f"PaperGuide reads each latent layer's A off its conditional site, so "
                    f"{name!r} must be a dgpirl_ppl.distributions.GPConditional.project (as "
                    f"dgpirl_ppl.models.latent_layer builds it); got {type(base).__name__}"
                )
            lay.A, lay.scale, lay.d_mean = base.A, base.scale, base.A @ lay.v_loc.T
        elif lay.d_mean is None:
            raise TypeError(f"PaperGuide: {name!r} is sampled before {layer.conditional!r}")
        else:
            scale = getattr(base, "scale", None)
            if not isinstance(base, dist.Normal) or jnp.size(scale) != 1:
                raise TypeError(
                    f"PaperGuide: {name!r} must be N({layer.conditional}, 1/lambda) with one "
                    f"lambda for the layer; got {type(base).__name__}"
                )
            lay.lam = jnp.reshape(scale, ()) ** -2
        msg["value"] = jnp.broadcast_to(lay.d_mean, fn.shape())

    def _declared_start(self, name, dtype, _key):
        """ṽ's start: the V site's value in the program's starts run."""
        return jnp.asarray(self.program.starts().values[name], dtype)

    def _point(self, name, fn) -> jax.Array:
        if fn.support.is_discrete:
            raise TypeError(
                f"PaperGuide has no point mass for the discrete site {name!r}; marginalise it "
                "out of the model (e.g. numpyro.contrib.funsor's enumeration) or condition on it"
            )
        loc = numpyro.param(
            f"{self.prefix}_{name}_loc", lambda _key: prior_point(fn), constraint=fn.support
        )
        self.points[name] = (loc, fn)
        self.order.append(name)
        return loc


def _prior_draw(fn, key):
    return fn.sample(key)


def _declared_init(init, dtype, _key):
    return jnp.asarray(init() if callable(init) else init, dtype)
