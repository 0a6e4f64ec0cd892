"""GPIRL (Levine, Popovic & Koltun 2011) as a NumPyro program.

Inducing rewards ``u ~ N(0, K_uu)`` at inducing states X_u, reward
``r = K_Xu K_uu^-1 u`` (the deterministic training conditional), MaxEnt-IRL
likelihood. With ``AutoDelta`` this is the GPIRL method (MAP over u and, when
learned, the kernel hyperparameters).

Two parameterisations of the kernel hyperparameters:

* ``hyperparameters="toolkit"`` (default): exactly the objective of Levine's
  IRL toolkit (``GPIRL/gpirlopt.m`` at the defaults of
  ``gpirldefaultparams.m``). The latent sites live in the toolkit's
  optimisation space (u, log Lambda, log beta) with a flat base measure, so
  the MAP objective of ``AutoDelta`` -- and
  :func:`~dgpirl_ppl.inference.engine.gpirl_scheme.fit_gpirl`, the toolkit's restart
  scheme -- is ``gpirlopt``.
* ``hyperparameters="data"``: the data-driven variant (kernel defaults from
  the feature ranges, log-normal priors, jitter).
"""

from __future__ import annotations

import math
from typing import Any

import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints

from .. import gp
from .common import (
    check_demos,
    check_features,
    check_planner_tol,
    check_rationality,
    concrete,
    feature_points,
    frozen_param,
    observe_demonstrations,
    rationality_value,
    se_kernel,
)
from .setup import check_num_inducing, choose_inducing, num_points, points_name
from .structure import Structure

__all__ = ["gpirl", "Flat", "HYPERPARAMETERS", "TOOLKIT_DEFAULTS"]

#: The values of ``gpirl(hyperparameters=...)``.
HYPERPARAMETERS = ("toolkit", "data")

#: The toolkit's kernel defaults (``gpirldefaultparams.m``): ``ard_init``
#: (every inverse squared lengthscale Lambda_d), ``rbf_init`` (beta) and
#: ``noise_init`` (the fixed uniform input noise s).
TOOLKIT_DEFAULTS = {"ard_init": 1.0, "rbf_init": 5.0, "noise_var": 1e-2}


class Flat(dist.ImproperUniform):
    """The improper flat density on the reals (``log_prob`` is 0), with a reference point.

    A flat measure has no draws; :meth:`sample` returns ``reference`` (the
    toolkit's initial value), so that simulating the model (``Predictive``
    from the prior) runs at that point and ``AutoDelta``'s default
    ``init_to_median`` starts there.

    Args:
        reference: array of the site's shape.
        event_dim: how many trailing dimensions of ``reference`` are the event.
        validate_args: NumPyro's argument validation flag.
    """

    pytree_data_fields = ("reference",)

    def __init__(self, reference: Any, event_dim: int = 0, *, validate_args: bool | None = None):
        reference = jnp.asarray(reference)
        shape = reference.shape
        cut = len(shape) - int(event_dim)
        self.reference = reference
        super().__init__(constraints.real, shape[:cut], shape[cut:], validate_args=validate_args)

    def sample(self, key, sample_shape=()):
        """``reference`` broadcast to ``sample_shape + shape`` (a flat measure has no draws)."""
        return jnp.broadcast_to(self.reference, tuple(sample_shape) + self.shape())


def gpirl(
    features: Any,
    mdp: Any,
    demos: Any = None,
    *,
    hyperparameters: str = "toolkit",
    num_inducing: int | None = None,
    inducing: Any = None,
    learn_kernel: bool = True,
    sparsity_prior: bool = True,
    noise: bool = True,
    seed: int = 0,
    num_demos: int | None = None,
    length: int | None = None,
    ard_init: float = TOOLKIT_DEFAULTS["ard_init"],
    rbf_init: float = TOOLKIT_DEFAULTS["rbf_init"],
    noise_var: float = TOOLKIT_DEFAULTS["noise_var"],
    planner_tol: float | None = None,
    rationality: Any = 1.0,
) -> None:
    """GPIRL reward model.

    **Toolkit mode** (``hyperparameters="toolkit"``, the default) is
    ``gpirlopt.m``. With ``Lambda = exp(kernel_log_inv_lengthscales)`` (F,),
    ``beta = exp(kernel_log_variance)``, the fixed noise ``s = noise_var``
    (the toolkit's ``noise_var``, 1e-2, not learned) and
    ``c = exp(-s sum_d Lambda_d / 2)``::

        K_uu = beta exp(-1/2 |sqrt(Lambda)(x - x')|^2), off-diagonal times c  (K, K)
        K_Xu = c beta exp(-1/2 |sqrt(Lambda)(x - x_u)|^2)                    (S, K)
        r    = K_Xu K_uu^-1 u                                                 (S,)
        log p = log N(u; 0, K_uu) - 1/2 |K_uu^-1|_F^2 - sum_d log(1 + Lambda_d)
                - s^2 / 2 + sum_{s,a} mu_sa(s, a) log pi_r(a|s)

    with ``pi_r`` the soft (MaxEnt) policy of r and ``mu_sa`` the demonstrated
    state-action counts; no jitter is added to K_uu (the uniform noise keeps
    it positive definite: ``K_uu = c K_0 + (1 - c) beta I``). Sites:

    * ``"kernel_log_inv_lengthscales"`` (F,) and ``"kernel_log_variance"`` ()
      when ``learn_kernel``: flat (improper, :class:`Flat`) over the reals,
      reference point ``log(ard_init)``, ``log(rbf_init)``; their ``exp`` is
      recorded as deterministic ``"kernel_inv_lengthscales"`` and
      ``"kernel_variance"``. Otherwise the kernel stays at the defaults.
    * factors ``"kernel_sparsity"`` (``-sum log(1 + Lambda)``, the toolkit's
      ``logsparsity`` prior, with ``sparsity_prior``), ``"kernel_noise_prior"``
      (the ``g0`` prior ``-s^2/2`` on the fixed noise; a constant) and
      ``"kernel_conditioning"`` (``-1/2 |K_uu^-1|_F^2``, ``gpirlkernel.m``'s
      penalty on partial correlation between inducing points);
    * ``"u"`` (K,) ``~ N(0, K_uu)`` -- its log density is the toolkit's
      ``-1/2 u^T K_uu^-1 u - sum log diag chol(K_uu) - K/2 log 2 pi``;
    * ``"reward"`` (S,) deterministic ((S, A) for state-action features),
      then ``"rationality"`` () when ``rationality="learned"``, and ``"demos"`` (MaxEnt likelihood; with a
      rationality rho, that of ``rho * r``: ``pi_r`` above becomes ``pi_{rho r}``).

    The negative log joint at (u, log Lambda, log beta) is ``gpirlopt``'s value;
    the toolkit's optimisation vector is ``concat(u, log Lambda, [log beta])``.
    ``Flat`` priors make the posterior improper in general: use it for MAP,
    e.g. by the toolkit's scheme,
    :func:`dgpirl_ppl.inference.engine.gpirl_scheme.fit_gpirl`, or ``AutoDelta``
    with :func:`~dgpirl_ppl.inference.fit` (``AutoDelta``'s default
    ``init_to_median`` starts the hyperparameters at the defaults). The
    toolkit's scheme takes a fixed ``rationality`` but not
    ``rationality="learned"`` (it optimises u, log Lambda, log beta only):
    fit that by ``AutoDelta`` with :func:`~dgpirl_ppl.inference.fit`.

    **Data mode** (``hyperparameters="data"``): sites ``"u"`` (K,) and, when
    ``learn_kernel``, ``"kernel_variance"`` () and ``"kernel_inv_lengthscales"``
    (F,) with log-normal priors centred on the data-driven defaults of
    :func:`dgpirl_ppl.gp.default_hyperparameters` (scale 1 in log space), plus
    with ``sparsity_prior`` the factor ``"kernel_sparsity"``, then
    ``"reward"``, ``"rationality"`` when learned, and ``"demos"`` as above;
    K_uu is jittered.
    ``ard_init``, ``rbf_init`` and ``noise_var`` are not used.

    Parameters (both modes): ``"Xu"`` (K, F), the inducing inputs (fixed, a
    subset of the training features, reused on transfer); data mode also
    stores its defaults (``"kernel_*_default"``).

    **State-action rewards**: state-action features (S, A, F) make the GP one
    over the S * A state-action points (the features flattened to (S * A, F),
    row ``s * A + a``; ``X`` above is that), the inducing inputs ``Xu`` the
    features of the demonstrated state-action pairs topped up at random, and
    the reward (S, A) -- needed where the expert prefers one of two actions
    with the same next-state distribution, which no state reward expresses.

    Args:
        features: (S, F) state features, or (S, A, F) state-action features.
        mdp: the MDP, or ``None`` for the reward alone (no demonstrations
            site; how a reward is predicted on new states).
        demos: demonstrations, or ``None`` to simulate.
        hyperparameters: ``"toolkit"`` or ``"data"``, see above.
        num_inducing: K, the number of inducing states: the demonstrated
            states topped up at random (the toolkit's "examplesplus"; all
            demonstrated states are kept, so K may exceed it). Default
            ``min(64, S)``. For state-action features: pairs, default
            ``min(64, S * A)``.
        inducing: (K,) explicit inducing state indices instead (for
            state-action features, indices ``s * A + a`` of pairs).
        learn_kernel: treat the kernel hyperparameters as latent; otherwise
            they stay at their defaults.
        sparsity_prior: add GPIRL's log-sparsity prior on the inverse lengthscales.
        noise: use the toolkit's uniform-noise kernel variant (toolkit mode:
            ``noise=False`` sets s = 0, which leaves K_uu unregularised).
        seed: seed of the random inducing-state top-up.
        num_demos: N, the number of trajectories when simulating (default 16).
        length: T, the steps per trajectory when simulating (default 8).
        ard_init: toolkit mode's default for every Lambda_d, the inverse
            squared lengthscales (the toolkit's ``ard_init``).
        rbf_init: toolkit mode's default for beta, the kernel variance (the
            toolkit's ``rbf_init``).
        noise_var: toolkit mode's fixed input noise s (the toolkit's
            ``noise_init``).
        planner_tol: tolerance of the soft value iteration in the likelihood
            (default: the planner's, 1e-8 in float64); the toolkit stops at 1e-4.
        rationality: the expert's inverse temperature rho (the likelihood
            is that of ``rho * reward``'s soft policy; not the kernel's
            variance beta): a positive number (default 1, the toolkit's and
            the plain MaxEnt likelihood), or ``"learned"``: the site
            ``"rationality"`` ~ LogNormal(0, 1), sampled after the reward
            (both modes).
    """
    if hyperparameters not in HYPERPARAMETERS:
        raise ValueError(
            f"hyperparameters must be one of {HYPERPARAMETERS}; got {hyperparameters!r}"
        )
    if hyperparameters == "toolkit":
        ard_init = _check_positive("ard_init", ard_init)
        rbf_init = _check_positive("rbf_init", rbf_init)
        noise_var = _check_positive("noise_var", noise_var, allow_zero=True)
    X = check_features(features, mdp)
    shape = X.shape[:-1]  # the reward's: (S,), or (S, A) for state-action features
    X_np = concrete(features)
    demos = check_demos(demos, mdp)
    num_inducing = check_num_inducing(num_inducing, inducing, num_points(X), points_name(X))
    planner_tol = check_planner_tol(planner_tol)
    rationality = check_rationality(rationality)

    def init_np():
        if X_np is None:
            raise ValueError("gpirl's parameters are initialised from concrete features")
        return X_np

    def init_inputs(_key):
        idx = choose_inducing(init_np(), demos, num_inducing, inducing, seed)
        return jnp.asarray(feature_points(init_np())[idx], X.dtype)

    def init_points():  # the GP's (P, F) points: (S * A, F) for state-action features
        return feature_points(init_np())

    Xu = frozen_param("Xu", init_inputs)
    X = feature_points(X)
    if hyperparameters == "toolkit":
        r = _toolkit_reward(
            X, Xu, learn_kernel, sparsity_prior, noise, ard_init, rbf_init, noise_var
        )
    else:
        r = _data_reward(X, Xu, init_points, learn_kernel, sparsity_prior, noise)
    if len(shape) == 2:
        r = r.reshape(shape)  # the state-action reward (S, A)
    numpyro.deterministic("reward", r)
    rho = rationality_value(rationality)
    observe_demonstrations(
        r, mdp, demos, rationality=rho, num_demos=num_demos, length=length, tol=planner_tol
    )


def _check_positive(name: str, value: Any, allow_zero: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be a {kind} finite number; got {value}")
    return value


def _toolkit_reward(X, Xu, learn_kernel, sparsity_prior, noise, ard_init, rbf_init, noise_var):
    """The toolkit-mode sites and factors; returns the (S,) DTC reward."""
    dtype = X.dtype
    s = noise_var if noise else 0.0
    log_ils0 = jnp.full((X.shape[1],), math.log(ard_init), dtype)
    log_var0 = jnp.asarray(math.log(rbf_init), dtype)
    if learn_kernel:
        log_ils = numpyro.sample("kernel_log_inv_lengthscales", Flat(log_ils0, event_dim=1))
        log_var = numpyro.sample("kernel_log_variance", Flat(log_var0))
        ils = numpyro.deterministic("kernel_inv_lengthscales", jnp.exp(log_ils))
        variance = numpyro.deterministic("kernel_variance", jnp.exp(log_var))
    else:
        ils, variance = jnp.exp(log_ils0), jnp.exp(log_var0)
    if sparsity_prior:
        numpyro.factor("kernel_sparsity", -jnp.sum(jnp.log1p(ils)))
    numpyro.factor("kernel_noise_prior", jnp.asarray(-0.5 * s * s, dtype))
    K_uu = gp.ard_se_gram(Xu, variance, ils, noise_var=s)
    L_uu = gp.cholesky(K_uu)
    K_inv = gp.cho_solve(L_uu, jnp.eye(Xu.shape[0], dtype=dtype))
    numpyro.factor("kernel_conditioning", -0.5 * jnp.sum(K_inv * K_inv))
    u = numpyro.sample("u", dist.MultivariateNormal(jnp.zeros(Xu.shape[0], dtype), scale_tril=L_uu))
    K_Xu = gp.ard_se(X, Xu, variance, ils, noise_var=s)
    return gp.dtc_mean(K_Xu, L_uu, u)


def _data_reward(X, Xu, init_np, learn_kernel, sparsity_prior, noise):
    """The data-driven variant's sites; returns the (S,) DTC reward."""
    kernel = se_kernel("", init_np, X.dtype, learn=learn_kernel, noise=noise)
    if learn_kernel and sparsity_prior:
        numpyro.factor("kernel_sparsity", -jnp.sum(jnp.log1p(kernel.inv_lengthscales)))
    L_uu, K_Xu = gp.dtc_factors(X, Xu, kernel)
    u = numpyro.sample(
        "u", dist.MultivariateNormal(jnp.zeros(Xu.shape[0], X.dtype), scale_tril=L_uu)
    )
    return gp.dtc_mean(K_Xu, L_uu, u)


# The sites by role; with mdp=None the program is the reward alone (predict_reward uses this).
gpirl.structure = Structure(
    reward_inducing="u",
    predicts_without_mdp=True,
    init_options=frozenset({"inducing", "num_inducing"}),
)
