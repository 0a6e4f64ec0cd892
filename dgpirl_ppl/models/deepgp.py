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
lengthscales 10/range^2 of the kernel's initial inputs -- the factor 10 is
``latent_lengthscale_factor`` for the latent layers and
``reward_lengthscale_factor`` for the reward GP --, variance = the largest
input variance, toolkit noise), and lambda = 50 / var(D_init). ``learn_kernel=True`` / ``learn_lambda=True``
make them latent with log-normal priors centred on those values (scale 1 in
log space) -- a prior is what keeps ``log N(f|0, K_ZZ)`` from collapsing the
kernel (docs/design.md, pitfall 2).

The program's sites by role are declared in ``dgpirl.structure`` (a
:class:`~dgpirl_ppl.models.Structure` of the options), which
:class:`~dgpirl_ppl.inference.PaperGuide` reads to mirror this program with
the paper's variational family; it shares the hyperparameter functions below
(passing its own point mass for a learned hyperparameter) and the GP algebra of
:mod:`dgpirl_ppl.gp` (:func:`~dgpirl_ppl.gp.layer_moments`,
:func:`~dgpirl_ppl.gp.dtc_factors`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro

from .. import gp
from .blocks import latent_layer, reward_gp
from .common import (
    check_demos,
    check_features,
    check_planner_tol,
    concrete,
    frozen_param,
    lognormal_site,
    observe_demonstrations,
    se_kernel,
)
from .setup import check_layers, check_num_inducing, choose_inducing, latent_init
from .structure import LatentLayer, Structure

__all__ = ["dgpirl", "DGPConfig", "configure", "structure"]

#: Options that only choose the (then frozen) inducing states.
INIT_OPTIONS = frozenset({"inducing", "num_inducing", "inducing_size"})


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
    inducing_size: int | None
    input_connected: bool
    learn_kernel: bool
    learn_lambda: bool
    noise: bool
    lambda_factor: float
    latent_lengthscale_factor: float
    reward_lengthscale_factor: float
    seed: int
    num_demos: int | None
    length: int | None
    planner_tol: float | None = None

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
        size = len(idx) if self.inducing_size is None else self.inducing_size
        if size < len(idx):
            raise ValueError(
                f"inducing_size={size} is below the {len(idx)} inducing states chosen "
                "(every demonstrated state is kept); pad to at least that many"
            )
        latents, h = [], X
        for l, m in enumerate(self.layers):
            h = latent_init(h, m, self.seed + l)
            latents.append(h)
        top = np.concatenate([h, X], 1) if self.input_connected else h
        return _Init(idx, latents, top, size - len(idx))


class _Init(NamedTuple):
    inducing: np.ndarray  # (K,) state indices
    latents: list  # (S, m_l) initial D of every layer
    reward_inputs: np.ndarray  # (S, m_L [+ F]) initial inputs of the reward GP
    pad: int  # inert inducing points appended (inducing_size)

    def rows(self, inputs: np.ndarray, dtype: Any) -> jax.Array:
        """(K + pad, d) inducing inputs: ``inputs`` at the inducing states, then the
        inert points (see :func:`inert_points`)."""
        rows = np.concatenate([inputs[self.inducing], inert_points(inputs, self.pad)])
        return jnp.asarray(rows, dtype)

    def latent_start(self, l: int, dtype: Any) -> jax.Array:
        """(m_l, K + pad) where PaperGuide starts v~: the PCA coordinates, 0 at inert points."""
        v = self.latents[l][self.inducing].T
        return jnp.asarray(np.concatenate([v, np.zeros((v.shape[0], self.pad))], 1), dtype)


def inert_points(inputs: np.ndarray, num: int) -> np.ndarray:
    """(num, d) inducing inputs that no state's kernel reaches.

    Point j sits ``1000 (j + 1)`` input ranges beyond the inputs' maximum in
    every dimension: with the data-driven inverse squared lengthscales
    (10 / range^2) its covariance with every state and with every other point
    underflows to exactly 0, so its column of A = K_XW K_WW^-1 is 0, its
    inducing output stays at 0 (no gradient reaches it) and the reward and
    every other parameter are those of the unpadded model. What changes is
    the bound, by a constant: the padded f's prior normaliser. Exact for fixed
    kernel hyperparameters (the default); a learned reward-kernel variance
    would feel that normaliser.
    """
    span = np.maximum(np.ptp(inputs, axis=0), 1.0)
    steps = 1000.0 * np.arange(1, num + 1)[:, None]
    return inputs.max(0)[None, :] + steps * span[None, :]


class LayerHyper(NamedTuple):
    W: jax.Array  # (K, d_in) inducing inputs
    kernel: gp.ARDSquaredExponential
    lam: jax.Array  # noise precision of D given B


def configure(
    features: Any,
    mdp: Any,
    demos: Any = None,
    *,
    layers: Any = (2,),
    num_inducing: int | None = None,
    inducing_size: int | None = None,
    inducing: Any = None,
    input_connected: bool = False,
    learn_kernel: bool = False,
    learn_lambda: bool = False,
    noise: bool = True,
    lambda_factor: float = 50.0,
    latent_lengthscale_factor: float = 10.0,
    reward_lengthscale_factor: float = 10.0,
    seed: int = 0,
    num_demos: int | None = None,
    length: int | None = None,
    planner_tol: float | None = None,
) -> DGPConfig:
    """Validate :func:`dgpirl`'s arguments (eagerly, before any compilation)."""
    X = check_features(features, mdp)
    demos = check_demos(demos, mdp)
    layers = check_layers(layers)
    num_inducing = check_num_inducing(num_inducing, inducing, X.shape[0])
    if inducing_size is not None and (
        isinstance(inducing_size, bool)
        or not isinstance(inducing_size, int | np.integer)
        or inducing_size < 1
    ):
        raise ValueError(f"inducing_size must be a positive integer or None; got {inducing_size!r}")
    if not lambda_factor > 0:
        raise ValueError(f"lambda_factor must be positive; got {lambda_factor}")
    for name, factor in (
        ("latent_lengthscale_factor", latent_lengthscale_factor),
        ("reward_lengthscale_factor", reward_lengthscale_factor),
    ):
        if not factor > 0:
            raise ValueError(f"{name} must be positive; got {factor}")
    return DGPConfig(
        X, concrete(features), mdp, demos, layers, num_inducing, inducing,
        None if inducing_size is None else int(inducing_size), bool(input_connected),
        bool(learn_kernel), bool(learn_lambda), bool(noise), float(lambda_factor),
        float(latent_lengthscale_factor), float(reward_lengthscale_factor), int(seed),
        num_demos, length, check_planner_tol(planner_tol),
    )  # fmt: skip


def structure(layers: Any = (2,), **_options: Any) -> Structure:
    """The sites of :func:`dgpirl` with these ``layers``, by role (see :class:`Structure`)."""
    depth = len(check_layers(layers))
    return Structure(
        layers=tuple(LatentLayer.numbered(l) for l in range(depth)),
        reward_inducing="f",
        predicts_without_mdp=True,
        init_options=INIT_OPTIONS,
    )


def _prefix(l: int | None) -> str:
    return "reward_" if l is None else ("" if l == 0 else f"layer{l + 1}_")


def layer_hyperparameters(cfg: DGPConfig, l: int) -> LayerHyper:
    """W, kernel and lambda of latent layer ``l``; learned ones are log-normal sites."""
    prefix = _prefix(l)

    def inputs_init():
        return cfg.init_features if l == 0 else cfg.init.latents[l - 1]

    def W_init(_key):
        return cfg.init.rows(inputs_init(), cfg.X.dtype)

    # The first layer's W is a subset of X (fixed, as in the paper); deeper
    # layers' inducing inputs live in the previous latent space and are learned.
    W = frozen_param("W", W_init) if l == 0 else numpyro.param(f"{prefix}W", W_init)
    kernel = se_kernel(
        prefix, inputs_init, cfg.X.dtype, learn=cfg.learn_kernel, noise=cfg.noise,
        lengthscale_factor=cfg.latent_lengthscale_factor,
    )  # fmt: skip

    def lam_init(_key):
        return jnp.asarray(cfg.lambda_factor / np.var(cfg.init.latents[l]), cfg.X.dtype)

    lam0 = frozen_param(f"{prefix}lambda_default", lam_init)
    lam = lognormal_site(f"{prefix}lambda", lam0, 0) if cfg.learn_lambda else lam0
    return LayerHyper(W, kernel, lam)


def reward_hyperparameters(cfg: DGPConfig) -> tuple[jax.Array, gp.ARDSquaredExponential]:
    """The reward GP's inducing inputs Z (learned) and kernel."""

    def Z_init(_key):
        return cfg.init.rows(cfg.init.reward_inputs, cfg.X.dtype)

    Z = numpyro.param("Z", Z_init)
    kernel = se_kernel(
        "reward_", lambda: cfg.init.reward_inputs, cfg.X.dtype,
        learn=cfg.learn_kernel, noise=cfg.noise,
        lengthscale_factor=cfg.reward_lengthscale_factor,
    )  # fmt: skip
    return Z, kernel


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
        inducing_size: pad the inducing set to this many points with inert
            ones that no state's kernel reaches (:func:`inert_points`): the
            same reward as without them, and one shape for problems whose
            demonstrations visit different numbers of states, so that
            :func:`~dgpirl_ppl.inference.fit_batch` runs them as one program.
        input_connected: append X to the last latent layer's D before the
            reward GP (the paper's input-connected option).
        learn_kernel: latent kernel hyperparameters with log-normal priors.
        learn_lambda: latent lambda with a log-normal prior.
        noise: use the toolkit's uniform-noise kernel variant (default True).
        lambda_factor: lambda = lambda_factor / var(D_init) (default 50).
        latent_lengthscale_factor: the latent layers' kernels' inverse
            squared lengthscales are ``latent_lengthscale_factor / range^2``
            of their inputs (X, or the previous layer's initial D); default
            10, the authors' value (:func:`~dgpirl_ppl.gp.default_hyperparameters`).
            With ``learn_kernel`` it moves the prior's centre.
        reward_lengthscale_factor: the same for the reward GP's kernel, on
            its initial inputs (the last layer's initial D, with X when
            input-connected); default 10.
        seed: seed of the random parts of the initialisation.
        num_demos, length: trajectory count and length when simulating.
        planner_tol: the soft value iteration's tolerance on ``max|V_{k+1} - V_k|``, also
            of its derivative's linear solve (relative to the right-hand side);
            default :func:`~dgpirl_ppl.mdp.soft_value_iteration`'s (1e-8 in
            float64, 1e-5 in float32).
    """
    cfg = configure(features, mdp, demos, **options)
    sites = structure(cfg.layers)
    h = cfg.X
    for l, (layer, m) in enumerate(zip(sites.layers, cfg.layers, strict=True)):
        hyper = layer_hyperparameters(cfg, l)

        def v_init(l=l):  # the PCA coordinates of the inducing states
            return cfg.init.latent_start(l, cfg.X.dtype)

        h = latent_layer(
            layer, h, m, hyper.W, hyper.kernel, hyper.lam, plate=sites.state_plate, init=v_init
        )
    Z, kernel = reward_hyperparameters(cfg)
    r = reward_gp(reward_inputs(cfg, h), Z, kernel, site=sites.reward_inducing, reward=sites.reward)
    observe_demonstrations(mdp, r, cfg.demos, cfg.num_demos, cfg.length, tol=cfg.planner_tol)


# The sites by role, for PaperGuide, PaperBound, run_nuts and predict_reward.
dgpirl.structure = structure
