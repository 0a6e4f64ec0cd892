"""DGP-IRL (Jin, Damianou, Abbeel & Spanos, UAI 2017) as a NumPyro program, any depth.

Two layers (``layers=(m1,)``), in the paper's notation (eq. 5):

.. math::

    v^m &\\sim N(0, K_{WW}),                     & \\text{site "V": (m1, K)}\\\\
    b^m | v^m &\\sim N(A v^m, \\Sigma_B),          & \\text{site "B": (S, m1)}\\\\
    d^m | b^m &\\sim N(b^m, \\lambda^{-1} I),      & \\text{site "D": (S, m1)}\\\\
    f &\\sim N(0, K_{ZZ}),                       & \\text{site "f": (K_r,)}\\\\
    r &= K_{DZ} K_{ZZ}^{-1} f,                  & \\text{deterministic "reward": (S,)}

with ``A = K_XW K_WW^-1`` and the FITC diagonal ``Sigma_B = diag(K_XX - K_XW
K_WW^-1 K_WX)``, then the MaxEnt-IRL likelihood of the demonstrations. ``V``
holds ``v^m`` as its rows (the paper's V transposed). A deeper stack
``layers=(m1, m2, ...)`` repeats the latent layer on top of the previous D:
sites ``"V2", "B2", "D2"``, ... whose inducing inputs ``W2`` live in the
previous latent space and are learned.

Fixed by default at the authors' data-driven values (kept as untrained
parameters so transfer reuses them): the inducing inputs W (a subset of the
training features), every kernel's hyperparameters (inverse squared
lengthscales 10/range^2, variance = the largest input variance, toolkit noise),
and lambda = 50 / var(D_init). ``learn_kernel=True`` / ``learn_lambda=True``
make them latent with log-normal priors centred on those values (scale 1 in
log space) -- a prior is what keeps ``log N(f|0, K_ZZ)`` from collapsing the
kernel (docs/design.md, pitfall 2).

The same structure functions serve :class:`~dgpirl_ppl.inference.PaperGuide`,
which mirrors this program with the paper's variational family.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from .. import gp
from ._common import check_demos, check_features, concrete, frozen_param, observe_demonstrations
from .setup import check_layers, check_num_inducing, choose_inducing, latent_init

__all__ = ["dgpirl", "DGPConfig", "configure", "layer_sites"]


@dataclasses.dataclass(frozen=True, eq=False)
class DGPConfig:
    """Validated arguments of :func:`dgpirl`, shared with its guides."""

    X: jax.Array
    X_np: np.ndarray | None  # the same features, concrete, for initial values
    mdp: Any
    demos: Any
    layers: tuple[int, ...]
    num_inducing: int
    inducing: Any
    input_connected: bool
    learn_kernel: bool
    learn_lambda: bool
    noise: bool
    lambda_factor: float
    seed: int
    num_demos: int | None
    length: int | None

    @property
    def init_features(self) -> np.ndarray:
        self.init  # noqa: B018  (raises the explanatory error when traced)
        return self.X_np

    @property
    def num_states(self) -> int:
        return int(self.X.shape[0])

    @functools.cached_property
    def init(self) -> _Init:
        """Data-driven initial values (numpy; computed on first use only)."""
        if self.X_np is None:
            raise ValueError(
                "dgpirl's parameters are initialised from concrete features; pass the "
                "fitted params (e.g. Predictive(..., params=fit.params)) when features are traced"
            )
        X = self.X_np
        idx = choose_inducing(X, self.demos, self.num_inducing, self.inducing, self.seed)
        latents, h = [], X
        for l, m in enumerate(self.layers):
            h = latent_init(h, m, self.seed + l)
            latents.append(h)
        top = np.concatenate([h, X], 1) if self.input_connected else h
        return _Init(idx, latents, top)


class _Init(NamedTuple):
    inducing: np.ndarray  # (K,) state indices
    latents: list  # (S, m_l) initial D of every layer
    reward_inputs: np.ndarray  # (S, m_L [+ F]) initial inputs of the reward GP


class Kernel(NamedTuple):
    variance: jax.Array
    inv_lengthscales: jax.Array
    noise_var: jax.Array


class LayerHyper(NamedTuple):
    W: jax.Array  # (K, d_in) inducing inputs
    kernel: Kernel
    lam: jax.Array  # noise precision of D given B


class LayerMoments(NamedTuple):
    L_WW: jax.Array  # (K, K) Cholesky factor of K_WW
    A: jax.Array  # (S, K) K_XW K_WW^-1
    sigma_b: jax.Array  # (S,) FITC diagonal


def configure(
    features: Any,
    mdp: Any,
    demos: Any = None,
    *,
    layers: Any = (2,),
    num_inducing: int | None = None,
    inducing: Any = None,
    input_connected: bool = False,
    learn_kernel: bool = False,
    learn_lambda: bool = False,
    noise: bool = True,
    lambda_factor: float = 50.0,
    seed: int = 0,
    num_demos: int | None = None,
    length: int | None = None,
) -> DGPConfig:
    """Validate :func:`dgpirl`'s arguments (eagerly, before any compilation)."""
    X = check_features(features, mdp)
    demos = check_demos(demos, mdp)
    layers = check_layers(layers)
    num_inducing = check_num_inducing(num_inducing, inducing, X.shape[0])
    if not lambda_factor > 0:
        raise ValueError(f"lambda_factor must be positive; got {lambda_factor}")
    return DGPConfig(
        X, concrete(features), mdp, demos, layers, num_inducing, inducing, bool(input_connected),
        bool(learn_kernel), bool(learn_lambda), bool(noise), float(lambda_factor), int(seed),
        num_demos, length,
    )  # fmt: skip


def layer_sites(l: int) -> tuple[str, str, str]:
    """Site names of latent layer ``l`` (0-based): ("V", "B", "D"), ("V2", "B2", "D2"), ..."""
    tag = "" if l == 0 else str(l + 1)
    return f"V{tag}", f"B{tag}", f"D{tag}"


def _prefix(l: int | None) -> str:
    return "reward_" if l is None else ("" if l == 0 else f"layer{l + 1}_")


def _latent(name: str, default: jax.Array, event_dim: int, role: str) -> jax.Array:
    """A learned positive hyperparameter: log-normal prior (model) or a point mass (guide)."""
    if role == "model":
        d = dist.LogNormal(jnp.log(jnp.maximum(default, 1e-12)), 1.0)
        return numpyro.sample(name, d.to_event(event_dim) if event_dim else d)
    loc = numpyro.param(f"paper_{name}_loc", default, constraint=dist.constraints.positive)
    return numpyro.sample(name, dist.Delta(loc, event_dim=event_dim))


def _kernel(cfg: DGPConfig, prefix: str, inputs_init, role: str) -> Kernel:
    """Kernel hyperparameters of one GP: fixed defaults, or latent when learned."""

    def default(field):
        return lambda _key: getattr(
            gp.default_hyperparameters(jnp.asarray(inputs_init(), cfg.X.dtype)), field
        )

    var0 = frozen_param(f"{prefix}kernel_variance_default", default("variance"))
    ils0 = frozen_param(f"{prefix}kernel_inv_lengthscales_default", default("inv_lengthscales"))
    noise = (
        frozen_param(f"{prefix}kernel_noise_default", default("noise_var"))
        if cfg.noise
        else jnp.zeros((), var0.dtype)
    )
    if not cfg.learn_kernel:
        return Kernel(var0, ils0, noise)
    var = _latent(f"{prefix}kernel_variance", var0, 0, role)
    ils = _latent(f"{prefix}kernel_inv_lengthscales", ils0, 1, role)
    return Kernel(var, ils, noise)


def layer_hyperparameters(cfg: DGPConfig, l: int, role: str = "model") -> LayerHyper:
    """W, kernel and lambda of latent layer ``l``, as parameters or latent sites."""
    prefix = _prefix(l)

    def inputs_init():
        return cfg.init_features if l == 0 else cfg.init.latents[l - 1]

    def W_init(_key):
        return jnp.asarray(inputs_init()[cfg.init.inducing], cfg.X.dtype)

    # The first layer's W is a subset of X (fixed, as in the paper); deeper
    # layers' inducing inputs live in the previous latent space and are learned.
    W = frozen_param("W", W_init) if l == 0 else numpyro.param(f"{prefix}W", W_init)
    kernel = _kernel(cfg, prefix, inputs_init, role)

    def lam_init(_key):
        return jnp.asarray(cfg.lambda_factor / np.var(cfg.init.latents[l]), cfg.X.dtype)

    lam0 = frozen_param(f"{prefix}lambda_default", lam_init)
    lam = _latent(f"{prefix}lambda", lam0, 0, role) if cfg.learn_lambda else lam0
    return LayerHyper(W, kernel, lam)


def reward_hyperparameters(cfg: DGPConfig, role: str = "model") -> tuple[jax.Array, Kernel]:
    """The reward GP's inducing inputs Z (learned) and kernel."""

    def Z_init(_key):
        return jnp.asarray(cfg.init.reward_inputs[cfg.init.inducing], cfg.X.dtype)

    Z = numpyro.param("Z", Z_init)
    return Z, _kernel(cfg, "reward_", lambda: cfg.init.reward_inputs, role)


def layer_moments(h: jax.Array, hyper: LayerHyper) -> LayerMoments:
    """``L_WW``, ``A = K_hW K_WW^-1`` and the FITC diagonal for inputs ``h`` (S, d_in)."""
    k = hyper.kernel
    K_WW = gp.ard_se_gram(hyper.W, k.variance, k.inv_lengthscales, noise_var=k.noise_var)
    L_WW = gp.cholesky(gp.add_jitter(K_WW, k.variance))
    K_hW = gp.ard_se(h, hyper.W, k.variance, k.inv_lengthscales, noise_var=k.noise_var)
    A = gp.conditional_mean_matrix(K_hW, L_WW)
    sigma_b = gp.fitc_diagonal(gp.ard_se_diag(h, k.variance), K_hW, L_WW)
    return LayerMoments(L_WW, A, sigma_b)


def inducing_prior(L_WW: jax.Array, width: int) -> dist.Distribution:
    """p(V): ``width`` independent N(0, K_WW) rows, event shape (width, K)."""
    K = L_WW.shape[0]
    loc = jnp.zeros((width, K), L_WW.dtype)
    # The factor stays (K, K): broadcasting it to (width, K, K) would make every
    # log density a batched LAPACK call (see DESIGN-NOTES.md on jaxlib 0.10).
    return dist.MultivariateNormal(loc, scale_tril=L_WW).to_event(1)


def fitc_scale(sigma_b: jax.Array, variance: jax.Array) -> jax.Array:
    """(S, 1) standard deviations of B given V, floored at the jitter level."""
    return jnp.sqrt(sigma_b + gp.jitter(variance, sigma_b.dtype))[:, None]


def reward_from_latent(h: jax.Array, Z: jax.Array, kernel: Kernel):
    """``r = K_hZ K_ZZ^-1 f`` (DTC) and the Cholesky factor of K_ZZ."""
    K_ZZ = gp.ard_se_gram(Z, kernel.variance, kernel.inv_lengthscales, noise_var=kernel.noise_var)
    L_ZZ = gp.cholesky(gp.add_jitter(K_ZZ, kernel.variance))
    K_hZ = gp.ard_se(h, Z, kernel.variance, kernel.inv_lengthscales, noise_var=kernel.noise_var)
    return L_ZZ, K_hZ


def reward_inputs(cfg: DGPConfig, D: jax.Array) -> jax.Array:
    """The reward GP's inputs: the last latent layer, with X appended if input-connected."""
    return jnp.concatenate([D, cfg.X.astype(D.dtype)], 1) if cfg.input_connected else D


def dgpirl(features: Any, mdp: Any, demos: Any = None, **options: Any) -> None:
    """The DGP-IRL reward model (the paper's eq. 5), of any depth.

    Args:
        features: (S, F) state features X.
        mdp: the :class:`~dgpirl_ppl.mdp.TabularMDP`, or ``None`` for the
            reward alone (no demonstrations site; how a reward is predicted
            on new states).
        demos: demonstrations to condition on, or ``None`` to simulate them.
        layers: latent widths ``(m1,)`` (default ``(2,)``) or ``(m1, m2, ...)``.
        num_inducing: K, inducing states per layer: the demonstrated states
            topped up at random (the toolkit's "examplesplus"; every
            demonstrated state is kept, so K can exceed it). Default
            ``min(64, S)``.
        inducing: (K,) explicit inducing state indices instead.
        input_connected: append X to the last latent layer's D before the
            reward GP (the paper's input-connected option).
        learn_kernel: latent kernel hyperparameters with log-normal priors.
        learn_lambda: latent lambda with a log-normal prior.
        noise: use the toolkit's uniform-noise kernel variant (default True).
        lambda_factor: lambda = lambda_factor / var(D_init) (default 50).
        seed: seed of the random parts of the initialisation.
        num_demos, length: trajectory count and length when simulating.
    """
    cfg = configure(features, mdp, demos, **options)
    n = cfg.num_states
    h = cfg.X
    for l, m in enumerate(cfg.layers):
        name_v, name_b, name_d = layer_sites(l)
        hyper = layer_hyperparameters(cfg, l)
        mom = layer_moments(h, hyper)
        V = numpyro.sample(name_v, inducing_prior(mom.L_WW, m))
        with numpyro.plate("states", n, dim=-1):
            B = numpyro.sample(
                name_b,
                dist.Normal(mom.A @ V.T, fitc_scale(mom.sigma_b, hyper.kernel.variance)).to_event(
                    1
                ),
            )
            h = numpyro.sample(
                name_d,
                dist.Normal(B, jax.lax.rsqrt(hyper.lam)).to_event(1),
                infer={"paper_bound": {"noisy_copy_of": name_b}},
            )
    H = reward_inputs(cfg, h)
    Z, kernel = reward_hyperparameters(cfg)
    L_ZZ, K_hZ = reward_from_latent(H, Z, kernel)
    f = numpyro.sample(
        "f", dist.MultivariateNormal(jnp.zeros(Z.shape[0], H.dtype), scale_tril=L_ZZ)
    )
    r = gp.dtc_mean(K_hZ, L_ZZ, f)
    numpyro.deterministic("reward", r)
    observe_demonstrations(mdp, r, cfg.demos, cfg.num_demos, cfg.length)


# PaperGuide discovers the structure through this attribute.
dgpirl.paper_structure = "dgpirl"
# With mdp=None the program is the reward alone (predict_reward uses this).
dgpirl.predicts_without_mdp = True
