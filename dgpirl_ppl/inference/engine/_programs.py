"""Compiled programs reused across fits, by what they compute.

A fit's chunk of steps is a fresh ``jax.jit`` of a closure over its problem's
world (its demonstrations are inputs, padded to a few counts by
:func:`pad_demonstration_args`), so JAX's in-memory cache (keyed by the
function) never sees a repeat: fitting the same model on the same world again
(another seed, other demonstrations, a rerun in a notebook, a sweep's next
seed) traced, lowered and compiled the same program again, 2.5 s of a 4.2 s
MaxEnt fit on a 32x32 world. :class:`Reusing` lowers on first call
and looks the program up by its StableHLO text and backend; a program seen
before is run by the *first* fit's jitted function, which JAX has compiled
already. Two programs share one only when their texts are equal, i.e. they are
the same computation with the same constants, so a reused program gives the
bits a fresh compilation gives. Nothing is compiled outside ``jax.jit``'s own
dispatch (no ``Lowered.compile()``), so JAX's persistent cache, when on, is
read and written exactly as without reuse (DESIGN-NOTES.md, "Compiled programs
reused by their StableHLO text").
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import threading
from typing import Any

import jax
import numpy as np

from ...mdp.demos import Demonstrations, demonstration_bucket

__all__ = [
    "Reusing",
    "clear",
    "compiled",
    "is_array",
    "noting_padding",
    "pad_demonstration_args",
    "program_inputs",
    "size",
]

#: The first jitted function of each program, by ``(sha256 of its text, backend)``,
#: least recently used first.
_FIRST: collections.OrderedDict[tuple[str, str], Any] = collections.OrderedDict()
#: The compiled executable of each batched program (fit_batch's blocks, compiled
#: ahead of time), by ``(sha256 of its text, backend, device)``.
_COMPILED: collections.OrderedDict[tuple[str, str, str], Any] = collections.OrderedDict()
#: How many programs of each kind are kept (each holds its closure, e.g. a world's arrays).
MAX_PROGRAMS = 8
_LOCK = threading.Lock()

#: Said with an error in the first start of a fit (or a batch) on padded demonstrations.
_PADDED_NOTE = (
    "fit padded the demonstrations with empty trajectories (pad_demonstrations=True, "
    "see dgpirl_ppl.mdp.demonstration_bucket); a model that fixes the number of "
    "demonstrations needs pad_demonstrations=False"
)


class Reusing:
    """``jitted(*args)``, run by the first jitted function of the same program.

    Args:
        jitted: a ``jax.jit``-wrapped function.
    """

    def __init__(self, jitted: Any):
        self.jitted = jitted
        self._runners: dict[tuple, Any] = {}  # by the arguments' tree and avals

    def __call__(self, *args: Any) -> Any:
        """Run the program for these arguments' shapes (looked up once per shape)."""
        leaves, tree = jax.tree.flatten(args)
        sig = (
            tree,
            tuple((np.shape(x), _dtype(x), getattr(x, "weak_type", False)) for x in leaves),
        )
        runner = self._runners.get(sig)
        if runner is None:
            runner = self._runners[sig] = _first(self.jitted, self.jitted.lower(*args))
        return runner(*args)


def _dtype(x: Any) -> str:
    dtype = getattr(x, "dtype", None)
    return str(dtype) if dtype is not None else type(x).__name__


def _first(jitted: Any, lowered: Any) -> Any:
    """The first jitted function seen with ``lowered``'s program (``jitted`` if none)."""
    key = (hashlib.sha256(lowered.as_text().encode()).hexdigest(), jax.default_backend())
    with _LOCK:
        found = _FIRST.get(key)
        if found is None:
            found = _FIRST[key] = jitted
            while len(_FIRST) > MAX_PROGRAMS:
                _FIRST.popitem(last=False)
        else:
            _FIRST.move_to_end(key)
        return found


def compiled(lowered: Any, device: Any = None) -> Any:
    """``lowered.compile()``, or the executable compiled before for the same program
    on the same device: a batch of another call (another seed's worlds, other
    demonstrations padded to the same count) runs the first call's executable.

    Args:
        lowered: a ``jax.stages.Lowered`` (its StableHLO text is the key).
        device: the device it runs on (``None``: the default one).

    Returns:
        The compiled executable.
    """
    text = hashlib.sha256(lowered.as_text().encode()).hexdigest()
    key = (text, jax.default_backend(), "" if device is None else str(device))
    with _LOCK:
        found = _COMPILED.get(key)
        if found is not None:
            _COMPILED.move_to_end(key)
            return found
    found = lowered.compile()  # outside the lock: other programs compile meanwhile
    with _LOCK:
        found = _COMPILED.setdefault(key, found)
        while len(_COMPILED) > MAX_PROGRAMS:
            _COMPILED.popitem(last=False)
        return found


def size() -> int:
    """How many programs are kept.

    Returns:
        The number of distinct programs whose first function (fits) or
        compiled executable (batched blocks) is kept.
    """
    return len(_FIRST) + len(_COMPILED)


def clear() -> None:
    """Forget every kept program."""
    with _LOCK:
        _FIRST.clear()
        _COMPILED.clear()


def is_array(x: Any) -> bool:
    """Whether ``x`` is a numpy or JAX array."""
    return isinstance(x, np.ndarray | jax.Array)


def program_inputs(args: Any, take: Any, is_leaf: Any = None) -> tuple[list, Any]:
    """``(given, rebuild)``: the leaves of the pytree ``args`` that ``take(leaf)``
    picks, as a jitted program's inputs (None in the other leaves' places), and
    ``rebuild(given)``, ``args`` again with ``given`` in those places and the other
    leaves as they were (constants of a program that calls it when traced).

    A program that takes ``given`` and rebuilds ``args`` inside is one program for
    every problem whose picked leaves have the same shapes (and whose others are
    equal), so :class:`Reusing` runs it compiled once."""
    leaves, tree = jax.tree.flatten(args, is_leaf=is_leaf)
    taken = [bool(take(x)) for x in leaves]
    given = [x if t else None for x, t in zip(leaves, taken, strict=True)]

    def rebuild(given: list) -> Any:
        return tree.unflatten([g if t else x for x, g, t in zip(leaves, given, taken, strict=True)])

    return given, rebuild


def pad_demonstration_args(args: Any) -> Any:
    """``args`` with every :class:`~dgpirl_ppl.mdp.Demonstrations` in it padded to its
    :func:`~dgpirl_ppl.mdp.demonstration_bucket` (the same likelihood; one shape
    for many demonstration counts, so one program); ``args`` itself when none
    needed padding."""
    changed = []

    def pad(x: Any) -> Any:
        if isinstance(x, Demonstrations):
            out = x.padded(demonstration_bucket(x.num, x.length))
            changed.append(out is not x)
            return out
        return x

    out = jax.tree.map(pad, args, is_leaf=lambda x: isinstance(x, Demonstrations))
    return out if any(changed) else args


@contextlib.contextmanager
def noting_padding(padded: bool):
    """Add a note to a ``ValueError`` or ``TypeError`` raised inside when ``padded``
    (the first start of a fit on demonstrations :func:`pad_demonstration_args`
    padded: a model that fixes their number needs ``pad_demonstrations=False``)."""
    try:
        yield
    except (ValueError, TypeError) as err:
        if padded:
            err.add_note(_PADDED_NOTE)
        raise
