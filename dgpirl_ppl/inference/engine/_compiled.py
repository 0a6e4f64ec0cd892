"""Running a model and guide inside ``jax.jit`` instead of eagerly.

Run eagerly, as NumPyro's ``SVI.init`` and a plain trace run them, every
operation of a model and guide is a small XLA program compiled on first use
for its shapes: 1.2-3 s of compilations for each new DGP-IRL problem's
initialisation (another inducing set is another shape). Traced once and
compiled as one program, only what the caller returns is computed -- XLA
drops the rest (the likelihood's planner, when only the parameters' initial
values are wanted) -- and the compilation takes 0.2-0.6 s (DESIGN-NOTES.md,
"Initialisation and prediction compiled"). ``fit``'s start uses
:func:`compiled`; ``predict_reward`` keeps its own compiled programs, one per
guide, and catches :data:`NEEDS_CONCRETE` itself.

A program that needs concrete values while it runs (host code on a computed
value, ``np.asarray`` of a traced one, a parameter's support computed from
the data) cannot be traced; :func:`compiled` then returns ``None`` and the
caller runs it eagerly, as NumPyro would.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import jax

T = TypeVar("T")

#: What tracing raises where a program needs concrete values, or where a value
#: traced here escaped into an object that is used later (UnexpectedTracerError).
NEEDS_CONCRETE = (
    jax.errors.ConcretizationTypeError,
    jax.errors.TracerArrayConversionError,
    jax.errors.TracerIntegerConversionError,
    jax.errors.UnexpectedTracerError,
)


def compiled(fn: Callable[[], T], check: Callable[[T], Any] | None = None) -> T | None:
    """``fn()`` traced and run as one compiled program, or ``None`` where it cannot be.

    ``fn`` closes over its inputs (they are constants of the program: the
    models check their arguments with numpy, which a traced argument would
    fail). ``check(out)``, run eagerly on the result, is where a caller uses
    whatever ``fn`` left behind (e.g. ``SVI.constrain_fn``): a tracer that
    escaped raises there, and the answer is ``None`` too.
    """
    try:
        out = jax.jit(fn)()
        if check is not None:
            check(out)
    except NEEDS_CONCRETE:
        return None
    return out
