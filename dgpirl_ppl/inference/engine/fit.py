"""Fitting reward models by SVI: chunked, jitted steps; restarts; early stopping; safe steps.

:func:`fit` runs stochastic variational inference on any NumPyro program and
guide with an optax optimiser (Adam by default) or a NumPyro optimiser. The
step loop is one ``jit``-compiled ``lax.scan`` over a chunk of steps, compiled
once per call and reused for every chunk and every restart; the progress bar
and the early-stopping test run on the host between chunks.

A step whose loss or gradients are not finite, or whose update would make a
parameter non-finite, is rejected (counted in :attr:`FitResult.rejected`,
recorded as NaN in the loss trace), and it is never replayed exactly: under a
deterministic loss (``PaperBound``, ``Trace_ELBO`` with an ``AutoDelta``, any
loss under L-BFGS) the same step would be rejected again for ever. ``fit``
keeps a step scale that multiplies every update: it starts at 1, halves at
each rejection (down to 2**-64) and doubles back, to at most 1, at each
accepted step. When the loss is not finite at the current point -- the
previous update jumped somewhere bad -- the point backtracks halfway towards
the last good one (NumPyro's ``stable_update`` would stay at the bad point and
reject every later step). When the update from a good point would make the
parameters non-finite, it is retried at half the scale; a line-search method
(L-BFGS) also restarts its curvature memory there, since a quasi-Newton
direction that is not finite comes from a memory gone bad. The returned
parameters are always ones at which the loss and its gradients were evaluated
and found finite, so a fit never returns NaN parameters; if no such point was
ever found, :func:`fit` raises ``FloatingPointError``.

L-BFGS (``optax.lbfgs()``) is supported for deterministic losses -- the
library's ``PaperBound``, or ``Trace_ELBO`` with an ``AutoDelta``/
``AutoLaplaceApproximation`` guide. Its line search needs ``value``, ``grad``
and ``value_fn``, which are passed to every optax ``update``; the value and
gradient it stores are reused (``optax.value_and_grad_from_state``), and the
loss is evaluated with one fixed random key per restart, so even a Monte-Carlo
ELBO becomes a fixed (common-random-numbers) objective under L-BFGS. (When a
rejection has scaled a step, the stored value and gradient, which belong to the
point the line search chose, are evaluated afresh at the point taken.)

A soft solve of the loss that stops at its ``max_iter`` warns
(:class:`~dgpirl_ppl.mdp.planning.ConvergenceWarning`, one warning a step)
after its chunk, on the host: the compiled steps return their solves'
convergence with their losses instead of calling back to the host, so they can
be kept in JAX's persistent compilation cache (a line search's own
evaluations still call back; DESIGN-NOTES.md).

The optimiser adapters live in :mod:`.optimizers`, the compiled chunk of steps
in :mod:`._steps`, each restart's start and the result over the restarts in
:mod:`.restarts`.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpyro
from numpyro.infer import SVI
from tqdm.auto import tqdm

from ...models.starts import create_at_starts
from ._programs import noting_padding, pad_demonstration_args
from ._starts import _check_same_structure, _first_same, _restart_inits, _same_start_message
from ._steps import (
    _EVAL,
    _chunk_inputs,
    _make_chunk_fn,
    _restart_keys,
    _warm_start_mode,
    _warm_starts,
    _warn_chunk,
)
from ._threads import with_blas_threads
from .initialization import with_declared_starts
from .optimizers import _adapter
from .restarts import REPORT_TOL as REPORT_TOL
from .restarts import (
    _average_from,
    _fresh,
    _info,
    _initial_carry,
    _outcome,
    _relative_change,
    _result,
    _settings,
    _start,
)
from .restarts import merge_model_kwargs as merge_model_kwargs
from .restarts import positive_int as positive_int
from .result import FitResult

__all__ = ["FitResult", "fit"]


# -- fit -------------------------------------------------------------------------
@with_blas_threads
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
    init_params: Mapping[str, Any]
    | FitResult
    | Sequence[Mapping[str, Any] | FitResult]
    | None = None,
    warm_start: bool | str | int = "auto",
    average_from: int | None = None,
    pad_demonstrations: bool = True,
    world_inputs: bool = False,
    model_kwargs: Mapping[str, Any] | None = None,
    **kwargs: Any,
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
            :class:`FitResult`) is kept. Restarts differ through the key,
            and through ``init_params`` when it gives one start per restart:
            a guide that initialises from the data alone (PaperGuide) repeats
            one run under a deterministic loss unless given such starts, and
            ``fit`` warns when two restarts start from the same values.
        progress: show a tqdm progress bar with the loss.
        tol: stop a restart early once the relative change of the
            window-averaged loss falls below ``tol`` (checked after each chunk).
        window: steps per averaging window, for early stopping and restart
            selection (use 1 for a deterministic loss if you like).
        chunk_size: steps per compiled ``lax.scan`` chunk (the progress bar and
            the stopping test update between chunks); default
            ``clip(ceil(steps / 10), 1, 100)``.
        init_params: ``{name: constrained value}`` or a :class:`FitResult`
            (resume a saved fit) to start every restart from, or a list/tuple
            of ``restarts`` of them, one per restart, to start each restart
            somewhere else. The compiled step function is shared by all
            restarts, so every restart's parameters must have the same names,
            shapes and dtypes (``ValueError`` otherwise). Optimiser state
            (e.g. Adam's moments) is not saved and restarts afresh.
        warm_start: start each step's soft value iterations (the likelihood's
            planner) from the previous step's solutions, carried in the fit's
            state (:func:`~dgpirl_ppl.mdp.planning.warm_starts`): about a
            third fewer forward iterations on a DGP-IRL fit. The solutions
            are the same fixed points to the planner's tolerance, so a fit
            differs from the cold-started one in roundoff only (which a
            non-convex fit can amplify, as any roundoff). ``True`` needs an
            optimiser without a line search and a loss that runs the same
            solves at every step, outside any transformation of its own
            (``ValueError`` otherwise); ``"auto"`` (the default) warm-starts
            where that holds, an argument is an MDP of at least
            ``WARM_START_STATES`` (4,096) states and so is every solve, and
            is cold otherwise (so a model that builds its MDP inside,
            from arguments that are not one, is fitted cold: pass ``True``);
            an integer n >= 0 as ``"auto"`` with n states in place of 4,096
            (``run_method("maxent")`` uses 0: on a 32x32 world a MaxEnt fit
            took a quarter less time warm, with the same EVDs to four
            digits); ``False`` never. ``info["warm_start"]`` says what was
            done.
        average_from: return the mean of the iterates instead of the last one
            (Polyak-Ruppert tail averaging): the points at which the steps
            from this step index on (0-based; 0 averages them all) found a
            finite loss and gradient, averaged in unconstrained space and
            scored by the final evaluation (``final_losses``). The steps
            themselves, and so ``losses``, are those of the fit without it.
            Where the mean's loss is not finite the last finite iterate is
            kept. ``None`` (the default): the last iterate. Must be below
            ``steps``; a fit stopped early by ``tol`` averages the part of
            the tail it ran.
        pad_demonstrations: pad every
            :class:`~dgpirl_ppl.mdp.Demonstrations` among ``model_args``
            with empty trajectories, to the count
            :func:`~dgpirl_ppl.mdp.demonstration_bucket` gives (4, 16 or 64
            demonstrations of 8 steps: 64), while fitting. The likelihood is
            unchanged (it gains exact zeros), and the demonstrations are
            inputs of the compiled steps (the world's arrays are constants),
            so fits on one world with other demonstrations, or other numbers
            of them, run one compiled program (DESIGN-NOTES.md, "One program
            for a world's demonstrations").
            ``False`` for a model that fixes the number of demonstrations
            (a plate of its own size) or has a latent site per
            demonstration. The result's ``model_args`` are those given.
        world_inputs: make every array among ``model_args`` (the features,
            the MDP's arrays) an input of the compiled steps as well, so that
            a fit on another world of the same shapes runs the same compiled
            program instead of compiling its own (a MaxEnt fit on a new
            32x32 world: about 1 s instead of 2.3 s). The default keeps
            them constants, which XLA folds: the two differ in roundoff only,
            which a non-convex fit can amplify, so ``run_method`` turns it on
            for ``maxent`` alone (its concave likelihood ends at one optimum).
            A model that reads its arguments' values while it is traced
            (``np.asarray(features)``) needs the default.
        model_kwargs: keyword arguments of model and guide as a dict, for
            a model option whose name is one of ``fit``'s own (the model's
            ``seed``: ``model_kwargs={"seed": 3}``); merged with ``**kwargs``.
        **kwargs: keyword arguments of model and guide (``layers=(3, 2)``).

    Returns:
        :class:`FitResult`.

    Raises:
        FloatingPointError: when no restart ever reached a point with a finite
            loss and finite gradients.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed must be an integer; got {seed!r}")
    if not isinstance(world_inputs, bool | np.bool_):
        raise TypeError(f"world_inputs must be True or False; got {world_inputs!r}")
    model_kwargs = merge_model_kwargs(model_kwargs, kwargs)
    steps, restarts, window, chunk, loss = _settings(
        model, guide, steps, restarts, window, tol, chunk_size, loss
    )
    average_from = _average_from(average_from, steps)
    inits = _restart_inits(init_params, restarts)
    opt = _adapter(optimizer)
    warm_start = _warm_start_mode(warm_start)

    t0 = time.perf_counter()
    given_args = model_args
    if pad_demonstrations:
        model_args = pad_demonstration_args(model_args)
    guide = with_declared_starts(guide, model, model_args, model_kwargs)
    program = create_at_starts(model)  # its parameters created at its starts
    svi = SVI(program, guide, numpyro.optim.SGD(1.0), loss)
    chunk_fn = constrain_fn = None
    warned_same = False
    traces, finals, rejected, steps_run, results = [], [], [], [], []
    for r in range(restarts):
        init_key, run_key = _restart_keys(int(seed) + r)
        if r > 0 and hasattr(guide, "prototype_trace"):
            svi = SVI(program, _fresh(guide), numpyro.optim.SGD(1.0), loss)
        with noting_padding(r == 0 and model_args is not given_args):
            start, frozen = _start(svi, init_key, model_args, inits[r], model_kwargs)
        if chunk_fn is None:
            constrain_fn = svi.constrain_fn
            chunk_fn = _make_chunk_fn(opt, loss, model, guide, model_args, model_kwargs,
                                      constrain_fn, average_from, world_inputs)  # fmt: skip
        if r == 0:
            starts = [start]
        else:
            _check_same_structure(start, starts[0], r)
            same = _first_same(start, starts)
            if same is not None and not warned_same:
                warned_same = True
                # stacklevel 3: fit's caller, past the BLAS-threads wrapper
                warnings.warn(_same_start_message(r, same, guide, inits), UserWarning, stacklevel=3)
            starts.append(start)
        carry = _initial_carry(opt, start, frozen, average_from)
        if r == 0:  # after the optimiser's init, which tells whether it line-searches
            solves = _warm_starts(opt, loss, model, guide, model_args, model_kwargs,
                                  constrain_fn, start, run_key, warm_start)  # fmt: skip
        carry["starts"] = solves
        trace = np.full(steps, np.nan)
        done, stop = 0, False
        bar = tqdm(total=steps, desc=f"fit {r + 1}/{restarts}", disable=not progress, leave=True)
        while done < steps and not stop:
            n = min(chunk, steps - done)
            carry, (chunk_losses, reports) = chunk_fn(carry, run_key, _chunk_inputs(done, n, chunk))
            _warn_chunk(reports, n, stacklevel=4)  # fit's caller (past the BLAS wrapper)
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
        # One evaluation-only step scores the final iterate, or the tail's mean
        # with average_from (accepting it if finite).
        carry, (_, reports) = chunk_fn(carry, run_key, _chunk_inputs(done, 1, chunk, _EVAL))
        _warn_chunk(reports, 1, stacklevel=4)
        traces.append(trace)
        steps_run.append(done)
        final, count, params = _outcome(opt, carry, constrain_fn)
        finals.append(final)
        rejected.append(count)
        results.append(params)
    info = _info(optimizer, loss, guide, model, opt, steps=steps, restarts=restarts, tol=tol,
                 window=window, chunk_size=chunk, init_params=inits[0] is not None,
                 warm_start=bool(solves), average_from=average_from)  # fmt: skip
    return _result(
        traces, steps_run, finals, rejected, results, window, tol, time.perf_counter() - t0,
        seed=seed, info=info, model=model, guide=guide, model_args=given_args,
        model_kwargs=model_kwargs,
    )  # fmt: skip
