"""Running a model and guide once inside ``jax.jit`` instead of eagerly.

Run eagerly, as NumPyro's ``SVI.init`` and a plain trace run them, every
operation of a model and guide is a small XLA program compiled on first use
for its shapes: 2-3 s of compilations for a DGP-IRL fit's initialisation and
1.4-2 s for its reward prediction, paid again for every new shape (another
inducing set, another world). Traced once and compiled as one program, only
what the caller returns is computed -- XLA drops the rest (the likelihood's
planner, when only the parameters' initial values are wanted) -- and the
compilation takes 0.1-0.3 s (DESIGN-NOTES.md, "Initialisation and prediction
compiled").

A program that needs concrete values while it runs (a Python ``if`` on an
array, ``np.asarray`` of a computed value, a parameter's support computed
from the data) cannot be traced; :func:`compiled` then returns ``None`` and
the caller runs it eagerly, as NumPyro would.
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
