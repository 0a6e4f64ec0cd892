"""Fitting reward models by SVI: chunked, jitted steps; restarts; early stopping; safe steps.

:func:`fit` runs stochastic variational inference on any NumPyro program and
guide with an optax optimiser (Adam by default) or a NumPyro optimiser. The
step loop is one ``jit``-compiled ``lax.scan`` over a chunk of steps, compiled
once per call and reused for every chunk and every restart; the progress bar
and the early-stopping test run on the host between chunks.

A step whose loss or gradients are not finite, or whose update would make a
parameter non-finite, is rejected (counted in :attr:`FitResult.rejected`,
recorded as NaN in the loss trace). When the loss is not finite at the current
point -- the previous update jumped somewhere bad -- the optimiser goes back to
the last point where it was (NumPyro's ``stable_update`` would stay put at the
bad point and reject every later step). The returned parameters are always ones
at which the loss and its gradients were evaluated and found finite, so a fit
never returns NaN parameters; if no such point was ever found,
:func:`fit` raises ``FloatingPointError``.

L-BFGS (``optax.lbfgs()``) is supported for deterministic losses -- the
library's ``PaperBound``, or ``Trace_ELBO`` with an ``AutoDelta``/
``AutoLaplaceApproximation`` guide. Its line search needs ``value``, ``grad``
and ``value_fn``, which are passed to every optax ``update``; the value and
gradient it stores are reused (``optax.value_and_grad_from_state``), and the
loss is evaluated with one fixed random key per restart, so even a Monte-Carlo
ELBO becomes a fixed (common-random-numbers) objective under L-BFGS.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import optax
from jax import lax
from numpyro.infer import SVI, Trace_ELBO
from numpyro.optim import _NumPyroOptim
from tqdm.auto import tqdm

from .result import FitResult

__all__ = ["FitResult", "fit"]

#: Tolerance of the convergence test reported when ``fit`` is given ``tol=None``.
REPORT_TOL = 1e-4
_SKIP, _STEP, _EVAL = 0, 1, 2


# -- optimiser adapters ----------------------------------------------------------
class _Optax:
    """optax transformation; state ``(params, opt_state)`` over unconstrained params."""

    def __init__(self, tx: optax.GradientTransformation):
        self.tx = optax.with_extra_args_support(tx)
        self.linesearch = False

    def init(self, params):
        opt_state = self.tx.init(params)
        try:  # L-BFGS and other line searches store the value and grad they found
            self.linesearch = (
                optax.tree.get(opt_state, "value") is not None
                and optax.tree.get(opt_state, "grad") is not None
            )
        except KeyError:
            self.linesearch = False
        return params, opt_state

    @staticmethod
    def params(state):
        return state[0]

    def step(self, f, state):
        params, opt_state = state
        if self.linesearch:
            value, grads = optax.value_and_grad_from_state(f)(params, state=opt_state)
        else:
            value, grads = jax.value_and_grad(f)(params)
        updates, opt_state = self.tx.update(
            grads, opt_state, params, value=value, grad=grads, value_fn=f
        )
        return value, grads, (optax.apply_updates(params, updates), opt_state)


class _NumPyro:
    """A NumPyro optimiser (``numpyro.optim.Adam`` ..., ``Minimize``)."""

    linesearch = False

    def __init__(self, optim: _NumPyroOptim):
        self.optim = optim

    def init(self, params):
        return self.optim.init(params)

    def params(self, state):
        return self.optim.get_params(state)

    def step(self, f, state):
        (value, _), new = self.optim.eval_and_update(lambda p: (f(p), None), state)
        return value, None, new


def _adapter(optimizer):
    if optimizer is None:
        return _Optax(optax.adam(1e-2))
    if isinstance(optimizer, optax.GradientTransformation):
        return _Optax(optimizer)
    if isinstance(optimizer, _NumPyroOptim):
        return _NumPyro(optimizer)
    raise TypeError(
        "optimizer must be an optax GradientTransformation or a numpyro.optim optimiser; "
        f"got {type(optimizer).__name__}"
    )


# -- helpers ---------------------------------------------------------------------
def _all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


def _select(pred, a, b):
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


def _same_values(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether two parameter dicts hold the same arrays."""
    return a.keys() == b.keys() and all(
        np.shape(a[k]) == np.shape(b[k]) and np.array_equal(np.asarray(a[k]), np.asarray(b[k]))
        for k in a
    )


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")
    return int(value)


def _relative_change(trace: np.ndarray, window: int) -> float | None:
    """Relative change of the window mean between the last two windows (None: too short)."""
    if trace.size < 2 * window:
        return None
    before, last = trace[-2 * window : -window], trace[-window:]
    if np.isnan(last).any() or np.isnan(before).all():
        return math.inf
    a, b = float(np.nanmean(before)), float(np.nanmean(last))
    return abs(b - a) / max(abs(a), abs(b), 1e-12)


def _score(trace: np.ndarray, final: float, window: int) -> float:
    tail = trace[-(window - 1) :] if window > 1 else trace[:0]
    values = np.concatenate([tail[np.isfinite(tail)], [final]])
    return float(np.mean(values)) if np.isfinite(final) else math.inf


def _describe(obj: Any) -> str:
    if isinstance(obj, optax.GradientTransformation):
        return "optax transformation"
    return type(obj).__name__


# -- fit -------------------------------------------------------------------------
def fit(
    model: Callable,
    guide: Callable,
    *model_args: Any,
    steps: int,
    optimizer: Any = None,
    loss: Any = None,
    seed: int = 0,
    restarts: int = 1,
    progress: bool = True,
    tol: float | None = None,
    window: int = 20,
    chunk_size: int | None = None,
    init_params: Mapping[str, Any] | FitResult | None = None,
    **model_kwargs: Any,
) -> FitResult:
    """Fit ``guide`` to ``model`` by SVI, with restarts, early stopping and safe steps.

    Args:
        model: a NumPyro program, e.g. ``dgpirl_ppl.models.maxent``.
        guide: its guide (an AutoGuide, ``PaperGuide``, or any guide program).
        *model_args: positional arguments of model and guide, e.g.
            ``features (S, F), mdp, demos``.
        steps: the maximum number of optimisation steps per restart.
        optimizer: an optax ``GradientTransformation`` (default
            ``optax.adam(1e-2)``; ``optax.lbfgs()`` for deterministic losses)
            or a ``numpyro.optim`` optimiser.
        loss: the objective, default ``numpyro.infer.Trace_ELBO()``; any
            object with ``loss(rng_key, params, model, guide, *args, **kwargs)``
            (e.g. ``PaperBound()``).
        seed: base seed; restart ``r`` uses ``seed + r`` for its
            initialisation and loss samples, so a restart can be rerun alone
            with ``fit(..., seed=seed + r, restarts=1)`` and a fresh guide.
            (AutoGuides fix their initial values on first use; restarts after
            the first re-initialise a shallow copy of the guide.)
        restarts: independent runs; the one with the lowest score (see
            :class:`FitResult`) is kept. Restarts differ only through the
            key: a guide that initialises from the data alone (PaperGuide)
            repeats one run under a deterministic loss, and ``fit`` warns.
        progress: show a tqdm progress bar with the loss.
        tol: stop a restart early once the relative change of the
            window-averaged loss falls below ``tol`` (checked after each chunk).
        window: steps per averaging window, for early stopping and restart
            selection (use 1 for a deterministic loss if you like).
        chunk_size: steps per compiled ``lax.scan`` chunk (the progress bar and
            the stopping test update between chunks); default
            ``clip(ceil(steps / 10), 1, 100)``.
        init_params: ``{name: constrained value}`` or a :class:`FitResult`
            (resume a saved fit) to start every restart from. Optimiser state
            (e.g. Adam's moments) is not saved and restarts afresh.
        **model_kwargs: keyword arguments of model and guide.

    Returns:
        :class:`FitResult`.

    Raises:
        FloatingPointError: when no restart ever reached a point with a finite
            loss and finite gradients.
    """
    if not callable(model):
        raise TypeError(f"model must be callable; got {type(model).__name__}")
    if not callable(guide):
        raise TypeError(f"guide must be callable; got {type(guide).__name__}")
    steps = _positive_int("steps", steps)
    restarts = _positive_int("restarts", restarts)
    window = _positive_int("window", window)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed must be an integer; got {seed!r}")
    if tol is not None and (not np.isfinite(tol) or tol <= 0):
        raise ValueError(f"tol must be a positive number or None; got {tol!r}")
    chunk = (
        int(np.clip(math.ceil(steps / 10), 1, 100))
        if chunk_size is None
        else min(_positive_int("chunk_size", chunk_size), steps)
    )
    loss = Trace_ELBO() if loss is None else loss
    if not callable(getattr(loss, "loss", None)):
        raise TypeError(
            f"loss must have a loss(rng_key, params, model, guide, ...) method; got {loss!r}"
        )
    if isinstance(init_params, FitResult):
        init_params = init_params.params
    if init_params is not None:
        if not isinstance(init_params, Mapping):
            raise TypeError("init_params must be a dict of parameter values or a FitResult")
        init_params = {k: jnp.asarray(v) for k, v in init_params.items()}
    opt = _adapter(optimizer)

    t0 = time.perf_counter()
    svi = SVI(model, guide, numpyro.optim.SGD(1.0), loss)
    chunk_fn = constrain_fn = None
    traces, finals, rejected, steps_run, conv, results = [], [], [], [], [], []
    for r in range(restarts):
        init_key, run_key = jax.random.split(jax.random.PRNGKey(int(seed) + r))
        if r > 0 and hasattr(guide, "prototype_trace"):
            # AutoGuides draw their initial values once, on first use, and keep
            # them: re-initialise a copy so that each restart starts afresh.
            fresh = copy.copy(guide)
            fresh.prototype_trace = None
            svi = SVI(model, fresh, numpyro.optim.SGD(1.0), loss)
        state0 = svi.init(init_key, *model_args, init_params=init_params, **model_kwargs)
        if state0.mutable_state is not None:
            raise NotImplementedError("fit does not support models or guides with mutable sites")
        if chunk_fn is None:
            constrain_fn = svi.constrain_fn
            chunk_fn = _make_chunk_fn(
                opt, loss, model, guide, model_args, model_kwargs, constrain_fn
            )
        start = svi.optim.get_params(state0.optim_state)
        if r == 0:
            first_start = start
        elif r == 1 and _same_values(start, first_start):
            warnings.warn(
                "restart 2 starts from the same values as restart 1: "
                f"{getattr(guide, '__name__', type(guide).__name__)} initialises without "
                "the random key, so with a deterministic loss (e.g. PaperBound) every "
                "restart repeats one run; vary init_params or a model option (e.g. seed) "
                "between calls instead",
                UserWarning,
                stacklevel=2,
            )
        cur = opt.init(start)
        carry = {
            "cur": cur,
            "good": cur,
            "good_loss": jnp.asarray(jnp.inf, jnp.result_type(float)),
            "has_good": jnp.array(False),
            "rejected": jnp.array(0, jnp.int32),
        }
        trace = np.full(steps, np.nan)
        done, stop = 0, False
        bar = tqdm(total=steps, desc=f"fit {r + 1}/{restarts}", disable=not progress, leave=True)
        while done < steps and not stop:
            n = min(chunk, steps - done)
            idx = jnp.arange(done, done + chunk, dtype=jnp.int32)
            mode = jnp.where(jnp.arange(chunk) < n, _STEP, _SKIP).astype(jnp.int32)
            carry, chunk_losses = chunk_fn(carry, run_key, (idx, mode))
            trace[done : done + n] = np.asarray(chunk_losses)[:n]
            done += n
            bar.update(n)
            recent = trace[max(0, done - n) : done]
            if np.isfinite(recent).any():
                bar.set_postfix_str(f"loss {np.nanmean(recent):.5g}", refresh=False)
            if tol is not None:
                change = _relative_change(trace[:done], window)
                stop = change is not None and change < tol
        bar.close()
        # One evaluation-only step scores the final iterate (accepting it if finite).
        mode = jnp.zeros(chunk, jnp.int32).at[0].set(_EVAL)
        carry, _ = chunk_fn(carry, run_key, (jnp.full(chunk, done, jnp.int32), mode))
        change = _relative_change(trace[:done], window)
        traces.append(trace)
        finals.append(float(carry["good_loss"]) if bool(carry["has_good"]) else math.nan)
        rejected.append(int(carry["rejected"]))
        steps_run.append(done)
        conv.append(change is not None and change < (REPORT_TOL if tol is None else tol))
        results.append(constrain_fn(opt.params(carry["good"])) if bool(carry["has_good"]) else None)

    finals_np = np.asarray(finals)
    scores = np.array(
        [_score(t[:d], f, window) for t, d, f in zip(traces, steps_run, finals, strict=True)]
    )
    if not np.isfinite(scores).any():
        raise FloatingPointError(
            f"fit: no restart reached a point with a finite loss and finite gradients "
            f"({restarts} restart(s), {steps} steps each); check the model at its initial "
            "parameters, or lower the learning rate"
        )
    best = int(np.nanargmin(np.where(np.isfinite(scores), scores, np.nan)))
    for r, count in enumerate(rejected):
        if count:
            warnings.warn(
                f"fit: restart {r} rejected {count} of {steps_run[r]} steps with a non-finite "
                "loss, gradient or update (its parameters were kept at the last finite point); "
                "the learning rate may be too large",
                RuntimeWarning,
                stacklevel=2,
            )
    params = {k: np.asarray(v) for k, v in results[best].items()}
    info = {
        "optimizer": _describe(optimizer) if optimizer is not None else "optax.adam(1e-2)",
        "loss": type(loss).__name__,
        "guide": type(guide).__name__,
        "model": getattr(model, "__name__", type(model).__name__),
        "steps": steps,
        "restarts": restarts,
        "tol": tol,
        "window": window,
        "chunk_size": chunk,
        "linesearch": bool(opt.linesearch),
        "init_params": init_params is not None,
    }
    return FitResult(
        params=params,
        losses=np.stack(traces),
        final_losses=finals_np,
        scores=scores,
        best_restart=best,
        seconds=time.perf_counter() - t0,
        converged=bool(conv[best]),
        restart_converged=np.asarray(conv, dtype=bool),
        steps_run=np.asarray(steps_run, dtype=np.int64),
        rejected=np.asarray(rejected, dtype=np.int64),
        seed=int(seed),
        info=info,
        model=model,
        guide=guide,
        model_args=tuple(model_args),
        model_kwargs=dict(model_kwargs),
    )


def _make_chunk_fn(opt, loss, model, guide, args, kwargs, constrain_fn):
    """A jitted ``(carry, key, (idx, mode)) -> (carry, losses)`` scan over one chunk.

    ``mode`` per step: 0 skip (padding of the last chunk), 1 optimisation
    step, 2 evaluate the current point only. A step evaluates the loss and
    gradients at the current point ``cur``; if they are finite, ``cur``
    becomes the ``good`` point and the update is applied (kept only if the new
    parameters are finite). If they are not, ``cur`` returns to the last good
    point and the step is counted as rejected.
    """

    def loss_at(key, uparams):
        return loss.loss(key, constrain_fn(uparams), model, guide, *args, **kwargs)

    def run(base_key, carry, idx, mode):
        key = base_key if opt.linesearch else jax.random.fold_in(base_key, idx)
        cur = carry["cur"]
        value, grads, new = opt.step(lambda p: loss_at(key, p), cur)
        value = value.astype(carry["good_loss"].dtype)
        ok = jnp.isfinite(value) & (_all_finite(grads) if grads is not None else True)
        new_ok = _all_finite(opt.params(new)) & (mode == _STEP)
        out = {
            "good": _select(ok, cur, carry["good"]),
            "good_loss": jnp.where(ok, value, carry["good_loss"]),
            "has_good": carry["has_good"] | ok,
            "cur": _select(ok, _select(new_ok, new, cur), carry["good"]),
            "rejected": carry["rejected"] + ((mode == _STEP) & ~(ok & new_ok)).astype(jnp.int32),
        }
        nan = jnp.asarray(jnp.nan, carry["good_loss"].dtype)
        return out, jnp.where(ok & (new_ok | (mode != _STEP)), value, nan)

    def body(base_key, carry, x):
        idx, mode = x
        nan = jnp.asarray(jnp.nan, carry["good_loss"].dtype)
        return lax.cond(
            mode > _SKIP,
            lambda c: run(base_key, c, idx, mode),
            lambda c: (c, nan),
            carry,
        )

    @jax.jit
    def chunk_fn(carry, base_key, xs):
        return lax.scan(lambda c, x: body(base_key, c, x), carry, xs)

    return chunk_fn
