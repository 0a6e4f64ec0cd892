"""One BLAS thread while a fit's compiled steps run.

XLA:CPU runs a compiled program on its own pool of threads, one per core,
and splits large loops across them. The factorisations and triangular
solves inside a fit's step (the reward GP's Cholesky factor and its
derivative, the optimal q(V) covariance) are LAPACK calls that jaxlib makes
through SciPy's OpenBLAS, whose own pool of threads then competes with XLA's
for the same cores: on 2 cores a 128x128 DGP-IRL step took about 28% less
time with one OpenBLAS thread than with two, while one thread is no slower
for a Cholesky factor alone, up to 1024 x 1024, and the fits are the same
to the bit (the measurements: DESIGN-NOTES.md, "One BLAS thread during
fits").

:func:`fit` and :func:`fit_batch` run under :func:`blas_threads`, which sets
every loaded BLAS library's thread count (threadpoolctl) to
:data:`BLAS_THREADS` for the call and puts it back afterwards;
:func:`set_blas_threads` changes the count, or (``None``) leaves BLAS alone;
:func:`get_blas_threads` reads it.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable
from typing import Any

from threadpoolctl import threadpool_limits

#: BLAS threads while :func:`~dgpirl_ppl.inference.fit` and
#: :func:`~dgpirl_ppl.inference.fit_batch` run; ``None`` leaves them as they are.
BLAS_THREADS: int | None = 1


def set_blas_threads(threads: int | None) -> None:
    """Set the BLAS threads while :func:`~dgpirl_ppl.inference.fit` and
    :func:`~dgpirl_ppl.inference.fit_batch` run (default 1).

    Args:
        threads: a positive thread count, or ``None`` to leave BLAS's own
            setting alone (e.g. for inducing sets of thousands of points on a
            machine with many cores).

    Raises:
        ValueError: ``threads`` is neither a positive integer nor None.
    """
    global BLAS_THREADS
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ValueError(f"threads must be a positive integer or None; got {threads!r}")
    BLAS_THREADS = threads


def get_blas_threads() -> int | None:
    """The BLAS thread count fits run with (:func:`set_blas_threads`).

    Returns:
        int or None: the count, or ``None`` where BLAS's own setting is left alone.
    """
    return BLAS_THREADS


def blas_threads() -> contextlib.AbstractContextManager:
    """A context in which BLAS libraries use :data:`BLAS_THREADS` threads."""
    if BLAS_THREADS is None:
        return contextlib.nullcontext()
    return threadpool_limits(limits=BLAS_THREADS, user_api="blas")


def with_blas_threads(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` run under :func:`blas_threads`."""

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        with blas_threads():
            return fn(*args, **kwargs)

    return run
