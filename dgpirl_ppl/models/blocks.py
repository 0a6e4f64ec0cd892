"""The pieces of a reward model, as parts of a NumPyro program, with the paper's defaults.

:func:`~dgpirl_ppl.models.dgpirl` is these blocks and nothing else; a
variant is the same blocks with other inputs, kernels, layers or extra sites::

    def my_dgp(features, mdp, demos=None):
        idx = inducing_states(features, demos)             # the demonstrated states, topped up
        D = latent_layer(1, features, 2, inducing=idx, kernel=gp.ARDMatern52)
        r = reward_gp(jnp.concatenate([D, features], -1), inducing=idx)
        observe_demonstrations(r, mdp, demos)

* :func:`latent_layer`: one latent layer (the paper's eq. 5), sites V, B, D;
* :func:`reward_gp`: the reward GP on its inputs, site f and the deterministic reward;
* :func:`observe_demonstrations`: the demonstrations' MaxEnt-IRL likelihood (site
  ``"demos"`` in the plate ``"demonstrations"``), optionally at a rationality;
* :func:`inducing_states`: the states whose inputs become inducing inputs;
* :func:`~dgpirl_ppl.models.frozen_param`: a parameter fixed at its first value.

State-action rewards: every block takes (S, A, d) inputs as well as (S, d)
ones. A GP on state-action inputs is a GP over the S * A state-action points:
the inputs are flattened to (S * A, d) rows (row ``s * A + a`` the pair
(s, a)), the layer's per-point sites B and D then have S * A rows in the plate
``plate`` (still named ``"states"``: it is the plate over the points the reward
is defined on, whatever they are, so the inference code that reads a
program's :class:`~dgpirl_ppl.models.Structure` needs nothing new), and
what a block returns is given back its leading shape: D (S, A, m), the reward
(S, A) (the deterministic reward site too). :func:`inducing_states` of (S, A,
F) features chooses among the pairs (the demonstrated pairs, topped up at
random; indices into the S * A flattened points). So the program above runs
unchanged on (S, A, F) features (concatenating on the last axis).

Defaults are ``dgpirl``'s, computed from the values a block's inputs have
when its parameters are created (:mod:`~dgpirl_ppl.models.starts`): inducing
inputs at the inducing states (fixed for layer 1, learned above it and for
the reward GP), the squared-exponential kernel with the toolkit's noise term
and the authors' hyperparameters (inverse squared lengthscales 10 / range^2,
the largest input variance), lambda = 50 / var of the layer's start, and ṽ
started at the PCA coordinates of the inputs. Each block marks its sites
(their role, layer and start), so a program made of blocks needs no
:class:`~dgpirl_ppl.models.Structure`: the inference code reads it from a
trace.
"""

from __future__ import annotations

import functools
import numbers
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from .. import gp
from ..distributions import GPConditional, MultivariateNormal, Normal
from .common import (
    check_inducing_count,
    concrete,
    feature_points,
    frozen_param,
    lognormal_site,
    observe_demonstrations,
)
from .inducing import InducingStates, _indices, _padding, _rows, inducing_prior, inducing_states
from .kernels import make_kernel
from .setup import latent_init
from .starts import MARK, in_starts_run
from .structure import STATE_PLATE, LatentLayer

__all__ = [
    "latent_layer",
    "reward_gp",
    "observe_demonstrations",
    "inducing_states",
    "InducingStates",
    "inducing_prior",
    "frozen_param",
]

INITS = ("pca", "prior")


# -- starts -------------------------------------------------------------------------
class _LayerStart:
    """A latent layer's declared start (computed once, when asked): D0 (S, m), the
    PCA coordinates of the inputs (:func:`~dgpirl_ppl.models.setup.latent_init`)."""

    def __init__(self, inputs: Any, width: int, seed: int):
        self.inputs, self.width, self.seed = inputs, width, seed

    @functools.cached_property
    def latent(self) -> Any:
        x = concrete(self.inputs)
        if x is not None:
            return latent_init(x, self.width, self.seed)
        return _traced_pca(jnp.asarray(self.inputs), self.width)

    def inducing(self, inducing: Any, inducing_size: int | None, dtype: Any) -> jax.Array:
        """(m, K + pad) ṽ's start: the PCA coordinates of the inducing states, 0 at inert ones."""
        idx = _indices(inducing)
        pad = _padding(idx, inducing_size)
        D0 = self.latent
        if isinstance(D0, np.ndarray):
            v = D0[idx].T
            return jnp.asarray(np.concatenate([v, np.zeros((v.shape[0], pad))], 1), dtype)
        v = D0[jnp.asarray(idx)].T
        return jnp.concatenate([v, jnp.zeros((v.shape[0], pad), v.dtype)], 1).astype(dtype)


def _traced_pca(h: jax.Array, width: int) -> jax.Array:
    """The PCA start of traced inputs (shapes and a plausible value; concrete inputs
    take :func:`latent_init`'s numpy path): zero columns past the inputs' dimension."""
    z = (h - h.mean(0)) / jnp.where(h.std(0) > 0, h.std(0), 1.0)
    _, _, vt = jnp.linalg.svd(z, full_matrices=False)
    k = min(width, vt.shape[0])
    scores = z @ vt[:k].T
    return jnp.concatenate([scores, jnp.zeros((h.shape[0], width - k), h.dtype)], 1)


# -- layers -------------------------------------------------------------------------
def _layer_sites(sites: Any) -> tuple[LatentLayer, str, int | None]:
    """The layer's site names, the prefix of its parameters and its number (or None)."""
    if isinstance(sites, LatentLayer):
        for l in range(64):
            if LatentLayer.numbered(l) == sites:
                return sites, _prefix(l + 1), l + 1
        return sites, f"{sites.inducing}_", None
    if isinstance(sites, bool) or not isinstance(sites, numbers.Integral) or sites < 1:
        raise ValueError(
            f"sites must be a LatentLayer or a layer number k >= 1 (1: V, B, D; k: Vk, Bk, Dk); "
            f"got {sites!r}"
        )
    return LatentLayer.numbered(int(sites) - 1), _prefix(int(sites)), int(sites)


def _prefix(k: int) -> str:
    return "" if k == 1 else f"layer{k}_"


def _points(inputs: Any, name: str) -> tuple[Any, tuple[int, ...]]:
    """The inputs as the (P, d) rows of the GP's points and the leading shape its
    outputs are given back: (S,) for (S, d) inputs (as given), (S, A) for
    (S, A, d) state-action inputs (flattened, row ``s * A + a`` the pair (s, a))."""
    shape = tuple(np.shape(inputs))
    if len(shape) not in (2, 3) or shape[-1] < 1:
        raise ValueError(f"{name} must have shape (S, d) or (S, A, d) with d >= 1; got {shape}")
    return feature_points(inputs), shape[:-1]


def _lead(value: jax.Array, lead: tuple[int, ...]) -> jax.Array:
    """A per-point output (P, ...) given back the inputs' leading shape (S, A, ...)."""
    return value if len(lead) == 1 else value.reshape(lead + value.shape[1:])


def _check_inputs(inputs: Any, name: str) -> jax.Array:
    x = jnp.asarray(inputs)
    if x.ndim != 2 or x.shape[1] < 1:
        raise ValueError(f"{name} must have shape (S, d) or (S, A, d) with d >= 1; got {x.shape}")
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def _one_of(inducing: Any, given: Any, name: str, block_name: str) -> None:
    if (inducing is None) == (given is None):
        raise ValueError(
            f"{block_name}: give exactly one of inducing= ((K,) state indices, e.g. "
            f"inducing_states(features, demos)) and {name}= ((K, d) inducing inputs)"
        )


def _check_factor(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value > 0:
        raise ValueError(f"{name} must be a positive number; got {value!r}")
    return float(value)


def latent_layer(
    sites: LatentLayer | int,
    inputs: Any,
    width: int,
    *,
    inducing: Any = None,
    W: Any = None,
    kernel: Any = None,
    lam: Any = None,
    init: Any = "pca",
    plate: str = STATE_PLATE,
    learn_inducing: bool | None = None,
    learn_kernel: bool = False,
    noise: bool = True,
    lengthscale_factor: float = 10.0,
    lambda_factor: float = 50.0,
    inducing_size: int | None = None,
    seed: int | None = None,
) -> jax.Array:
    """One deep-GP latent layer on ``inputs`` (S, d); returns its D (S, width).

    On state-action inputs (S, A, d) the layer is one on the S * A
    state-action points (flattened, row ``s * A + a``; B and D have S * A
    rows in ``plate``) and returns D as (S, A, width).

    .. math::

        v^m \\sim N(0, K_{WW}), \\quad
        b^m | v^m \\sim N(A v^m, \\Sigma_B + \\epsilon), \\quad
        d^m | b^m \\sim N(b^m, \\lambda^{-1} I)

    with ``A = K_hW K_WW^-1`` and the FITC diagonal ``Sigma_B``: sites
    ``sites.inducing`` (width, K), and ``sites.conditional`` and
    ``sites.latent`` (S, width) inside the plate ``plate``.

    Args:
        sites: a :class:`~dgpirl_ppl.models.LatentLayer`, or a layer number
            k: 1 gives the sites ``"V", "B", "D"``, k the sites ``"Vk", "Bk",
            "Dk"`` (``dgpirl``'s names). The layer's parameters are named
            ``W``, ``kernel_*``, ``lambda_default`` for layer 1,
            ``layer{k}_W``, ... for layer k, ``{V}_W``, ... for named sites.
        inputs: (S, d) the layer's inputs (the features, or a layer's D), or
            (S, A, d) state-action inputs.
        width: m, the number of latent dimensions.
        inducing: (K,) state indices (e.g. :func:`inducing_states`; for
            state-action inputs indices ``s * A + a`` into the S * A pairs):
            the inducing inputs W are the inputs at these points when the
            parameters are created.
        W: (K, d) inducing inputs instead, the same on every world (a constant or a
            :func:`~dgpirl_ppl.models.frozen_param`). Exactly one of ``inducing``, ``W``.
        kernel: a kernel instance (``kernel(x1, x2)``, ``.gram``, ``.diag``,
            a scalar ``.variance``), or a kernel class built with the
            data-driven defaults of the inputs (e.g. ``gp.ARDMatern52``);
            default ``dgpirl``'s squared exponential with the toolkit's noise term.
        lam: the precision of D given B: a number or array, ``"learned"``
            (a log-normal site ``{prefix}lambda`` centred on the default), or
            ``None``: ``lambda_factor / var(D0)`` of the layer's start D0.
        init: where inference starts ṽ (the V site's declared start):
            ``"pca"`` (``dgpirl``'s: the PCA coordinates D0 of the inputs at
            the inducing states, zero-padded past the inputs' rank by small
            random columns), ``"prior"`` (no declared start: a prior draw for
            PaperGuide, the init strategy's fallback otherwise), a (width, K)
            array, or a function of no arguments returning one.
        plate: the plate over the points (states, or the S * A state-action
            pairs of state-action inputs).
        learn_inducing: whether W (from ``inducing``) is fitted; default: fixed
            for layer 1 (a subset of the features, as in the paper), fitted
            for deeper layers, whose inputs move.
        learn_kernel: the default kernel's variance and inverse squared
            lengthscales as log-normal sites centred on their defaults.
        noise: the default squared exponential's toolkit noise term.
        lengthscale_factor: the default inverse squared lengthscales are
            ``lengthscale_factor / range^2`` of the inputs.
        lambda_factor: the default lambda's numerator.
        inducing_size: pad the inducing set to this many points with inert
            ones no state's kernel reaches (one shape for many problems).
        seed: seed of the PCA start's random columns (default: k - 1 for
            layer k, ``dgpirl``'s, 0 for named sites).

    Returns:
        (S, width) D ((S, A, width) for state-action inputs).

    B's law is a :class:`~dgpirl_ppl.distributions.GPConditional`, which keeps
    ``A``: :class:`~dgpirl_ppl.inference.PaperGuide` reads the layer off
    these three sites, so a layer with any kernel keeps the paper's family.
    """
    layer, prefix, number = _layer_sites(sites)
    if isinstance(width, bool) or not isinstance(width, numbers.Integral) or width < 1:
        raise ValueError(f"width must be a positive integer; got {width!r}")
    inputs, lead = _points(inputs, "inputs")
    x = _check_inputs(inputs, "inputs")
    _one_of(inducing, W, "W", "latent_layer")
    if not (isinstance(init, str) and init in INITS) and not (
        callable(init) or isinstance(init, np.ndarray | jax.Array)
    ):
        raise ValueError(f"init must be one of {INITS}, an array or a function; got {init!r}")
    if isinstance(lam, str) and lam != "learned":
        raise ValueError(f"lam must be a number, an array, 'learned' or None; got {lam!r}")
    lambda_factor = _check_factor("lambda_factor", lambda_factor)
    lengthscale_factor = _check_factor("lengthscale_factor", lengthscale_factor)
    width, dtype = int(width), x.dtype
    seed = (number - 1 if number else 0) if seed is None else int(seed)
    start = _LayerStart(inputs, width, seed)

    # The parameters, in dgpirl's order: W, the kernel, lambda.
    if W is None:
        learn = (number is not None and number > 1) if learn_inducing is None else learn_inducing

        def W_init(_key):
            return _rows(inputs, inducing, inducing_size, dtype)

        W = (numpyro.param if learn else frozen_param)(f"{prefix}W", W_init)
    W = jnp.asarray(W)
    kern = make_kernel(
        prefix, kernel, inputs, dtype, learn=learn_kernel, noise=noise,
        lengthscale_factor=lengthscale_factor,
    )  # fmt: skip
    if lam is None or isinstance(lam, str):

        def lam_init(_key):
            D0 = start.latent
            var = np.var(D0) if isinstance(D0, np.ndarray) else jnp.var(D0)
            return jnp.asarray(lambda_factor / var, dtype)

        lam0 = frozen_param(f"{prefix}lambda_default", lam_init)
        lam = lam0 if lam is None else lognormal_site(f"{prefix}lambda", lam0, 0)
    lam = jnp.asarray(lam, dtype)

    # The declared starts: ṽ at the PCA coordinates of the inducing states, B and D at D0.
    if isinstance(init, str) and init == "pca":
        if inducing is not None:
            v_start = functools.partial(start.inducing, inducing, inducing_size, dtype)
        else:
            v_start = functools.partial(_project, start, W, dtype)
        d_start = functools.partial(getattr, start, "latent")
    elif isinstance(init, str):  # "prior"
        v_start = d_start = None
    else:
        v_start, d_start = (init if callable(init) else (lambda: init)), None

    def mark(role, start_fn):
        return {MARK: {"role": role, "layer": layer, "plate": plate, "start": start_fn}}

    infer_v = mark("inducing", v_start)
    if in_starts_run() and d_start is not None and v_start is not None:
        # the starts run: the sites at their starts, no algebra
        K = W.shape[0]
        numpyro.sample(
            layer.inducing, dist.Delta(jnp.zeros((width, K), dtype), event_dim=2), infer=infer_v
        )
        with numpyro.plate(plate, x.shape[0], dim=-1):
            # placeholders with a loc and scale (a reparameterisation may rewrite them)
            zeros = Normal(jnp.zeros((x.shape[0], width), dtype), 1.0).to_event(1)
            infer_b, infer_d = mark("conditional", d_start), mark("latent", d_start)
            numpyro.sample(layer.conditional, zeros, infer=infer_b)
            return _lead(numpyro.sample(layer.latent, zeros, infer=infer_d), lead)
    mom = gp.layer_moments(x, W, kern)
    V = numpyro.sample(layer.inducing, inducing_prior(mom.L_WW, width), infer=infer_v)
    check_inducing_count(V, W, "W", layer.inducing)
    with numpyro.plate(plate, x.shape[0], dim=-1):
        scale = gp.fitc_scale(mom.sigma_b, kern.variance)
        B = numpyro.sample(
            layer.conditional,
            GPConditional.project(mom.A, V, scale).to_event(1),
            infer=mark("conditional", d_start),
        )
        D = numpyro.sample(
            layer.latent,
            Normal(B, jax.lax.rsqrt(lam)).to_event(1),
            infer=mark("latent", d_start),
        )
    return _lead(D, lead)


def _project(start: _LayerStart, W: jax.Array, dtype: Any) -> jax.Array:
    """ṽ's start for explicit inducing inputs W: W's coordinates on the inputs' principal
    axes (least squares of the PCA start D0 on the inputs, evaluated at W)."""
    x = concrete(start.inputs)
    D0 = start.latent
    if x is None or not isinstance(D0, np.ndarray):
        xs, D0 = jnp.asarray(start.inputs), jnp.asarray(D0)
        design = jnp.concatenate([xs, jnp.ones((xs.shape[0], 1), xs.dtype)], 1)
        coef = jnp.linalg.lstsq(design, D0)[0]
        Wd = jnp.concatenate([W, jnp.ones((W.shape[0], 1), W.dtype)], 1)
        return (Wd @ coef).T.astype(dtype)
    design = np.concatenate([x, np.ones((x.shape[0], 1))], 1)
    coef = np.linalg.lstsq(design, D0, rcond=None)[0]
    Wn = np.asarray(W, np.float64)
    return jnp.asarray((np.concatenate([Wn, np.ones((Wn.shape[0], 1))], 1) @ coef).T, dtype)


def reward_gp(
    inputs: Any,
    *,
    inducing: Any = None,
    Z: Any = None,
    kernel: Any = None,
    site: str = "f",
    reward: str = "reward",
    learn_inducing: bool = True,
    learn_kernel: bool = False,
    noise: bool = True,
    lengthscale_factor: float = 10.0,
    inducing_size: int | None = None,
    variance_factor: float = 1.0,
) -> jax.Array:
    """The reward GP on ``inputs`` (S, d): ``f ~ N(0, K_ZZ)``, ``r = K_hZ K_ZZ^-1 f`` (S,).

    On state-action inputs (S, A, d) it is the GP over the S * A state-action
    points (flattened, row ``s * A + a``) and the reward, returned and recorded
    at the site ``reward``, is (S, A).

    Args:
        inputs: (S, d) the reward GP's inputs (the last latent layer's D,
            the features, or both side by side), or (S, A, d) state-action inputs.
        inducing: (K_r,) state indices (e.g. :func:`inducing_states`; pair
            indices ``s * A + a`` for state-action inputs): the
            inducing inputs Z are the inputs at these points when the
            parameters are created (``dgpirl``: the last layer's PCA start there).
        Z: (K_r, d) inducing inputs instead, the same on every world (as ``W``). One of the two.
        kernel: as for :func:`latent_layer` (a kernel instance or class);
            default ``dgpirl``'s squared exponential.
        site: the name of the inducing outputs' site; the parameters are
            named ``Z``, ``reward_kernel_*`` for ``"f"``, ``{site}_Z``,
            ``{site}_kernel_*`` otherwise.
        reward: the name of the deterministic reward site.
        learn_inducing: whether Z (from ``inducing``) is fitted (default, as
            ``dgpirl`` on one latent layer) or fixed (as on more).
        learn_kernel: the default kernel's variance and inverse squared
            lengthscales as log-normal sites centred on their defaults, as
            for :func:`latent_layer`.
        noise: the default squared exponential's toolkit noise term.
        lengthscale_factor: the default inverse squared lengthscales are
            ``lengthscale_factor / range^2`` of the inputs.
        inducing_size: pad the inducing set to this many points with inert
            ones no state's kernel reaches (one shape for many problems), as
            for :func:`latent_layer`.
        variance_factor: the default kernel's variance is ``variance_factor``
            times the largest variance of the inputs (default 1, the authors';
            ``dgpirl`` passes its ``reward_variance_factor``).

    Returns:
        (S,) the reward ((S, A) for state-action inputs).
    """
    inputs, lead = _points(inputs, "inputs")
    x = _check_inputs(inputs, "inputs")
    _one_of(inducing, Z, "Z", "reward_gp")
    lengthscale_factor = _check_factor("lengthscale_factor", lengthscale_factor)
    variance_factor = _check_factor("variance_factor", variance_factor)
    dtype = x.dtype
    z_name, prefix = ("Z", "reward_") if site == "f" else (f"{site}_Z", f"{site}_")
    if Z is None:

        def Z_init(_key):
            return _rows(inputs, inducing, inducing_size, dtype)

        Z = (numpyro.param if learn_inducing else frozen_param)(z_name, Z_init)
    Z = jnp.asarray(Z)
    kern = make_kernel(
        prefix, kernel, inputs, dtype, learn=learn_kernel, noise=noise,
        lengthscale_factor=lengthscale_factor, variance_factor=variance_factor,
    )  # fmt: skip
    K = Z.shape[0]
    infer = {MARK: {"role": "reward_inducing", "reward": reward, "start": None}}
    if in_starts_run():
        numpyro.sample(site, dist.Delta(jnp.zeros(K, dtype), event_dim=1), infer=infer)
        return numpyro.deterministic(reward, jnp.zeros(lead, dtype))
    L_ZZ, K_hZ = gp.dtc_factors(x, Z, kern)
    f = numpyro.sample(site, MultivariateNormal(jnp.zeros(K, dtype), scale_tril=L_ZZ), infer=infer)
    check_inducing_count(f, Z, "Z", site)
    return numpyro.deterministic(reward, _lead(gp.dtc_mean(K_hZ, L_ZZ, f), lead))
