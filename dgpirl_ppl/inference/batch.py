"""Many fits at once: :func:`fit_batch` runs :func:`~dgpirl_ppl.inference.fit`
over a batch of problems as one ``vmap``ped, compiled program.

A sweep of seeds, demonstration sets or worlds is a list of problems (the
model's positional arguments, e.g. ``(features, mdp, demos)``) that share one
model, guide, loss and options. Every (problem, restart) pair is one element
of the batch: its parameters are initialised as :func:`fit` initialises them
(the same keys, ``seed + r``), the elements whose parameters and arguments
have the same shapes are stacked, and each such group runs as one
``jit(vmap(scan))`` of :func:`fit`'s safe steps -- compiled once for the
group (per block size and device), however many problems it holds.
Elements of other shapes (another number of inducing states, of
demonstrations) form their own groups rather than being refused.

Each element keeps its own step count, early stopping (``tol``), rejection
bookkeeping and final evaluation, so a problem's :class:`FitResult` is the one
:func:`fit` returns for it alone, up to floating-point roundoff of the batched
computation (which a long non-convex fit may amplify; see DESIGN-NOTES.md).

A group larger than ``block_size`` elements (4 on CPU devices, 8 on
accelerators) is cut into blocks, in order, and every block runs the
program compiled for its size and device: an element's floating-point
result depends on the size of the block it ran in and on nothing else --
not on its partners, not on the devices. ``devices=`` spreads the blocks
over several devices (GPUs, or CPU devices from
``XLA_FLAGS=--xla_force_host_platform_device_count=N``): block ``j`` runs
on device ``j mod D``, the devices side by side, each running the
one-device program, so a sweep gives the same bits on one device or on
many. On a CPU device several blocks run side by side as well (``lanes``,
by default one per core), each on a thread of its own, all calling the
device's one compiled program: a small fit's steps use one core, so two
blocks of 4 on two cores take little more than one. With
``devices="global"``, after ``jax.distributed.initialize()``, the devices
are every process's: each process runs the blocks of its own devices
(every process calls :func:`fit_batch` with the same problems) and
receives the others' results.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import io
import itertools
import os
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
from jax import lax
from numpyro.infer import SVI
from tqdm.auto import tqdm

from dgpirl_ppl.mdp import TabularMDP

from ..models.starts import create_at_starts
from ._starts import _first_same, _restart_inits, _same_start_message
from ._steps import (
    _EVAL,
    _SKIP,
    _STEP,
    _make_batched_chunk_fn,
    _restart_keys,
    _warm_start_mode,
    _warm_starts,
    _warn_chunk,
)
from ._threads import with_blas_threads
from .fit import (
    _average_from,
    _fresh,
    _info,
    _initial_carry,
    _outcome,
    _relative_change,
    _result,
    _settings,
    _start,
    positive_int,
)
from .initialization import with_declared_starts
from .optimizers import _adapter
from .result import FitResult

__all__ = ["default_block_size", "default_lanes", "fit_batch"]

#: The most elements (problem, restart pairs) one compiled program runs on an
#: accelerator: a larger group is cut into blocks of this size (DESIGN-NOTES.md,
#: "What a batched element's bits depend on").
BLOCK_SIZE = 8

#: The same on CPU devices, where blocks run side by side, one a core
#: (``lanes``): two blocks of 4 use two cores where one block of 8 uses one
#: (DESIGN-NOTES.md, "Blocks side by side on one CPU device").
CPU_BLOCK_SIZE = 4


def _signature(tree) -> tuple:
    """What must agree for two elements to share one compiled program."""
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves)


def _is_mdp(x) -> bool:
    return isinstance(x, TabularMDP)


def _one_index_depth(problems: list[tuple]) -> list[tuple]:
    """The problems, with the predecessor index dropped from the MDPs of every
    size whose MDPs do not all have one of the same depth (or all none).

    An MDP's index (:func:`~dgpirl_ppl.mdp.tabular.predecessor_index`) is a
    leaf whose shape follows its largest in-degree: where that differs between
    MDPs of one size, problems that share a program without the index would
    not share one with it. Without the index the transposed maps scatter,
    which gives the same bits (:func:`~dgpirl_ppl.mdp.soft.push`).
    """
    depths: dict[int, set] = {}
    for args in problems:
        for m in jax.tree.leaves(args, is_leaf=_is_mdp):
            if _is_mdp(m):
                shape = None if m.predecessors is None else tuple(np.shape(m.predecessors))
                depths.setdefault(m.num_states, set()).add(shape)
    mixed = {S for S, shapes in depths.items() if len(shapes) > 1}
    if not mixed:
        return problems

    def drop(x):
        return x.without_predecessors() if _is_mdp(x) and x.num_states in mixed else x

    return [jax.tree.map(drop, args, is_leaf=_is_mdp) for args in problems]


def _stack(trees: Sequence) -> Any:
    """The elements' trees stacked along a new leading axis (on the host: the
    same values, without compiling a concatenation per leaf)."""
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *trees)


def _unstack(tree, b: int) -> Any:
    return jax.tree.map(lambda x: x[b], tree)


@with_blas_threads
def fit_batch(
    model: Callable,
    guide: Callable,
    problems: Sequence[Sequence[Any]],
    *,
    steps: int,
    optimizer: Any = None,
    loss: Any = None,
    seeds: int | Sequence[int] = 0,
    restarts: int = 1,
    progress: bool = True,
    tol: float | None = None,
    window: int = 20,
    chunk_size: int | None = None,
    init_params: Sequence[Any] | None = None,
    devices: Sequence[Any] | str | None = None,
    block_size: int | None = None,
    lanes: int | None = None,
    warm_start: bool | str = "auto",
    average_from: int | None = None,
    **model_kwargs: Any,
) -> list[FitResult]:
    """:func:`~dgpirl_ppl.inference.fit` of every problem, batched.

    Args:
        model, guide: as for :func:`fit` (an AutoGuide is re-initialised for
            every problem and restart, as :func:`fit` does for its restarts).
        problems: a sequence of the model's positional arguments, one tuple
            per problem, e.g. ``[(features, mdp, demos_1), (features, mdp,
            demos_2)]``.
        seeds: the base seed of every problem (one int for all, or one per
            problem); problem ``p``'s restart ``r`` uses ``seeds[p] + r``,
            as :func:`fit` does.
        init_params: None, or one entry per problem of what :func:`fit`'s
            ``init_params`` accepts (a dict, a FitResult, or one per restart).
        devices: ``None`` (the default device), ``"all"`` (every local
            device), ``"global"`` (every device of every process, after
            ``jax.distributed.initialize()``; every process must call
            ``fit_batch`` with the same problems) or a list of devices: the
            blocks are dealt out over them in turn and run side by side.
        block_size: the most elements one compiled program runs; a group's
            elements (its problems' restarts, problem by problem) are cut
            into blocks of this size, the last holding the rest (``None``:
            :func:`default_block_size`, 4 on CPU devices, 8 on
            accelerators). The results depend on it (roundoff, see
            DESIGN-NOTES.md) but not on ``devices`` or ``lanes``: with more
            devices or lanes than blocks, a smaller block keeps them all busy.
        lanes: how many of its blocks a device runs side by side, each on a
            thread of its own, calling the device's one compiled program
            (``None``: :func:`default_lanes`, one per core on CPU devices,
            shared out over the devices; 1 on accelerators, whose programs
            queue on one stream). Only the wall time depends on it.
        steps, optimizer, loss, restarts, progress, tol, window, chunk_size,
        warm_start, average_from, **model_kwargs: as for :func:`fit`, the same
            for every problem.

    Returns:
        one :class:`FitResult` per problem, in order. Its ``seconds`` is its
        elements' share of their blocks' wall time (compilation included);
        ``info["batch"]`` holds its group's ``size`` (elements),
        ``problems``, ``blocks``, ``block_size``, ``devices`` (that ran the
        group's blocks), ``lanes`` (the most of its blocks one device ran side
        by side), ``programs`` (compiled for it) and ``seconds`` (its blocks'
        wall times added).
    """
    steps, restarts, window, chunk, loss = _settings(
        model, guide, steps, restarts, window, tol, chunk_size, loss
    )
    average_from = _average_from(average_from, steps)
    problems = [tuple(p) for p in problems]
    if not problems:
        raise ValueError("problems is empty: give at least one tuple of model arguments")
    problems = _one_index_depth(problems)
    n = len(problems)
    seeds = per_problem_seeds(seeds, n)
    if init_params is not None and len(init_params) != n:
        raise ValueError(f"init_params has {len(init_params)} entries for {n} problems")
    inits = [_restart_inits(None if init_params is None else init_params[p], restarts)
             for p in range(n)]  # fmt: skip
    opt = _adapter(optimizer)
    warm_start = _warm_start_mode(warm_start)
    mesh_devices = _devices(devices)
    block_size = positive_int("block_size", default_block_size(devices) if block_size is None
                              else block_size)  # fmt: skip
    lanes = positive_int("lanes", default_lanes(devices) if lanes is None else lanes)

    # Initialise every element as fit does (fit._start), and group them by shape.
    elements, groups, warned_same, solve_shapes = [], {}, False, {}
    guide = with_declared_starts(guide, model, problems[0], model_kwargs)
    program = create_at_starts(model)  # its parameters created at its starts
    for p, args in enumerate(problems):
        starts = []
        for r in range(restarts):
            init_key, run_key = _restart_keys(int(seeds[p]) + r)
            g = _fresh(guide) if (p, r) != (0, 0) and hasattr(guide, "prototype_trace") else guide
            svi = SVI(program, g, numpyro.optim.SGD(1.0), loss)
            start, frozen = _start(svi, init_key, args, inits[p][r], model_kwargs)
            same = _first_same(start, starts)
            if same is not None and not warned_same:  # as fit warns, once
                warned_same = True
                where = f"problem {p}: " if n > 1 else ""
                warnings.warn(where + _same_start_message(r, same, guide, inits[p]), UserWarning,
                              stacklevel=3)  # fit_batch's caller (past the wrapper)  # fmt: skip
            starts.append(start)
            carry = _initial_carry(opt, start, frozen, average_from)
            shape = (_signature(start), _signature(args))  # traced once per shape
            if shape not in solve_shapes:
                solve_shapes[shape] = _warm_starts(opt, loss, model, g, args, model_kwargs,
                                                   svi.constrain_fn, start, run_key, warm_start)  # fmt: skip
            carry["starts"] = solve_shapes[shape]
            elements.append(dict(problem=p, restart=r, carry=carry, key=run_key, args=args,
                                 constrain_fn=svi.constrain_fn))  # fmt: skip
            sig = (_signature(carry), _signature(args))
            groups.setdefault(sig, []).append(len(elements) - 1)

    # Cut every group into blocks of at most block_size elements, one compiled
    # program per block size and device; block j runs on device j mod D, a
    # device's k-th block on its lane k mod lanes, each lane's blocks in order
    # and the lanes (of every device) side by side.
    blocks = []
    for g, members in enumerate(groups.values()):
        fn = _make_batched_chunk_fn(opt, loss, model, guide, model_kwargs,
                                    elements[members[0]]["constrain_fn"], average_from)  # fmt: skip
        for s in range(0, len(members), block_size):
            blocks.append(_Block(group=g, members=members[s : s + block_size], fn=fn))
    slots = mesh_devices or [None]
    for j, block in enumerate(blocks):
        block.device = slots[j % len(slots)]
        block.lane = (j // len(slots)) % lanes
    me = jax.process_index()
    local = [b for b in blocks if b.device is None or b.device.process_index == me]
    quiet = not progress or me != 0  # across processes, process 0 reports
    todo = sum(len(b.members) for b in local)
    desc = f"fit {len(elements)} runs" + (f" in {len(blocks)} blocks" if len(blocks) > 1 else "")
    bar = tqdm(total=steps * todo, desc=desc, disable=quiet)
    programs: dict[tuple, Any] = {}
    try:
        _run_blocks(local, elements, programs, steps=steps, chunk=chunk, tol=tol, window=window,
                    bar=bar)  # fmt: skip
    finally:
        bar.close()
    if len({d.process_index for d in slots if d is not None}) > 1:  # the same on every process
        for block in blocks:  # each block's outcome from the process that ran it
            _share(block, elements)

    outcomes: dict[int, tuple] = {}
    group_info: dict[int, dict] = {}
    for block in blocks:
        for b, i in enumerate(block.members):
            el = elements[i]
            final, count, params = _outcome(opt, _unstack(block.carry, b), el["constrain_fn"])
            outcomes[i] = (block.traces[b], int(block.done[b]), final, count, params,
                           block.seconds / len(block.members))  # fmt: skip
    for g, members in enumerate(groups.values()):
        mine = [b for b in blocks if b.group == g]
        per_device: dict[int, set] = {}
        for b in mine:
            per_device.setdefault(id(b.device), set()).add(b.lane)
        info = dict(size=len(members), problems=len({elements[i]["problem"] for i in members}),
                    blocks=len(mine), block_size=block_size,
                    devices=len(per_device), lanes=max(len(v) for v in per_device.values()),
                    programs=len({(len(b.members), id(b.device)) for b in mine}),
                    seconds=sum(b.seconds for b in mine))  # fmt: skip
        for i in members:
            group_info[i] = info

    results = []
    for p in range(n):
        mine = [i for i, el in enumerate(elements) if el["problem"] == p]
        traces, steps_run, finals, rejected, params, seconds = zip(
            *(outcomes[i] for i in mine), strict=True
        )
        batch = group_info[mine[0]]
        info = _info(optimizer, loss, guide, model, opt, steps=steps, restarts=restarts, tol=tol,
                     window=window, chunk_size=chunk, init_params=inits[p][0] is not None,
                     warm_start=bool(elements[mine[0]]["carry"]["starts"]),
                     average_from=average_from, batch=batch)  # fmt: skip
        results.append(
            _result(
                list(traces),
                list(steps_run),
                list(finals),
                list(rejected),
                list(params),
                window,
                tol,
                sum(seconds),
                seed=seeds[p],
                info=info,
                model=model,
                guide=guide,
                model_args=problems[p],
                model_kwargs=model_kwargs,
            )  # fmt: skip
        )
    return results


#: The LAPACK-backed primitives whose batched form jaxlib 0.10 runs on XLA:CPU's
#: intra-op pool, blocking the thread that issued it (DESIGN-NOTES.md).
_LAPACK_PRIMITIVES = ("cholesky_p", "triangular_solve_p", "lu_p", "qr_p", "geqrf_p",
                      "householder_product_p", "eigh_p", "svd_p")  # fmt: skip


@contextlib.contextmanager
def lapack_unbatched():
    """While active, ``vmap`` turns a LAPACK call into a loop of unbatched calls.

    A batched triangular solve (or Cholesky) on XLA:CPU runs in chunks on the
    intra-op pool and blocks the pool thread that issued it, so two of them
    ready at once on a two-thread pool hang the process for ever (jaxlib
    0.10; DESIGN-NOTES.md). Traced under this context, a vmapped program
    calls LAPACK once per batch element instead (a ``lax.map``), as an
    unbatched program calls it, so each element gets the unbatched bits. It
    changes how JAX batches these primitives, so it is entered only around
    the first call (the trace) of :func:`fit_batch`'s compiled
    program; with a JAX that lacks the private batching table it does nothing.
    """
    from jax._src.interpreters import batching
    from jax._src.lax import linalg

    table = getattr(batching, "fancy_primitive_batchers", None)
    prims = [getattr(linalg, name) for name in _LAPACK_PRIMITIVES if hasattr(linalg, name)]
    if table is None:
        yield
        return
    # Batched inner jaxprs (of jitted helpers) are cached across vmaps: start
    # and end with that cache empty, so neither rule leaks into the other's.
    caches = [getattr(batching, n) for n in ("_batch_jaxpr2", "_batch_jaxpr_axes")]
    caches = [c for c in caches if hasattr(c, "cache_clear")]
    saved = {prim: table.get(prim) for prim in prims}
    for c in caches:
        c.cache_clear()
    for prim in prims:
        table[prim] = functools.partial(_looped, prim)
    try:
        yield
    finally:
        for prim, rule in saved.items():
            if rule is None:
                table.pop(prim, None)
            else:
                table[prim] = rule
        for c in caches:
            c.cache_clear()


def _looped(prim, axis_data, vals, dims, **params):
    """Batching rule: ``prim`` on each element of the batch (a ``lax.map``), stacked.

    A loop rather than a Python unrolling, so the compiled program has one call
    of the primitive whatever the batch size (compilation does not grow with it).
    """
    if all(d is None for d in dims):
        out = prim.bind(*vals, **params)
        return (out, [None] * len(out)) if prim.multiple_results else (out, None)
    batched = [i for i, d in enumerate(dims) if d is not None]

    def one(slices):
        args = list(vals)
        for i, x in zip(batched, slices, strict=True):
            args[i] = x
        return prim.bind(*args, **params)

    out = lax.map(one, [jnp.moveaxis(vals[i], dims[i], 0) for i in batched])
    return (list(out), [0] * len(out)) if prim.multiple_results else (out, 0)


def per_problem_seeds(seeds: int | Sequence[int], n: int) -> list[int]:
    """``seeds`` as one int per problem (one int is every problem's)."""
    if isinstance(seeds, int | np.integer):
        return [int(seeds)] * n
    seeds = [int(s) for s in seeds]
    if len(seeds) != n:
        raise ValueError(f"seeds has {len(seeds)} entries for {n} problems")
    return seeds


def default_block_size(devices: Sequence[Any] | str | None = None) -> int:
    """:func:`fit_batch`'s ``block_size`` when none is given, for its ``devices``:
    :data:`CPU_BLOCK_SIZE` (4) where they are CPU devices, whose blocks run side
    by side on the cores, :data:`BLOCK_SIZE` (8) on accelerators, where a
    larger block costs about what a smaller one does."""
    return CPU_BLOCK_SIZE if _platform(devices) == "cpu" else BLOCK_SIZE


def default_lanes(devices: Sequence[Any] | str | None = None) -> int:
    """:func:`fit_batch`'s ``lanes`` when none is given: on CPU devices the cores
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
    """The platform of ``devices`` (as :func:`fit_batch` takes them)."""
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
#: :func:`lapack_unbatched`'s batching rules are process-wide.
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
    other lanes wait for it; traced under :func:`lapack_unbatched` on CPU)."""
    key = (block.group, len(block.members), id(block.device))
    with _SHARED:
        entry = programs.setdefault(key, [threading.Lock(), None])
    with entry[0]:  # programs of other keys compile meanwhile (other devices, sizes)
        if entry[1] is None:
            cpu = (block.device.platform if block.device is not None
                   else jax.default_backend()) == "cpu"  # fmt: skip
            with _TRACING, lapack_unbatched() if cpu else contextlib.nullcontext():
                lowered = block.fn.trace(*example).lower()
            entry[1] = lowered.compile()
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
    from jax._src import distributed

    client = distributed.global_state.client
    if jax.process_index() == source:
        client.key_value_set_bytes(key, data)
        return data
    return client.blocking_key_value_get_bytes(key, _WAIT_MS)
