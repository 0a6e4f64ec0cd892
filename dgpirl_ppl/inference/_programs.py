"""Compiled programs reused across fits, by what they compute.

A fit's chunk of steps is a fresh ``jax.jit`` of a closure over its problem, so
JAX's own cache (keyed by the function) never sees a repeat: fitting the same
model on the same problem again (another seed, a rerun in a notebook, a
sweep's next seed) traced, lowered and compiled the same program again, 2.5 s
of a 4.2 s MaxEnt fit on a 32x32 world. :class:`Reusing` lowers on first call
and looks the program up by its StableHLO text and backend: two programs share
an executable only when they are the same computation, so a reused program
gives the bits a fresh compilation gives. A program that calls back into
Python carries its callback's identity in its text, so it is never shared.
"""

from __future__ import annotations

import collections
import hashlib
import threading
from typing import Any

import jax
import numpy as np

__all__ = ["Reusing", "clear", "size"]

#: Executables by ``(sha256 of the program text, backend)``, least recently used first.
_CACHE: collections.OrderedDict[tuple[str, str], Any] = collections.OrderedDict()
#: How many executables are kept (each holds its program's constants, e.g. a world).
MAX_PROGRAMS = 16
_LOCK = threading.Lock()


class Reusing:
    """``jitted(*args)``, run by an executable shared with every identical program.

    Args:
        jitted: a ``jax.jit``-wrapped function.
    """

    def __init__(self, jitted: Any):
        self.jitted = jitted
        self._programs: dict[tuple, Any] = {}  # by the arguments' tree and avals

    def __call__(self, *args: Any) -> Any:
        """Run the program for these arguments' shapes (compiled or reused once)."""
        leaves, tree = jax.tree.flatten(args)
        sig = (
            tree,
            tuple((np.shape(x), _dtype(x), getattr(x, "weak_type", False)) for x in leaves),
        )
        program = self._programs.get(sig)
        if program is None:
            program = self._programs[sig] = _executable(self.jitted.lower(*args))
        try:
            return program(*args)
        except TypeError:  # arguments the executable was not compiled for: let jit decide
            self._programs[sig] = self.jitted
            return self.jitted(*args)


def _dtype(x: Any) -> str:
    dtype = getattr(x, "dtype", None)
    return str(dtype) if dtype is not None else type(x).__name__


def _executable(lowered: Any) -> Any:
    key = (hashlib.sha256(lowered.as_text().encode()).hexdigest(), jax.default_backend())
    with _LOCK:
        found = _CACHE.get(key)
        if found is not None:
            _CACHE.move_to_end(key)
            return found
    compiled = lowered.compile()
    with _LOCK:
        _CACHE[key] = compiled
        while len(_CACHE) > MAX_PROGRAMS:
            _CACHE.popitem(last=False)
    return compiled


def size() -> int:
    """How many compiled programs are kept."""
    return len(_CACHE)


def clear() -> None:
    """Forget every kept program."""
    with _LOCK:
        _CACHE.clear()
