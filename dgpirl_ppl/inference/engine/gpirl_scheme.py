"""GPIRL fitted as Levine's IRL toolkit fits it (``GPIRL/gpirlrun.m`` with ``minFunc``).

:func:`fit_gpirl` runs the toolkit's scheme on :func:`dgpirl_ppl.models.gpirl`
in its default toolkit mode, whose negative log joint is ``gpirlopt.m``:

1. ``initial_rewards`` (5) starts: ``u = rand(S)`` at the inducing states (the
   first start mean-centred over all S states before taking the inducing
   entries, as ``gpirlrun.m`` does), the kernel at its defaults; each is
   optimised by L-BFGS to the loose tolerance ``restart_tol`` and the best
   (lowest objective) kept;
2. one deterministic "restart": the best u with the hyperparameters reset to
   their defaults, optimised the same way (kept when better);
3. a finalisation run from the best point at ``tol`` (1e-5).

A fixed ``rationality`` (the model's option, the expert's inverse temperature)
is one more static option of the objective; ``rationality="learned"`` would
add a latent site outside the toolkit's vector and is refused (fit it by
``AutoDelta`` with :func:`~dgpirl_ppl.inference.fit`).

The optimiser is a port of the toolkit's ``minFunc`` (2009) L-BFGS as
``gpirlrun.m`` configures it (``Method lbfgs``, ``LS 2``, ``LS_init 2``,
``MaxIter 2000``, ``MaxFunEvals 4000``, 100 corrections): the first step
``min(1, 1/|g|_1)``, then the quadratic initial step ``min(1, 2 (f - f_old) /
g^T d)``; Armijo backtracking (``c1 = 1e-4``) with cubic interpolation from
function and gradient values, clamped to [1e-3, 0.6] of the previous trial and
halved at non-finite values; an update skipped unless ``y^T s > 1e-10``.
It stops when ``|g|_1 <= TolFun`` (this minFunc's first-order optimality is the
*L1 norm* of the gradient), when ``|t d|_1 <= TolX``, ``|f - f_old| < TolX``,
``g^T d > -TolX``, or at the iteration / evaluation caps. The loop runs on the
host in float64; the objective and its gradient are one function jitted at
module level (fits of worlds of one shape share its compilation; the gradient
flows through the planner by implicit differentiation). Where the toolkit
stops with an error (a NaN objective or gradient) or falls back to an SVD (a
failed Cholesky factorisation of K_uu), a trial point with a non-finite value
or gradient is treated as minFunc treats a non-finite value: the step is halved.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
from numpyro import handlers
from numpyro.infer import init_to_value
from numpyro.infer.autoguide import AutoDelta
from numpyro.infer.util import log_density

from ...models.common import check_demos, check_features, check_rationality, feature_points
from ...models.gpirl import TOOLKIT_DEFAULTS, Flat, gpirl
from ...models.setup import check_num_inducing, choose_inducing, num_points, points_name
from .result import FitResult

__all__ = ["fit_gpirl", "minimize_lbfgs", "LBFGSInfo"]

_SITES = ("u", "kernel_log_inv_lengthscales", "kernel_log_variance")


class LBFGSInfo(dict):
    """What one :func:`minimize_lbfgs` run did (a plain dict with attribute access).

    Keys: ``iterations``, ``evaluations``, ``exitflag`` (minFunc's: 1
    optimality, 2 lack of progress, 0 a cap), ``message``, ``f0`` (the
    objective at the start), ``f`` (at the end), ``grad_l1`` (``|g|_1`` at the
    end), ``trace`` (objective after each iteration, ``f0`` first).
    """

    __getattr__ = dict.__getitem__


def _legal(v: np.ndarray | float) -> bool:
    return bool(np.all(np.isfinite(v)))


def _cubic_step(t: float, f: float, gtd: float, f_new: float, gtd_new: float) -> float:
    """minFunc's ``polyinterp`` for two points (0 and t) with values and slopes."""
    d1 = gtd + gtd_new - 3.0 * (f - f_new) / (0.0 - t)
    disc = d1 * d1 - gtd * gtd_new
    if disc < 0:  # complex root: the midpoint
        return 0.5 * t
    d2 = math.sqrt(disc)
    step = t - t * ((gtd_new + d2 - d1) / (gtd_new - gtd + 2.0 * d2))
    # MATLAB's max(NaN, 0) is 0 (the caller then clamps to 1e-3 of the trial).
    return min(max(step, 0.0), t) if not math.isnan(step) else 0.0


def _direction(g, dirs, stps, hdiag):
    """L-BFGS two-loop recursion: the approximate inverse Hessian times ``-g``."""
    q = -g
    al = np.empty(len(dirs))
    for i in range(len(dirs) - 1, -1, -1):
        al[i] = (dirs[i] @ q) / (stps[i] @ dirs[i])
        q = q - al[i] * stps[i]
    r = hdiag * q
    for i in range(len(dirs)):
        be = (stps[i] @ r) / (stps[i] @ dirs[i])
        r = r + dirs[i] * (al[i] - be)
    return r


def minimize_lbfgs(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: Any,
    *,
    tol_fun: float = 1e-5,
    tol_x: float = 1e-9,
    max_iter: int = 2000,
    max_evals: int = 4000,
    memory: int = 100,
    c1: float = 1e-4,
) -> tuple[np.ndarray, float, LBFGSInfo]:
    """Minimise ``fun`` by the toolkit's minFunc L-BFGS (see the module docstring).

    Args:
        fun: ``x (n,) -> (f, grad (n,))`` in float64.
        x0: (n,) starting point.
        tol_fun: minFunc's ``TolFun``: stop when ``sum|g| <= tol_fun``.
        tol_x: minFunc's ``TolX`` (step and function-change tolerance).
        max_iter: minFunc's ``MaxIter``: the most iterations.
        max_evals: minFunc's ``MaxFunEvals``: stop once more than this many
            evaluations of ``fun`` were made.
        memory: stored corrections (minFunc's ``Corr``).
        c1: Armijo sufficient-decrease constant.

    Returns:
        ``(x, f, info)``: the final point, its objective and an :class:`LBFGSInfo`.
    """
    x = np.array(x0, np.float64)
    f, g = fun(x)
    evals = 1
    trace = [f]

    def done(flag, msg, it):
        info = dict(iterations=it, evaluations=evals, exitflag=flag, message=msg)
        info.update(f0=trace[0], f=f, grad_l1=float(np.abs(g).sum()), trace=np.asarray(trace))
        return x, f, LBFGSInfo(info)

    if np.abs(g).sum() <= tol_fun:
        return done(1, "Optimality Condition below TolFun", 0)
    if not (_legal(f) and _legal(g)):
        return done(-1, "objective not finite at the starting point", 0)
    dirs, stps, hdiag = [], [], 1.0
    t, d, g_old, f_old = 1.0, None, None, None
    for i in range(1, max_iter + 1):
        if i == 1:
            d = -g
        else:
            y, s = g - g_old, t * d
            ys = y @ s
            if ys > 1e-10:
                if len(dirs) == memory:
                    dirs.pop(0)
                    stps.pop(0)
                dirs.append(s)
                stps.append(y)
                hdiag = ys / (y @ y)
            d = _direction(g, dirs, stps, hdiag)
        g_old = g
        gtd = g @ d
        if gtd > -tol_x:
            return done(2, "Directional Derivative below TolX", i)
        if i == 1:
            t = min(1.0, 1.0 / np.abs(g).sum())
        else:
            t = min(1.0, 2.0 * (f - f_old) / gtd)
            if t <= 0:
                t = 1.0
        f_old = f
        # Armijo backtracking (minFunc's ArmijoBacktrack, LS = 2).
        f_new, g_new = fun(x + t * d)
        evals += 1
        while not (_legal(f_new) and _legal(g_new)) or f_new > f + c1 * t * gtd:
            prev = t
            if not (_legal(f_new) and _legal(g_new)):
                t = 0.5 * t
            else:
                t = _cubic_step(t, f, gtd, f_new, g_new @ d)
            t = min(max(t, prev * 1e-3), prev * 0.6)
            f_new, g_new = fun(x + t * d)
            evals += 1
            if np.abs(t * d).sum() <= tol_x:
                t, f_new, g_new = 0.0, f, g
                break
        x = x + t * d
        f, g = f_new, g_new
        trace.append(f)
        if np.abs(g).sum() <= tol_fun:
            return done(1, "Optimality Condition below TolFun", i)
        if np.abs(t * d).sum() <= tol_x:
            return done(2, "Step Size below TolX", i)
        if abs(f - f_old) < tol_x:
            return done(2, "Function Value changing by less than TolX", i)
        if evals > max_evals:
            return done(0, "Exceeded Maximum Number of Function Evaluations", i)
    return done(0, "Exceeded Maximum Number of Iterations", max_iter)


#: gpirl options that only choose the inducing states (fixed here through Xu).
_SELECTION = ("inducing", "num_inducing", "seed")


def _unpack(x: jax.Array, Xu: jax.Array, F: int, learn: bool) -> dict[str, jax.Array]:
    """The toolkit's vector ``concat(u, log Lambda, [log beta])`` as gpirl's site values."""
    K = Xu.shape[0]
    out = {"Xu": Xu, "u": x[:K]}
    if learn:
        out.update(kernel_log_inv_lengthscales=x[K : K + F], kernel_log_variance=x[K + F])
    return out


@partial(jax.jit, static_argnames=("options",))
def _value_and_grad(x, X, Xu, mdp, pairs, options):
    """gpirl's negative log joint at the toolkit vector ``x``, and its gradient.

    Jitted at module level: fits of worlds of one shape share the compilation.
    ``options`` is a sorted tuple of gpirl's keyword options (less the inducing
    selection, which ``Xu`` fixes).
    """
    kwargs = dict(options)
    learn = bool(kwargs.get("learn_kernel", True))
    kwargs["num_inducing"] = Xu.shape[0]
    F = X.shape[-1]

    def nll(z):
        return -log_density(gpirl, (X, mdp, pairs), kwargs, _unpack(z, Xu, F, learn))[0]

    return jax.value_and_grad(nll)(x)


def _point_guide(values: dict[str, jax.Array]) -> tuple[AutoDelta, dict[str, np.ndarray]]:
    """An ``AutoDelta`` guide with the toolkit model's latent sites, at ``values``, and its params.

    AutoDelta takes from its model only the names, shapes and (real) supports
    of the latent sites, which it reads off a trace -- through numpyro's
    eager, slow to compile, gradient check of the model at the initial point.
    The guide is therefore set up on a stand-in model with the same sites
    (flat on the reals, as in ``gpirl``'s toolkit mode): it is the guide
    ``AutoDelta(gpirl)`` would be (same sites, same ``*_auto_loc`` params), and
    ``guide.median(params)`` gives ``values``.
    """
    latent = {k: jnp.asarray(values[k]) for k in _SITES if k in values}

    def latent_sites(*args: Any, **kwargs: Any) -> None:
        for name, value in latent.items():
            numpyro.sample(name, Flat(value, event_dim=value.ndim))

    guide = AutoDelta(latent_sites, init_loc_fn=init_to_value(values=latent))
    with handlers.trace() as tr, handlers.seed(rng_seed=0):
        guide()
    params = {k: np.asarray(s["value"]) for k, s in tr.items() if s["type"] == "param"}
    return guide, params


def fit_gpirl(
    features: Any,
    mdp: Any,
    demos: Any,
    *,
    seed: int = 0,
    initial_rewards: int = 5,
    restart_tol: float = 10.0,
    tol: float = 1e-5,
    tol_x: float = 1e-9,
    max_iter: int = 2000,
    max_evals: int = 4000,
    memory: int = 100,
    **model_kwargs: Any,
) -> FitResult:
    """Fit toolkit-mode :func:`~dgpirl_ppl.models.gpirl` by ``gpirlrun.m``'s scheme.

    Args:
        features: (S, F) state features, or (S, A, F) state-action features
            for a state-action reward (S, A) (the GP over the S * A pairs:
            the random starts are then ``rand`` over the pairs, the inducing
            points the demonstrated pairs topped up); cast to float64 when
            x64 is enabled, else float32.
        mdp: the MDP.
        demos: the demonstrations ((N, T, 2) pairs or ``Demonstrations``).
        seed: seeds the random starts and (passed to the model as ``seed``) the
            random top-up of the inducing states.
        initial_rewards: random starts (the toolkit's ``initial_rewards``).
        restart_tol: ``TolFun`` of the starts and the restart (the toolkit's
            ``restart_tolerance``, 10; an L1 norm of the gradient).
        tol: ``TolFun`` of the finalisation run (1e-5).
        tol_x: ``TolX`` of every run (1e-9, minFunc's default and the final run's).
        max_iter: minFunc's ``MaxIter``, the most L-BFGS iterations of every run.
        max_evals: minFunc's ``MaxFunEvals``, the most objective evaluations
            of every run.
        memory: minFunc's ``Corr``, the stored L-BFGS corrections.
        **model_kwargs: options of ``gpirl`` (``inducing``, ``num_inducing``,
            ``ard_init``, ``rbf_init``, ``noise_var``, ``learn_kernel``,
            ``sparsity_prior``, ``noise``, ``planner_tol``, ``rationality``).
            ``rationality`` must be a fixed positive number here (the
            objective is then that of the likelihood of ``rationality *
            reward``); ``rationality="learned"`` adds a latent site the
            toolkit's vector (u, log Lambda, log beta) does not hold, and is
            refused: fit it with ``AutoDelta`` through
            :func:`~dgpirl_ppl.inference.fit` instead.

    Returns:
        :class:`FitResult` with an ``AutoDelta`` guide (``predict_reward``
        accepts it). Its rows are the runs: ``initial_rewards`` starts, the
        restart, the finalisation run (``best_restart``, whose end point is
        ``params``). ``losses`` holds each run's objective per iteration;
        ``steps_run`` its L-BFGS iterations; ``converged`` whether the
        finalisation run met ``tol``; ``info["runs"]`` each run's
        :class:`LBFGSInfo` (less the trace) and ``info["best_start"]``.
    """
    t0 = time.perf_counter()
    if model_kwargs.get("hyperparameters", "toolkit") != "toolkit":
        raise ValueError("fit_gpirl fits gpirl's toolkit mode (hyperparameters='toolkit')")
    if isinstance(initial_rewards, bool) or int(initial_rewards) < 1:
        raise ValueError(f"initial_rewards must be a positive integer; got {initial_rewards!r}")
    if "rationality" in model_kwargs:
        rationality = check_rationality(model_kwargs["rationality"])
        if rationality == "learned":
            raise ValueError(
                "fit_gpirl: rationality='learned' is not supported by the toolkit's scheme, "
                "which optimises (u, log Lambda, log beta) only; pass a fixed positive "
                "rationality, or fit gpirl(rationality='learned') with an SVI guide, e.g. "
                "dgpirl_ppl.inference.fit(gpirl, AutoDelta(gpirl), features, mdp, demos, "
                "rationality='learned', ...)"
            )
        model_kwargs = {**model_kwargs, "rationality": rationality}
    model = gpirl
    kwargs = {**model_kwargs, "hyperparameters": "toolkit", "seed": int(seed)}
    X = jnp.asarray(np.asarray(features, np.float64), jnp.result_type(float))
    X = check_features(X, mdp)
    demos = check_demos(demos, mdp)
    if demos is None:
        raise ValueError("fit_gpirl needs demonstrations")
    X_np = np.asarray(X, np.float64)
    # the GP's points: the S states, or the S * A pairs of state-action features
    S, F = num_points(X_np), X_np.shape[-1]
    k = check_num_inducing(kwargs.get("num_inducing"), kwargs.get("inducing"), S, points_name(X_np))
    idx = choose_inducing(X_np, demos, k, kwargs.get("inducing"), int(seed))
    learn = bool(kwargs.get("learn_kernel", True))
    ard = float(kwargs.get("ard_init", TOOLKIT_DEFAULTS["ard_init"]))
    rbf = float(kwargs.get("rbf_init", TOOLKIT_DEFAULTS["rbf_init"]))
    hyp0 = np.r_[np.full(F, math.log(ard)), math.log(rbf)] if learn else np.zeros(0)

    args = (X, mdp, demos)
    Xu = jnp.asarray(feature_points(X_np)[idx], X.dtype)

    # Options that shape the objective (static); the inducing choice is in Xu.
    options = tuple(sorted((n, v) for n, v in kwargs.items() if n not in _SELECTION))
    pairs = demos.as_array()

    def fun(x):
        v, g = _value_and_grad(jnp.asarray(x, X.dtype), X, Xu, mdp, pairs, options)
        return float(v), np.asarray(g, np.float64)

    opts = dict(tol_x=tol_x, max_iter=max_iter, max_evals=max_evals, memory=memory)
    rng = np.random.default_rng(int(seed))
    runs, best_f, best_x, best_start = [], math.inf, None, -1
    for r in range(int(initial_rewards)):
        reward = rng.random(S)
        if r == 0:
            reward = reward - reward.mean()
        x, f, info = minimize_lbfgs(fun, np.r_[reward[idx], hyp0], tol_fun=restart_tol, **opts)
        runs.append(("start", info))
        if f < best_f:
            best_f, best_x, best_start = f, x, r
    if best_x is None:
        raise FloatingPointError("fit_gpirl: the objective is not finite at any start")
    x, f, info = minimize_lbfgs(fun, np.r_[best_x[: len(idx)], hyp0], tol_fun=restart_tol, **opts)
    runs.append(("restart", info))
    if f < best_f:
        best_f, best_x, best_start = f, x, int(initial_rewards)
    x, f, info = minimize_lbfgs(fun, best_x, tol_fun=tol, **opts)
    runs.append(("final", info))

    guide, params = _point_guide(_unpack(jnp.asarray(x, X.dtype), Xu, F, learn))
    params["Xu"] = np.asarray(Xu)  # toolkit mode's one parameter site
    traces = [i["trace"] for _, i in runs]
    losses = np.full((len(runs), max(len(tr) for tr in traces)), np.nan)
    for row, tr in zip(losses, traces, strict=True):
        row[: len(tr)] = tr
    finals = np.array([i["f"] for _, i in runs])
    conv = np.array([i["exitflag"] == 1 for _, i in runs])
    info = {
        "scheme": "gpirlrun",
        "optimizer": "minFunc lbfgs (port)",
        "loss": "negative log joint (gpirlopt)",
        "guide": "AutoDelta",
        "model": "gpirl",
        "restart_tol": restart_tol,
        "tol": tol,
        "tol_x": tol_x,
        "best_start": best_start,
        "inducing": idx.tolist(),
        "runs": [
            {"stage": stage, **{k2: v for k2, v in i.items() if k2 != "trace"}} for stage, i in runs
        ],
    }
    return FitResult(
        params=params,
        losses=losses,
        final_losses=finals,
        scores=finals,
        best_restart=len(runs) - 1,
        seconds=time.perf_counter() - t0,
        converged=bool(conv[-1]),
        restart_converged=conv,
        steps_run=np.array([i["iterations"] for _, i in runs], np.int64),
        rejected=np.zeros(len(runs), np.int64),
        seed=int(seed),
        info=info,
        model=model,
        guide=guide,
        model_args=args,
        model_kwargs=kwargs,
    )
