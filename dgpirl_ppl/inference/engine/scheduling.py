"""How :func:`~dgpirl_ppl.inference.fit_batch` runs its blocks: devices, lanes, programs.

A batch's groups are cut into blocks (:data:`CPU_BLOCK_SIZE` elements on CPU
devices, :data:`BLOCK_SIZE` on accelerators); every block runs the program
compiled for its size and device. Block ``j`` runs on device ``j mod D``; on a
CPU device several blocks run side by side (``lanes``, a thread each, by
default one per core), all calling the device's one compiled program, which the
first lane to need it compiles while the others wait. With ``devices="global"``
each process runs its own devices' blocks and sends their outcome to the
others through ``jax.distributed``'s key-value store (:func:`broadcast_bytes`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import io
import itertools
import os
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..._compat import coordination_client, lapack_unbatched
from ._programs import compiled
from ._steps import _EVAL, _SKIP, _STEP, _warn_chunk
from .restarts import _relative_change

__all__ = [
    "BLOCK_SIZE",
    "CPU_BLOCK_SIZE",
    "broadcast_bytes",
    "default_block_size",
    "default_lanes",
]

#: The most elements (problem, restart pairs) one compiled program runs on an
#: accelerator: a larger group is cut into blocks of this size (DESIGN-NOTES.md,
#: "What a batched element's bits depend on").
BLOCK_SIZE = 8

#: The same on CPU devices, where blocks run side by side, one a core
#: (``lanes``): two blocks of 4 use two cores where one block of 8 uses one
#: (DESIGN-NOTES.md, "Blocks side by side on one CPU device").
CPU_BLOCK_SIZE = 4


def _stack(trees: Sequence) -> Any:
    """The elements' trees stacked along a new leading axis (on the host: the
    same values, without compiling a concatenation per leaf)."""
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *trees)


def _unstack(tree, b: int) -> Any:
    return jax.tree.map(lambda x: x[b], tree)


def default_block_size(devices: Sequence[Any] | str | None = None) -> int:
    """:func:`~dgpirl_ppl.inference.fit_batch`'s ``block_size`` when none is given, for its ``devices``:
    :data:`CPU_BLOCK_SIZE` (4) where they are CPU devices, whose blocks run side
    by side on the cores, :data:`BLOCK_SIZE` (8) on accelerators, where a
    larger block costs about what a smaller one does."""
    return CPU_BLOCK_SIZE if _platform(devices) == "cpu" else BLOCK_SIZE


def default_lanes(devices: Sequence[Any] | str | None = None) -> int:
    """:func:`~dgpirl_ppl.inference.fit_batch`'s ``lanes`` when none is given: on CPU devices the cores
    this process may use shared out over the devices given (``None``: the
    default device alone), at least 1; on accelerators 1."""
    if _platform(devices) != "cpu":
        return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    local = [d for d in _devices(devices) if d.process_index == jax.process_index()]
    return max(1, cores // max(1, len(local)))


def _platform(devices: Sequence[Any] | str | None) -> str:
    """The platform of ``devices`` (as :func:`~dgpirl_ppl.inference.fit_batch` takes them)."""
    chosen = _devices(devices)
    return chosen[0].platform if chosen else jax.default_backend()


def _devices(devices: Sequence[Any] | str | None) -> list:
    """The devices a group is sharded over ([] for none: the default device)."""
    if devices is None:
        return []
    if devices == "all":
        devices = jax.local_devices()
    elif devices == "global":
        devices = jax.devices()
    elif isinstance(devices, str):
        raise ValueError(f"devices must be None, 'all', 'global' or a list; got {devices!r}")
    devices = list(devices)
    if not devices:
        raise ValueError("devices is empty")
    return devices if len(devices) > 1 else []


@dataclasses.dataclass(eq=False)
class _Block:
    """Elements of one group run as one compiled program on one device (``None``:
    the default device), and, once run, their outcome (host arrays)."""

    group: int
    members: list[int]
    fn: Callable
    device: Any = None
    lane: int = 0  # the device's lane (thread) it runs on
    traces: np.ndarray | None = None  # (B, steps) losses, NaN after the last step run
    done: np.ndarray | None = None  # (B,) steps run
    carry: Any = None  # the batched carry after the final evaluation
    seconds: float = 0.0


class _Stopped(RuntimeError):
    """A block stopped because another device's failed."""


#: Held while a program is traced: NumPyro's handler stack and
#: :func:`~dgpirl_ppl._compat.lapack_unbatched`'s batching rules are process-wide.
_TRACING = threading.Lock()

#: Held while a block's program is looked up, and the progress bar updated.
_SHARED = threading.Lock()


def _run_blocks(blocks: list[_Block], elements, programs: dict, **loop) -> None:
    """Run ``blocks``: each lane's in order, the lanes (of every device) side by
    side (a thread each; a failure stops the others at their next chunk)."""
    queues: dict[tuple, list[_Block]] = {}
    for block in blocks:
        queues.setdefault((id(block.device), block.lane), []).append(block)
    stop = threading.Event()

    def work(queue):
        try:
            for block in queue:
                _run_block(block, elements, programs, stop, **loop)
        except BaseException:
            stop.set()
            raise

    if len(queues) <= 1:
        for queue in queues.values():
            work(queue)
        return
    with concurrent.futures.ThreadPoolExecutor(len(queues)) as pool:
        futures = [pool.submit(work, q) for q in queues.values()]
        try:
            errors = [f.exception() for f in futures]  # once every thread has stopped
        except BaseException:  # e.g. KeyboardInterrupt: the threads stop at their next chunk
            stop.set()
            raise
    errors = [e for e in errors if e is not None]
    if errors:  # the failure itself, not another thread's _Stopped
        raise next((e for e in errors if not isinstance(e, _Stopped)), errors[0])


def _run_block(block: _Block, elements, programs, stop, *, steps, chunk, tol, window, bar):
    """:func:`fit`'s chunk loop for one block: every element keeps its own step
    count and early stopping, then one evaluation-only step scores its final
    iterate."""
    t0 = time.perf_counter()
    members = block.members
    B = len(members)

    def place(tree):  # uncommitted arrays go where the program was compiled: the default device
        return tree if block.device is None else jax.device_put(tree, block.device)

    carry, keys, args = place(tuple(_stack([elements[i][k] for i in members])
                                    for k in ("carry", "key", "args")))  # fmt: skip
    program = None
    traces = np.full((B, steps), np.nan)
    done = np.zeros(B, np.int64)
    active = np.ones(B, bool)

    def call(carry, idx, mode):
        nonlocal program
        plan = place((jnp.asarray(idx, np.int32), jnp.asarray(mode, np.int32)))
        if program is None:
            program = _program(block, programs, carry, keys, plan, args)
        return program(carry, keys, plan, args)

    while active.any():
        if stop.is_set():
            raise _Stopped("fit_batch: stopped, another device's block failed")
        counts = np.where(active, np.minimum(chunk, steps - done), 0)
        idx = done[:, None] + np.arange(chunk)[None, :]
        mode = np.where(np.arange(chunk)[None, :] < counts[:, None], _STEP, _SKIP)
        carry, (losses, reports) = call(carry, idx, mode)
        losses = np.asarray(losses)
        _warn_chunk(reports, counts)
        for b in np.flatnonzero(active):
            traces[b, done[b] : done[b] + counts[b]] = losses[b, : counts[b]]
        done += counts
        with _SHARED:
            bar.update(int(counts.sum()))
        for b in np.flatnonzero(active):
            change = None if tol is None else _relative_change(traces[b, : done[b]], window)
            if done[b] >= steps or (change is not None and change < tol):
                active[b] = False
    mode = np.zeros((B, chunk), np.int32)
    mode[:, 0] = _EVAL
    carry, (_, reports) = call(carry, np.repeat(done[:, None], chunk, 1), mode)
    _warn_chunk(reports, np.ones(B, np.int64))
    block.traces, block.done, block.carry = traces, done, jax.device_get(carry)
    block.seconds = time.perf_counter() - t0


def _program(block: _Block, programs: dict, *example):
    """The block's compiled program for its size and device (compiled once per
    group, size and device, by the first lane that asks, while the device's
    other lanes wait for it; traced under :func:`~dgpirl_ppl._compat.lapack_unbatched` on CPU;
    the executable of an earlier call's block when the program is the same,
    ``_programs.compiled``)."""
    key = (block.group, len(block.members), id(block.device))
    with _SHARED:
        entry = programs.setdefault(key, [threading.Lock(), None])
    with entry[0]:  # programs of other keys compile meanwhile (other devices, sizes)
        if entry[1] is None:
            cpu = (block.device.platform if block.device is not None
                   else jax.default_backend()) == "cpu"  # fmt: skip
            with _TRACING, lapack_unbatched() if cpu else contextlib.nullcontext():
                lowered = block.fn.trace(*example).lower()
            entry[1] = compiled(lowered, block.device)  # or another call's, if the same
    return entry[1]


def _share(block: _Block, elements) -> None:
    """``block``'s outcome, sent by the process that ran it to every other
    (every process calls it for every block, in the same order)."""
    source = block.device.process_index
    treedef = jax.tree.structure(elements[block.members[0]]["carry"])
    here = source == jax.process_index()
    data = b""
    if here:
        buffer = io.BytesIO()
        np.savez(buffer, block.traces, block.done, np.float64(block.seconds),
                 *jax.tree.leaves(block.carry))  # fmt: skip
        data = buffer.getvalue()
    got = np.load(io.BytesIO(broadcast_bytes(data, source)))
    arrays = [got[f"arr_{k}"] for k in range(3 + treedef.num_leaves)]
    block.traces, block.done, block.seconds = arrays[0], arrays[1], float(arrays[2])
    block.carry = jax.tree.unflatten(treedef, arrays[3:])


#: How long a process waits for another's :func:`broadcast_bytes` (a day: a
#: process waits while the others fit their blocks).
_WAIT_MS = 24 * 3600 * 1000
_BROADCASTS = itertools.count()


def broadcast_bytes(data: bytes, source: int) -> bytes:
    """Process ``source``'s ``data`` on every process (every process calls it,
    in the same order; the others' ``data`` is ignored).

    Sent through the key-value store of ``jax.distributed``'s coordination
    service, not a device collective: a collective's context (Gloo's on CPU)
    gives up after 30 s, and a process may wait longer than that while
    another fits its blocks.
    """
    key = f"dgpirl_ppl/broadcast/{next(_BROADCASTS)}"
    if jax.process_count() == 1:
        return data
    client = coordination_client()
    if jax.process_index() == source:
        client.key_value_set_bytes(key, data)
        return data
    return client.blocking_key_value_get_bytes(key, _WAIT_MS)
