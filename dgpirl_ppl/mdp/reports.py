"""Convergence reports of the solvers: the warning, and the reports a compiled program returns.

A solve that stops at ``max_iter`` before its tolerance is reported with a
:class:`ConvergenceWarning`. Inside a :func:`convergence_reports` block
(``fit``'s compiled steps) a traced solve hands its :class:`SolveReport` to
the block instead of calling back to the host; the block's owner returns the
reports from its program (:func:`summarize_reports`) and warns on the host
(:func:`warn_unconverged`). Elsewhere inside ``jit`` a report goes through
one host callback (``_convergence_check``), which keeps the program out of
JAX's persistent compilation cache. The solvers themselves are in
:mod:`.planning`.
"""

from __future__ import annotations

import contextlib
import functools
import threading
import warnings
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

__all__ = [
    "ConvergenceWarning",
    "SOLVERS",
    "SolveReport",
    "convergence_reports",
    "summarize_reports",
    "warn_unconverged",
]


class ConvergenceWarning(RuntimeWarning):
    """An iterative solve stopped at ``max_iter`` before reaching its tolerance."""


#: The solvers that report their convergence, in a fixed order: the columns of
#: :func:`summarize_reports` (fixed, so a compiled program is the same in every process).
SOLVERS = ("soft_value_iteration", "value_iteration", "policy_value", "occupancy")


class SolveReport(NamedTuple):
    """One solve's convergence, as a :func:`convergence_reports` block collects it.

    Attributes:
        solver: the solver's name (one of :data:`SOLVERS`).
        converged, iterations, residual: its :class:`Solution`'s (without derivative).
    """

    solver: str
    converged: jax.Array
    iterations: jax.Array
    residual: jax.Array


try:  # the trace now being recorded, as an opaque token (JAX >= 0.4.36)
    from jax.extend.core import get_opaque_trace_state as _get_trace_state
except ImportError:  # pragma: no cover - an older JAX: every report calls back
    _get_trace_state = None


def _trace_state():
    """A token of the trace now being recorded (tokens compare equal within one
    transformation level), or None where this JAX has no such API."""
    return None if _get_trace_state is None else _get_trace_state()


class _Reports:
    """An active :func:`convergence_reports` block: the trace it was opened in
    and the reports it has collected, in call order."""

    def __init__(self):
        self.trace = _trace_state()
        self.reports: list[SolveReport] = []

    def takes(self) -> bool:
        """Whether a solve traced now can hand its report to the block: only one
        traced at the block's own level (not inside a vmap, a loop body, a
        nested jit or derivative opened since), whose values the block's
        owner can return."""
        return self.trace is not None and _trace_state() == self.trace


_REPORTS = threading.local()


@contextlib.contextmanager
def convergence_reports():
    """Collect the convergence reports of the solves traced inside the block.

    Within the block (in this thread), a solver called on traced values at the
    block's own trace level -- the level the block was opened at, e.g. inside
    the loss function a ``jit``-compiled step differentiates -- does not call
    back to the host to warn: it appends a :class:`SolveReport` (traced arrays,
    without derivative) to the list the block yields, and the block's owner
    returns them from its program (:func:`summarize_reports`) and warns on the
    host (:func:`warn_unconverged`). Solves traced at another level (inside a
    ``vmap``, a loop body or a nested ``jit`` opened within the block) and
    solves on concrete values report as outside a block: a host callback, or
    an immediate warning.

    A compiled program with a host callback is never stored in JAX's
    persistent compilation cache; ``fit``'s steps collect their reports here
    so that their program is (DESIGN-NOTES.md, "Convergence reported through
    the program's outputs").

    Yields:
        the list of :class:`SolveReport`, in call order.
    """
    block = _Reports()
    outer = getattr(_REPORTS, "block", None)
    _REPORTS.block = block
    try:
        yield block.reports
    finally:
        _REPORTS.block = outer


def summarize_reports(reports, dtype=None) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(unconverged, iterations, residual)``, each (len(SOLVERS),), of a list of
    :class:`SolveReport`: per solver, how many of its solves did not converge,
    and the most iterations and the largest residual among those (0 where none
    did). ``dtype``: the residuals' (default: JAX's default float)."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    count = [jnp.zeros((), jnp.int32) for _ in SOLVERS]
    its = [jnp.zeros((), jnp.int32) for _ in SOLVERS]
    res = [jnp.zeros((), dtype) for _ in SOLVERS]
    for r in reports:
        k = SOLVERS.index(r.solver)
        bad = ~jnp.all(r.converged)
        count[k] = count[k] + bad.astype(jnp.int32)
        its[k] = jnp.where(
            bad, jnp.maximum(its[k], jnp.max(r.iterations).astype(jnp.int32)), its[k]
        )
        res[k] = jnp.where(bad, jnp.maximum(res[k], jnp.max(r.residual).astype(dtype)), res[k])
    return jnp.stack(count), jnp.stack(its), jnp.stack(res)


def warn_unconverged(unconverged, iterations, residual, stacklevel: int = 2) -> None:
    """On the host, warn as a solver warns for each solver whose count in
    ``unconverged`` (as :func:`summarize_reports` gives it, possibly with
    leading axes: a batch's elements) is positive, with the most iterations
    and the largest residual of its unconverged solves."""
    unconverged = np.asarray(unconverged).reshape(-1, len(SOLVERS))
    iterations = np.asarray(iterations).reshape(-1, len(SOLVERS))
    residual = np.asarray(residual).reshape(-1, len(SOLVERS))
    for k in np.flatnonzero(unconverged.any(axis=0)):
        bad = unconverged[:, k] > 0
        _warn_unconverged(SOLVERS[k], False, iterations[bad, k], residual[bad, k],
                          stacklevel=stacklevel + 1)  # fmt: skip


@functools.cache
def _convergence_check(what: str):
    """A function of ``(converged, iterations, residual)`` that warns, from one
    host callback, if ``converged`` is not all true, and returns it.

    Vmapped, it is still one callback, given the whole batch: JAX's own
    batching of a debug callback calls back once per batch element, a host
    round trip each (an eighth of a batched 16x16 DGP-IRL step for 8 fits).
    """

    def report(converged, iterations, residual):
        jax.debug.callback(
            partial(_warn_unconverged, what), converged, iterations, residual, partitioned=True
        )

    @jax.custom_batching.custom_vmap
    def check(converged, iterations, residual):
        # Only an unconverged solve calls back: a host round trip every step
        # was a fifth or more of a 16x16 DGP-IRL step (DESIGN-NOTES.md,
        # "A convergence report only when there is one").
        lax.cond(jnp.all(converged), lambda *_: None, report, converged, iterations, residual)
        return converged

    @check.def_vmap
    def _batched(axis_size, in_batched, converged, iterations, residual):
        del axis_size
        return check(converged, iterations, residual), in_batched[0]

    return check


def _warn_unconverged(what, converged, iterations, residual, stacklevel=3):
    converged = np.asarray(converged)
    if not converged.all():
        it = np.max(np.asarray(iterations))
        res = np.max(np.asarray(residual))
        warnings.warn(
            f"{what} did not converge: stopped after {it} iterations with "
            f"max|dV| = {res:.3g}; raise max_iter or tol",
            ConvergenceWarning,
            stacklevel=stacklevel,
        )
