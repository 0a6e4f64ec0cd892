"""Pieces shared by the reward models: argument checks, kernel hyperparameters, the demonstrations site."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from .. import gp
from ..likelihood import MaxEntIRL, as_demonstrations
from ..mdp import Demonstrations, TabularMDP
from ..mdp.checks import real_values
from .starts import MARK, in_starts_run

__all__ = [
    "concrete",
    "check_features",
    "check_transfer_features",
    "check_inducing_count",
    "feature_points",
    "check_demos",
    "observe_demonstrations",
    "rationality_value",
    "check_rationality",
    "frozen_param",
    "lognormal_site",
    "se_kernel",
    "keyword_options",
]

#: Defaults used when a model simulates demonstrations (``demos=None``).
DEFAULT_NUM_DEMOS = 16
DEFAULT_LENGTH = 8


def concrete(x: Any) -> np.ndarray | None:
    """``x`` as a float64 numpy array, or ``None`` when it is traced.

    Data-driven initial values are computed in numpy from these; inside a
    trace ``jnp.asarray`` of a numpy array is itself traced, so keep the
    caller's concrete array.
    """
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x, dtype=np.float64)


def check_features(features: Any, mdp: Any) -> jax.Array:
    """Validate features against the MDP (``None``: any row count); return a float array.

    ``features`` is (S, F), one row per state (a state reward, (S,)), or
    (S, A, F), one row per state-action pair (a state-action reward, (S, A)):
    the reward models take either. A state-action reward is needed where the
    expert's preference between two actions is not a preference between their
    next-state distributions (two actions leading to the same successors, one
    of them costly: CliffWalking's edge, Taxi's illegal pickup).
    """
    if mdp is not None and not isinstance(mdp, TabularMDP):
        raise TypeError(f"mdp must be a TabularMDP or None; got {type(mdp).__name__}")
    X_np = real_values(features, "features")
    X = jnp.asarray(features if X_np is None or isinstance(features, jax.Array) else X_np)
    if X.ndim not in (2, 3):
        raise ValueError(
            f"features must have shape (S, F) (state features) or (S, A, F) (state-action "
            f"features); got {X.shape}"
        )
    if mdp is not None and X.shape[0] != mdp.num_states:
        raise ValueError(f"features has {X.shape[0]} rows but the MDP has {mdp.num_states} states")
    if X.ndim == 3 and mdp is not None and X.shape[1] != mdp.num_actions:
        raise ValueError(
            f"features has {X.shape[1]} actions per state (state-action features (S, A, F) = "
            f"{X.shape}) but the MDP has {mdp.num_actions} actions"
        )
    if X.shape[-1] < 1 or X.shape[1] < 1:
        raise ValueError(f"features must have at least one column; got shape {X.shape}")
    if X.shape[0] < 1:
        raise ValueError(f"features must have at least one row (a state); got shape {X.shape}")
    if not jnp.issubdtype(X.dtype, jnp.floating):
        X = X.astype(jnp.result_type(float))
    return X


def feature_points(X: Any) -> Any:
    """The rows of checked features as points of one GP: (S, F) as given, (S, A, F) as
    (S * A, F) (row ``s * A + a`` the pair (s, a)). numpy stays numpy."""
    if np.ndim(X) == 3:
        X = X if isinstance(X, np.ndarray | jax.Array) else np.asarray(X)
        return X.reshape(-1, X.shape[-1])
    return X


def check_transfer_features(trained: Any, features: Any) -> None:
    """New ``features`` of the kind a model was fitted on: (S', F) after (S, F) state
    features, (S', A, F) after (S, A, F) state-action features (the same A and F).

    Nothing is checked where either is not an array of 2 or 3 dimensions (a
    user's model may take other inputs).
    """
    try:
        t, n = np.shape(trained), np.shape(features)
    except (TypeError, ValueError):
        return
    if trained is None or len(t) not in (2, 3) or len(n) not in (2, 3):
        return
    if len(t) == len(n) and t[1:] == n[1:]:
        return
    if len(t) == 3:
        want = f"(S', A, F) = (S', {t[1]}, {t[2]}), the state-action features it was fitted on"
    else:
        want = f"(S', F) = (S', {t[1]}), the state features it was fitted on"
    got = "state-action features" if len(n) == 3 else "state features"
    raise ValueError(f"features must have shape {want}; got {got} of shape {tuple(n)}")


def check_inducing_count(value: Any, points: Any, argument: str, site: str) -> Any:
    """``value``, a site over inducing points (V: (width, K), f: (K,)), when its last
    axis has one entry per row of ``points`` (the (K, d) inducing inputs).

    Raises:
        ValueError: it has not: the site holds another program run's value (a fit's,
            on another world) and ``argument`` (``W`` or ``Z``) was computed anew
            from this run's inputs.
    """
    held, given = np.shape(value)[-1], np.shape(points)[0]
    if held != given:
        raise ValueError(
            f"site {site!r} holds {held} inducing outputs, but {argument} has {given} "
            f"inducing inputs in this run: {argument} must be the same points on every "
            f"world the program runs on (a fitted {site!r} belongs to them); give "
            f"{argument} as a constant, as dp.models.frozen_param(name, init) (kept at "
            f"its first value, so a fit keeps the training world's), or give inducing= "
            "state indices instead, whose inputs are kept from the first world"
        )
    return value


def check_demos(demos: Any, mdp: TabularMDP | None) -> Demonstrations | None:
    """``None`` (simulate, or no site without an MDP) or validated :class:`Demonstrations`."""
    if demos is None:
        return None
    if mdp is None:
        raise ValueError(
            "demos: observing demonstrations needs their mdp (mdp=None only computes the reward)"
        )
    demos = as_demonstrations(demos, mdp, "demos")
    if not isinstance(demos.lengths, jax.core.Tracer) and int(np.asarray(demos.lengths).sum()) == 0:
        raise ValueError(
            "demos hold no valid steps: every demonstration is empty (length 0, or -1 "
            "padding throughout)"
        )
    return demos


def check_planner_tol(planner_tol: Any) -> float | None:
    """A model's ``planner_tol`` checked: None (the planner's default tolerance,
    which :class:`MaxEntIRL` takes as ``tol=None``) or a positive number."""
    if planner_tol is None:
        return None
    if isinstance(planner_tol, bool) or not np.isfinite(planner_tol) or not planner_tol > 0:
        raise ValueError(f"planner_tol must be a positive number or None; got {planner_tol!r}")
    return float(planner_tol)


def observe_demonstrations(
    reward: jax.Array,
    mdp: TabularMDP | None,
    demos: Any,
    *,
    rationality: Any = 1.0,
    num_demos: int | None = None,
    length: int | None = None,
    site: str = "demos",
    **likelihood_options: Any,
) -> None:
    """The demonstrations' site: one :class:`~dgpirl_ppl.MaxEntIRL` trajectory each.

    The site ``site`` (default ``"demos"``) in the plate ``"demonstrations"``
    (so per-demonstration log-likelihoods are available, e.g. for LOO), under
    the soft policy of ``rationality * reward``. Observed when ``demos`` is
    given; simulated otherwise, ``num_demos`` trajectories (default 16) of
    ``length`` steps (default 8). Without an MDP (``mdp=None``, demos
    ``None``) there is no site: the program is the reward's prior alone, which
    is all that predicting a reward on new states needs.

    Args:
        reward: (S,) or (S, A) reward.
        mdp: the :class:`~dgpirl_ppl.mdp.TabularMDP`, or ``None``.
        demos: :class:`~dgpirl_ppl.mdp.Demonstrations`, an (N, T, 2) array
            (-1 pads), or ``None`` to simulate.
        rationality: the inverse temperature beta > 0 of the expert's soft
            policy: a number, or a sampled value (e.g.
            ``numpyro.sample("rationality", dist.LogNormal(0, 1))``); 1 is the
            plain MaxEnt likelihood.
        num_demos: N, the number of trajectories when simulating (default 16).
        length: T, the steps per trajectory when simulating (default 8).
        site: the site's name.
        **likelihood_options: :class:`~dgpirl_ppl.MaxEntIRL`'s (``tol``,
            ``max_iter``, ``start``).
    """
    if mdp is None:
        if demos is not None:
            raise ValueError("demos: observing demonstrations needs their mdp")
        return
    if demos is None and in_starts_run():
        return  # the starts run creates parameters: nothing to simulate
    demos = check_demos(demos, mdp)
    if demos is not None:
        pairs = demos.as_array()
        num, steps = int(pairs.shape[0]), int(pairs.shape[1])
    else:
        pairs = None
        num = DEFAULT_NUM_DEMOS if num_demos is None else int(num_demos)
        steps = DEFAULT_LENGTH if length is None else int(length)
    if not (isinstance(rationality, int | float) and rationality == 1):
        if isinstance(rationality, int | float) and not rationality > 0:
            raise ValueError(f"rationality must be positive; got {rationality!r}")
        reward = jnp.asarray(rationality, jnp.result_type(reward)) * reward
    with numpyro.plate("demonstrations", num):
        numpyro.sample(
            site,
            MaxEntIRL(mdp, reward, length=steps, **likelihood_options),
            obs=pairs,
            infer={MARK: {"role": "demonstrations"}},
        )


#: ``rationality="learned"``'s prior on the inverse temperature.
RATIONALITY_PRIOR = (0.0, 1.0)  # LogNormal(loc, scale): median 1


def check_rationality(rationality: Any) -> float | str:
    """A model's ``rationality`` option checked: a positive number, or ``"learned"``."""
    if isinstance(rationality, str):
        if rationality == "learned":
            return rationality
    elif not isinstance(rationality, bool) and isinstance(rationality, int | float | np.number):
        if np.isfinite(rationality) and rationality > 0:
            return float(rationality)
    raise ValueError(f"rationality must be a positive number or 'learned'; got {rationality!r}")


def rationality_value(rationality: Any, site: str = "rationality") -> Any:
    """A model's ``rationality`` option as a value: a positive number as given, or
    ``"learned"``: the site ``site`` ~ LogNormal(0, 1) (median 1), sampled here."""
    rationality = check_rationality(rationality)
    if rationality == "learned":
        return numpyro.sample(site, dist.LogNormal(*RATIONALITY_PRIOR))
    return rationality


def frozen_param(name: str, init: Any, **kwargs: Any) -> jax.Array:
    """A parameter that is stored (so a fit keeps it) but never trained.

    Used for data-driven quantities fixed at initialisation -- the inducing
    inputs W, fixed kernel hyperparameters and lambda -- so that a fitted model
    applied to a new world's features reuses the training values instead of
    recomputing them from the new features. ``init`` may be a callable taking
    a PRNG key (evaluated only when the parameter is first created).
    The site is marked ``frozen=True``, which
    :func:`~dgpirl_ppl.inference.fit` reads to keep it out of the optimiser
    state (so that no weight decay or momentum moves it).

    Args:
        name: the parameter's site name.
        init: its initial value, or a callable taking a PRNG key that returns it.
        **kwargs: passed to ``numpyro.param`` (e.g. ``constraint``).

    Returns:
        The parameter's value (its first value, or a fit's), with its gradient
        stopped.
    """
    return jax.lax.stop_gradient(numpyro.param(name, init, frozen=True, **kwargs))


def lognormal_site(name: str, default: jax.Array, event_dim: int) -> jax.Array:
    """A learned positive hyperparameter: log-normal prior centred on ``default``, scale 1 in log space.

    A prior is what keeps ``log N(f | 0, K_ZZ)`` from collapsing the kernel
    (docs/design.md, pitfall 2).
    """
    d = dist.LogNormal(jnp.log(jnp.maximum(default, 1e-12)), 1.0)
    return numpyro.sample(name, d.to_event(event_dim) if event_dim else d)


def se_kernel(
    prefix: str,
    inputs: Callable[[], np.ndarray],
    dtype: Any,
    *,
    learn: bool,
    noise: bool,
    lengthscale_factor: float = 10.0,
    variance_factor: float = 1.0,
) -> gp.ARDSquaredExponential:
    """The ARD SE kernel of one GP: the data-driven defaults of its inputs, fixed or latent.

    The defaults (:func:`dgpirl_ppl.gp.default_hyperparameters` of
    ``inputs()``, the GP's initial inputs, called only when the parameters are
    first created) are frozen parameters ``{prefix}kernel_variance_default``,
    ``{prefix}kernel_inv_lengthscales_default`` and, with ``noise``, the
    toolkit's uniform noise ``{prefix}kernel_noise_default`` (else 0). With
    ``learn``, the variance () and inverse squared lengthscales (d,) are the
    sites ``{prefix}kernel_variance`` and ``{prefix}kernel_inv_lengthscales``
    made by :func:`lognormal_site` (a log-normal prior centred on the default;
    :class:`~dgpirl_ppl.inference.PaperGuide` puts a point mass on each).
    ``lengthscale_factor`` is the default inverse squared lengthscales'
    ``lengthscale_factor / range^2`` (the authors' 10), ``variance_factor`` the
    default variance's multiple of the largest input variance (the authors' 1).
    """

    def default(field):
        def init(_key):
            defaults = gp.default_hyperparameters(
                jnp.asarray(inputs(), dtype),
                lengthscale_factor=lengthscale_factor,
                variance_factor=variance_factor,
            )
            return getattr(defaults, field)

        return init

    var0 = frozen_param(f"{prefix}kernel_variance_default", default("variance"))
    ils0 = frozen_param(f"{prefix}kernel_inv_lengthscales_default", default("inv_lengthscales"))
    noise_var = (
        frozen_param(f"{prefix}kernel_noise_default", default("noise_var"))
        if noise
        else jnp.zeros((), var0.dtype)
    )
    if not learn:
        return gp.ARDSquaredExponential(var0, ils0, noise_var)
    variance = lognormal_site(f"{prefix}kernel_variance", var0, 0)
    ils = lognormal_site(f"{prefix}kernel_inv_lengthscales", ils0, 1)
    return gp.ARDSquaredExponential(variance, ils, noise_var)


def as_numpy(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def keyword_options(fn: Callable) -> dict[str, Any] | None:
    """The options a reward model ``fn(features, mdp, demos, ..., **options)`` names.

    Args:
        fn: a model (or any function whose first three positional parameters
            are the data).

    Returns:
        dict option name -> its default (``inspect.Parameter.empty`` when it
        has none), in the signature's order: the keyword parameters after the
        first three positional ones; None when the signature cannot be read.
        A ``**kwargs`` is not listed (it takes any name).
    """
    params = _parameters(fn)
    if params is None:
        return None
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    data = {p.name for p in positional[:3]}  # features, mdp, demos
    return {
        p.name: p.default for p in params
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name not in data
    }  # fmt: skip


def takes_any_option(fn: Callable) -> bool:
    """Whether ``fn`` takes ``**kwargs`` (or has no signature to read).

    Args:
        fn: a model (or any function).

    Returns:
        True when any keyword option may be passed to ``fn``.
    """
    params = _parameters(fn)
    return params is None or any(p.kind is p.VAR_KEYWORD for p in params)


def _parameters(fn: Callable) -> list | None:
    """``fn``'s signature parameters, or None when it has no signature to read."""
    try:
        return list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        return None
