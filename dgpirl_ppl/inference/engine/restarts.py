"""What :func:`~dgpirl_ppl.inference.fit` and :func:`~dgpirl_ppl.inference.fit_batch`
share around their steps: restarts set up and their results assembled.

Their common arguments checked (``_settings``, ``_average_from``,
``merge_model_kwargs``); each restart's start (``_start``: its initial
parameters, those declared frozen; ``_fresh``: an AutoGuide re-initialised)
and the chunk function's carry there (``_initial_carry``); a finished
restart's outcome (``_outcome``); and the :class:`FitResult` of the best
restart by score, with the early-stopping test and its report (``_result``,
``_relative_change``, ``REPORT_TOL``) and the fit's ``info`` (``_info``).
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import Trace_ELBO
from numpyro.primitives import Messenger

from ..variational.bound import _AtPointValues
from ..variational.guides import PaperGuide
from ._compiled import compiled
from .optimizers import _describe
from .result import FitResult

__all__ = ["REPORT_TOL", "merge_model_kwargs", "positive_int"]


#: Tolerance of the convergence test reported when ``fit`` is given ``tol=None``.
REPORT_TOL = 1e-4


# -- helpers ---------------------------------------------------------------------
def _strong(tree):
    """``tree`` without weak types: every restart's carry then has one signature, so
    the chunk function compiled for the first is reused (a weak-typed carry would
    also come out of the first chunk strong, forcing a second compilation)."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.result_type(x)), tree)


class _FrozenNames(Messenger):
    """Records the names of the parameters declared ``frozen=True`` (stored, never trained)."""

    def __init__(self):
        super().__init__()
        self.names: set[str] = set()

    def process_message(self, msg):
        if msg["type"] == "param" and msg["kwargs"].get("frozen"):
            self.names.add(msg["name"])


class _EagerInits(Messenger):
    """Computes each parameter's lazy initial value eagerly, even inside ``jit``
    (``jax.ensure_compile_time_eval``; what depends on a traced value, e.g. a
    key split inside ``jit``, is traced as before). NumPyro passes a lazy
    ``init`` as the site's ``fn`` with no ``args``."""

    def process_message(self, msg):
        if msg["type"] == "param" and not msg["args"]:  # a lazy init (numpyro.param's fn)
            init = msg["fn"]

            def eager(*args, **kwargs):
                with jax.ensure_compile_time_eval():
                    return init(*args, **kwargs)

            msg["fn"] = eager


def positive_int(name: str, value: Any) -> int:
    """``value`` as an ``int``, checked positive (``ValueError`` naming ``name``)."""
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


def _settings(model, guide, steps, restarts, window, tol, chunk_size, loss):
    """fit's (and fit_batch's) common arguments checked: steps, restarts, window,
    the chunk length and the loss."""
    if not callable(model):
        raise TypeError(f"model must be callable; got {type(model).__name__}")
    if not callable(guide):
        raise TypeError(f"guide must be callable; got {type(guide).__name__}")
    steps = positive_int("steps", steps)
    restarts = positive_int("restarts", restarts)
    window = positive_int("window", window)
    if tol is not None and (not np.isfinite(tol) or tol <= 0):
        raise ValueError(f"tol must be a positive number or None; got {tol!r}")
    chunk = (
        int(np.clip(math.ceil(steps / 10), 1, 100))
        if chunk_size is None
        else min(positive_int("chunk_size", chunk_size), steps)
    )
    loss = site_ordered(Trace_ELBO() if loss is None else loss)
    if not callable(getattr(loss, "loss", None)):
        raise TypeError(
            f"loss must have a loss(rng_key, params, model, guide, ...) method; got {loss!r}"
        )
    return steps, restarts, window, chunk, loss


class _SiteOrderedELBO(Trace_ELBO):
    """NumPyro's ``Trace_ELBO`` with its per-site terms summed in the order of
    the sites' names (the same terms; only the order of the additions differs)."""

    def __init__(self, like: Trace_ELBO):
        super().__init__(
            num_particles=like.num_particles,
            vectorize_particles=like.vectorize_particles,
            multi_sample_guide=like.multi_sample_guide,
            sum_sites=False,
        )

    def loss_with_mutable_state(self, *args, **kwargs):
        out = super().loss_with_mutable_state(*args, **kwargs)
        terms = out["loss"]
        total = sum((terms[name] for name in sorted(terms)), start=jnp.array(0.0))
        return {**out, "loss": total}


def site_ordered(loss):
    """``loss``, or where it is a plain ``Trace_ELBO`` summing its sites, the same
    objective summed in the order of the sites' names.

    NumPyro's ``Trace_ELBO`` (0.22) sums its per-site terms over a ``set`` of
    site names, whose order follows Python's string hash and so changes from
    process to process (``PYTHONHASHSEED``): the loss's last bits, and with them
    a fit that amplifies roundoff, differed between two runs of the same script.
    Summed in the names' order they are the same bits in every process; the
    program's text still lists the per-site subtractions in the set's order, so
    a persistent compilation cache finds it only under the same hash seed. A
    subclass of ``Trace_ELBO`` is left as it is (it may count or change its own
    calls)."""
    if type(loss) is Trace_ELBO and loss.sum_sites:
        return _SiteOrderedELBO(loss)
    return loss


def _average_from(value, steps: int) -> int | None:
    """``average_from`` checked: None, or a step index in ``[0, steps)``."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"average_from must be None or an integer step index; got {value!r}")
    if not 0 <= value < steps:
        raise ValueError(f"average_from must be in [0, steps) = [0, {steps}); got {value}")
    return int(value)


def _fresh(guide):
    """A copy of an AutoGuide that will draw its initial values afresh.

    AutoGuides draw their initial values once, on first use, and keep them: a
    restart (or another problem) re-initialises a copy to start afresh."""
    fresh = copy.copy(guide)
    fresh.prototype_trace = None
    return fresh


def _info(optimizer, loss, guide, model, opt, **settings) -> dict:
    """FitResult.info: what was fitted, and how."""
    return {
        "optimizer": _describe(optimizer) if optimizer is not None else "optax.adam(1e-2)",
        "loss": "Trace_ELBO" if isinstance(loss, _SiteOrderedELBO) else type(loss).__name__,
        "guide": type(guide).__name__,
        "model": getattr(model, "__name__", type(model).__name__),
        **settings,
        "linesearch": bool(opt.linesearch),
    }


def merge_model_kwargs(model_kwargs: Mapping[str, Any] | None, kwargs: dict) -> dict:
    """``fit``'s ``model_kwargs`` dict and its ``**kwargs``, as one dict (a name in both
    is refused)."""
    if model_kwargs is None:
        return kwargs
    if not isinstance(model_kwargs, Mapping):
        raise TypeError(f"model_kwargs must be a dict; got {type(model_kwargs).__name__}")
    both = sorted(set(model_kwargs) & set(kwargs))
    if both:
        raise TypeError(f"model options {both} given both in model_kwargs and as keywords")
    return {**kwargs, **model_kwargs}


def _start(svi, init_key, model_args, init, model_kwargs):
    """One restart's initial parameters (unconstrained, as SVI's optimiser holds
    them) and the names of those declared ``frozen=True``.

    With a :class:`~dgpirl_ppl.inference.PaperGuide`, ``SVI.init`` is traced
    and compiled (:mod:`._compiled`): only the parameters' initial values are
    wanted, so XLA drops the rest of the model (the likelihood's planner, the
    layers' moments). The initial values themselves (the parameters' lazy
    initialisers: data-driven kernel defaults, inducing inputs, the guide's
    starting locations) are still computed eagerly inside the trace
    (``_EagerInits``): compiled, their inputs would be constants that XLA
    folds with other roundoff (a kernel variance's last bit on object world
    32×32), and every fit would move. So the values are those of the eager
    run to the bit. Every other guide, and a model that cannot be traced, is
    initialised eagerly: an AutoGuide keeps the prototype trace it records,
    which must hold arrays, not tracers.
    """
    frozen_names = _FrozenNames()

    def initial():
        frozen_names.names.clear()
        # The guide's sites at their point values where they have them (q(V)'s
        # mean, a point mass's value), not draws: the parameters' initial values
        # are what init is for, and drawing would compile a sampler eagerly.
        with frozen_names, _AtPointValues(), _EagerInits():
            state0 = svi.init(init_key, *model_args, init_params=init, **model_kwargs)
        if state0.mutable_state is not None:
            raise NotImplementedError("fit does not support models or guides with mutable sites")
        return svi.optim.get_params(state0.optim_state)

    params = None
    if isinstance(svi.guide, PaperGuide):
        # init sets svi.constrain_fn while it runs: a constraint built from a
        # traced value would hold that tracer; using it raises, and compiled
        # answers None.
        params = compiled(initial, check=lambda params: svi.constrain_fn(params))
    if params is None:
        params = initial()
    return _strong(params), set(frozen_names.names)


def _initial_carry(opt, start: Mapping, frozen_names: set, average_from=None) -> dict:
    """The chunk function's carry at a restart's start (see :mod:`._steps`), with
    no warm starts: the caller sets ``starts`` (:func:`._steps._warm_starts`,
    which needs the optimiser initialised here); with ``average_from``, an
    empty running mean of the tail's iterates."""
    # Constants that are stored but never trained (frozen_param) stay out of
    # the optimiser: no weight decay or momentum can move them.
    frozen = {k: v for k, v in start.items() if k in frozen_names}
    cur = _strong(opt.init({k: v for k, v in start.items() if k not in frozen}))
    carry = {
        "frozen": frozen,
        "cur": cur,
        "good": cur,
        "good_loss": jnp.asarray(jnp.inf, jnp.result_type(float)),
        "has_good": jnp.array(False),
        "scale": jnp.ones((), jnp.result_type(float)),
        "rejected": jnp.array(0, jnp.int32),
        "starts": (),
    }
    if average_from is not None:
        carry["mean"] = jax.tree.map(jnp.zeros_like, opt.params(cur))
        carry["mean_count"] = jnp.array(0, jnp.int32)
    return carry


def _outcome(opt, carry: dict, constrain_fn) -> tuple[float, int, dict | None]:
    """A finished restart's final loss, rejected-step count and constrained parameters."""
    ok = bool(carry["has_good"])
    good = {**opt.params(carry["good"]), **carry["frozen"]}
    final = float(carry["good_loss"]) if ok else math.nan
    return final, int(carry["rejected"]), constrain_fn(good) if ok else None


def _result(
    traces, steps_run, finals, rejected, results, window, tol, seconds, **fields
) -> FitResult:
    """The :class:`FitResult` of one problem's restarts: the best by score."""
    restarts, steps = len(traces), len(traces[0])
    changes = [_relative_change(t[:d], window) for t, d in zip(traces, steps_run, strict=True)]
    conv = [c is not None and c < (REPORT_TOL if tol is None else tol) for c in changes]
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
                stacklevel=4,  # the caller of fit or fit_batch (past their BLAS wrapper)
            )
    params = {k: np.asarray(v) for k, v in results[best].items()}
    return FitResult(
        params=params,
        losses=np.stack(traces),
        final_losses=finals_np,
        scores=scores,
        best_restart=best,
        seconds=seconds,
        converged=bool(conv[best]),
        restart_converged=np.asarray(conv, dtype=bool),
        steps_run=np.asarray(steps_run, dtype=np.int64),
        rejected=np.asarray(rejected, dtype=np.int64),
        seed=int(fields["seed"]),
        info=fields["info"],
        model=fields["model"],
        guide=fields["guide"],
        model_args=tuple(fields["model_args"]),
        model_kwargs=dict(fields["model_kwargs"]),
    )
