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
previous latent space and are learned; on such a stack the reward GP's
inducing inputs Z are held at their start (``learn_reward_inducing``).

Fixed by default at the authors' data-driven values (kept as untrained
parameters so transfer reuses them): the inducing inputs W (a subset of the
training features), every kernel's hyperparameters (inverse squared
lengthscales 10/range^2 of the kernel's initial inputs -- the factor 10 is
``latent_lengthscale_factor`` for the latent layers and
``reward_lengthscale_factor`` for the reward GP --, variance = the largest
input variance -- the reward GP's times ``reward_variance_factor``, 1 but on
mixed features (:func:`mixed_features`), where it is
:data:`MIXED_REWARD_VARIANCE_FACTOR` --, toolkit noise), and lambda = 50 / var(D_init). ``learn_kernel=True`` / ``learn_lambda=True``
make them latent with log-normal priors centred on those values (scale 1 in
log space) -- a prior is what keeps ``log N(f|0, K_ZZ)`` from collapsing the
kernel (docs/design.md, pitfall 2).

The program is the public blocks of :mod:`dgpirl_ppl.models.blocks` and
nothing else (:func:`~dgpirl_ppl.models.latent_layer` per layer,
:func:`~dgpirl_ppl.models.reward_gp`,
:func:`~dgpirl_ppl.models.observe_demonstrations`), so a user's copy of it from
those blocks is the same model to the bit. Its sites by role are also declared
in ``dgpirl.structure`` (a :class:`~dgpirl_ppl.models.Structure` of the
options; the blocks mark the same roles on the sites).

State-action features (S, A, F) give a state-action reward (S, A): the same
program on the S * A state-action points (the blocks flatten the inputs,
their per-point sites B and D have S * A rows in the plate ``"states"``, the
inducing points are the demonstrated pairs topped up), see :func:`dgpirl`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .blocks import InducingStates, inducing_states, latent_layer, reward_gp
from .common import (
    check_demos,
    check_features,
    check_planner_tol,
    check_rationality,
    keyword_options,
    observe_demonstrations,
    rationality_value,
)
from .setup import check_layers, check_num_inducing, default_num_inducing, num_points, points_name
from .starts import create_at_starts
from .structure import LatentLayer, Structure

__all__ = [
    "dgpirl",
    "DGPConfig",
    "configure",
    "structure",
    "mixed_features",
    "default_reward_variance_factor",
    "MIXED_REWARD_VARIANCE_FACTOR",
]

#: Options that only choose the (then frozen) inducing states.
INIT_OPTIONS = frozenset({"inducing", "num_inducing", "inducing_size"})

#: The reward GP's kernel variance on mixed features, as a multiple of the authors'
#: default (the largest variance of its initial inputs): a prior standard deviation
#: of the reward about 3% of theirs. DESIGN-NOTES.md, "Mixed features: a tighter
#: reward prior": the middle, on a log scale, of a plateau (0.001 learned all 20
#: informative gymnasium fits tried; 0.01 missed a held-out FrozenLake map, 0.1
#: half the fits; 0.0001 CliffWalkingSlippery, its reward too small to move a policy).
MIXED_REWARD_VARIANCE_FACTOR = 0.001


def mixed_features(features: Any) -> bool:
    """Whether ``features`` mix kinds: among the columns that vary, some hold only
    0 and 1 (tiles, one-hots) and some hold other values (a cell's row and
    column, distances). (S, A, F) state-action features are read as their S * A
    rows. False when traced, and for features that are all of one kind (the
    paper's object world: continuous; binary world: 0/1)."""
    if isinstance(features, jax.core.Tracer):
        return False
    x = np.asarray(features)
    if x.ndim not in (2, 3) or x.size == 0 or not np.issubdtype(x.dtype, np.number):
        return False
    x = x.reshape(-1, x.shape[-1])
    varies = np.ptp(x, axis=0) > 0
    binary = np.all((x == 0) | (x == 1), axis=0)
    return bool(np.any(varies & binary) and np.any(varies & ~binary))


def default_reward_variance_factor(features: Any) -> float:
    """``dgpirl``'s ``reward_variance_factor`` when given None: :data:`MIXED_REWARD_VARIANCE_FACTOR`
    on :func:`mixed_features`, else 1 (the authors' variance)."""
    return MIXED_REWARD_VARIANCE_FACTOR if mixed_features(features) else 1.0


@dataclasses.dataclass(frozen=True, eq=False)
class DGPConfig:
    """Validated arguments of :func:`dgpirl`."""

    X: jax.Array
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
    reward_variance_factor: float
    seed: int
    num_demos: int | None
    length: int | None
    planner_tol: float | None = None
    rationality: Any = 1.0
    features: Any = None  # as given: the first layer's inputs (numpy stays numpy)
    learn_reward_inducing: bool = True

    @property
    def num_states(self) -> int:
        """S, the number of states (the rows of ``X``)."""
        return int(self.X.shape[0])

    @functools.cached_property
    def inducing_states(self) -> InducingStates:
        """The (K,) inducing states of every layer and of the reward GP (chosen lazily)."""
        return inducing_states(
            self.features, self.demos, self.num_inducing, seed=self.seed, inducing=self.inducing
        )


def configure(features: Any, mdp: Any, demos: Any = None, **options: Any) -> DGPConfig:
    """Validate :func:`dgpirl`'s arguments (eagerly, before any compilation).

    Args:
        features: (S, F) or (S, A, F) features, as for :func:`dgpirl`.
        mdp: the MDP, or ``None``.
        demos: the demonstrations, or ``None``.
        **options: :func:`dgpirl`'s keyword options; the ones not given take
            its defaults (its signature is the one list of them).

    Returns:
        :class:`DGPConfig`.

    Raises:
        TypeError: an option :func:`dgpirl` does not take.
    """
    o = _with_defaults(options)
    X = check_features(features, mdp)
    demos = check_demos(demos, mdp)
    layers = check_layers(o["layers"])
    num_inducing = check_num_inducing(
        o["num_inducing"], o["inducing"], num_points(X), points_name(X), default_num_inducing(X)
    )
    inducing_size = o["inducing_size"]
    if inducing_size is not None and (
        isinstance(inducing_size, bool)
        or not isinstance(inducing_size, int | np.integer)
        or inducing_size < 1
    ):
        raise ValueError(f"inducing_size must be a positive integer or None; got {inducing_size!r}")
    if not o["lambda_factor"] > 0:
        raise ValueError(f"lambda_factor must be positive; got {o['lambda_factor']}")
    for name in ("latent_lengthscale_factor", "reward_lengthscale_factor"):
        if not o[name] > 0:
            raise ValueError(f"{name} must be positive; got {o[name]}")
    reward_variance_factor = o["reward_variance_factor"]
    if reward_variance_factor is None:
        reward_variance_factor = default_reward_variance_factor(features)
    elif (
        isinstance(reward_variance_factor, bool)
        or not isinstance(reward_variance_factor, int | float | np.number)
        or not 0 < reward_variance_factor < np.inf
    ):
        raise ValueError(
            f"reward_variance_factor must be a positive number or None; got {reward_variance_factor!r}"
        )
    learn_z = o["learn_reward_inducing"]
    if learn_z is not None and not isinstance(learn_z, bool | np.bool_):
        raise ValueError(f"learn_reward_inducing must be True, False or None; got {learn_z!r}")
    return DGPConfig(
        X, mdp, demos, layers, num_inducing, o["inducing"],
        None if inducing_size is None else int(inducing_size), bool(o["input_connected"]),
        bool(o["learn_kernel"]), bool(o["learn_lambda"]), bool(o["noise"]),
        float(o["lambda_factor"]), float(o["latent_lengthscale_factor"]),
        float(o["reward_lengthscale_factor"]), float(reward_variance_factor), int(o["seed"]),
        o["num_demos"], o["length"], check_planner_tol(o["planner_tol"]),
        check_rationality(o["rationality"]), features,
        learn_reward_inducing=len(layers) == 1 if learn_z is None else bool(learn_z),
    )  # fmt: skip


@functools.cache
def _dgpirl_defaults() -> dict[str, Any]:
    return keyword_options(dgpirl)


def _with_defaults(options: dict) -> dict:
    """``options`` with :func:`dgpirl`'s defaults for the ones not given."""
    defaults = _dgpirl_defaults()
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise TypeError(
            f"dgpirl() got unexpected keyword arguments {unknown}; it takes {list(defaults)}"
        )
    return {**defaults, **options}


def structure(layers: Any = (2,), **_options: Any) -> Structure:
    """The sites of :func:`dgpirl` with these ``layers``, by role (see :class:`Structure`)."""
    depth = len(check_layers(layers))
    return Structure(
        layers=tuple(LatentLayer.numbered(l) for l in range(depth)),
        reward_inducing="f",
        predicts_without_mdp=True,
        init_options=INIT_OPTIONS,
    )


def dgpirl(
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
    learn_reward_inducing: bool | None = None,
    noise: bool = True,
    lambda_factor: float = 50.0,
    latent_lengthscale_factor: float = 10.0,
    reward_lengthscale_factor: float = 10.0,
    reward_variance_factor: float | None = None,
    seed: int = 0,
    num_demos: int | None = None,
    length: int | None = None,
    planner_tol: float | None = None,
    rationality: Any = 1.0,
) -> None:
    """The DGP-IRL reward model (the paper's eq. 5), of any depth.

    State features (S, F) give a state reward (S,); state-action features
    (S, A, F) a state-action reward (S, A), needed where the expert prefers
    one of two actions with the same next-state distribution (one risks a
    cost the other does not: CliffWalking's edge, Taxi's illegal pickup).
    The state-action model is the same program on the S * A state-action
    points (the features flattened to (S * A, F), row ``s * A + a``): every
    per-point site (``B``, ``D``, ...) has S * A rows in the plate
    ``"states"`` (the plate over the reward's points, named as for states so
    that the inference code reads it alike), the inducing points are the
    demonstrated pairs topped up at random, and ``"reward"`` is (S, A).

    Args:
        features: (S, F) state features X, or (S, A, F) state-action features.
        mdp: the :class:`~dgpirl_ppl.mdp.TabularMDP`, or ``None`` for the
            reward alone (no demonstrations site; how a reward is predicted
            on new states).
        demos: demonstrations to condition on, or ``None`` to simulate them.
        layers: latent widths ``(m1,)`` (default ``(2,)``) or ``(m1, m2, ...)``.
        num_inducing: K, inducing states per layer: the demonstrated states
            topped up at random (the toolkit's "examplesplus"; every
            demonstrated state is kept, so K can exceed it). Default
            ``min(64, S)``. For state-action features: inducing pairs, the
            demonstrated pairs topped up, default ``min(64 * A, S * A)``.
        inducing: (K,) explicit inducing state indices instead (for
            state-action features, indices ``s * A + a`` of pairs).
        inducing_size: pad the inducing set to this many points with inert
            ones that no state's kernel reaches
            (:func:`~dgpirl_ppl.models.inducing.inert_points`): the
            same reward as without them, and one shape for problems whose
            demonstrations visit different numbers of states, so that
            :func:`~dgpirl_ppl.inference.fit_batch` runs them as one program.
        input_connected: append X to the last latent layer's D before the
            reward GP (the paper's input-connected option).
        learn_kernel: latent kernel hyperparameters with log-normal priors.
        learn_lambda: latent lambda with a log-normal prior.
        learn_reward_inducing: whether the reward GP's inducing inputs Z are
            fitted (empirical Bayes) or held at their start (the last layer's
            initial D at the inducing states, with X when input-connected).
            ``None`` (default): fitted on one latent layer (the paper's and the
            authors' code's), held on two or more, where fitting them made the
            fast posterior and NUTS over-confident (DESIGN-NOTES.md, "Deep
            stacks hold the reward GP's inducing inputs").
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
        reward_variance_factor: the reward GP's kernel variance is this times
            the largest variance of its initial inputs (the authors' default,
            factor 1). ``None`` (default): 1, but
            :data:`MIXED_REWARD_VARIANCE_FACTOR` (0.001) on features that mix
            0/1 columns with others (:func:`mixed_features`: tiles next to a
            cell's row and column), where the authors' variance leaves the
            reward free to fit the noise of weak demonstrations.
        seed: seed of the random parts of the initialisation.
        num_demos: N, the number of trajectories when simulating (default 16).
        length: T, the steps per trajectory when simulating (default 8).
        planner_tol: the soft value iteration's tolerance on ``max|V_{k+1} - V_k|``, also
            of its derivative's linear solve (relative to the right-hand side);
            default :func:`~dgpirl_ppl.mdp.soft_value_iteration`'s (1e-8 in
            float64, 1e-5 in float32).
        rationality: the expert's inverse temperature beta (the likelihood
            is that of ``beta * reward``'s soft policy): a positive number
            (default 1, the paper's), or ``"learned"``: the site
            ``"rationality"`` ~ LogNormal(0, 1), sampled after the reward.
    """
    options = {k: v for k, v in locals().items() if k not in ("features", "mdp", "demos")}
    # Its parameters are created at its starts, however it is run (a trace, Predictive).
    create_at_starts(_program)(features, mdp, demos, **options)


def _program(features: Any, mdp: Any, demos: Any = None, **options: Any) -> None:
    """:func:`dgpirl`'s body: the blocks."""
    cfg = configure(features, mdp, demos, **options)
    idx, h = cfg.inducing_states, features
    shared = dict(inducing=idx, inducing_size=cfg.inducing_size, learn_kernel=cfg.learn_kernel,
                  noise=cfg.noise)  # fmt: skip
    for l, m in enumerate(cfg.layers):
        h = latent_layer(
            l + 1, h, m, **shared, lam="learned" if cfg.learn_lambda else None,
            lengthscale_factor=cfg.latent_lengthscale_factor, lambda_factor=cfg.lambda_factor,
            seed=cfg.seed + l,
        )  # fmt: skip
    if cfg.input_connected:
        h = jnp.concatenate([h, cfg.X.astype(h.dtype)], -1)
    r = reward_gp(
        h, **shared, lengthscale_factor=cfg.reward_lengthscale_factor,
        variance_factor=cfg.reward_variance_factor, learn_inducing=cfg.learn_reward_inducing,
    )  # fmt: skip
    beta = rationality_value(cfg.rationality)
    observe_demonstrations(
        r, mdp, cfg.demos, rationality=beta, num_demos=cfg.num_demos, length=cfg.length,
        tol=cfg.planner_tol,
    )  # fmt: skip


# The sites by role, for PaperGuide, PaperBound, run_nuts and predict_reward.
dgpirl.structure = structure
