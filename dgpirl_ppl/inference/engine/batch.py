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
Every problem's demonstrations are padded to
:func:`~dgpirl_ppl.mdp.demonstration_bucket`'s count first, as :func:`fit`
pads them, so other demonstration counts of one length are one shape.
Elements of other shapes (another number of inducing states, another world
size) form their own groups rather than being refused, and a block whose
program was compiled by an earlier call runs that executable
(``_programs.compiled``).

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

import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
from numpyro.infer import SVI
from tqdm.auto import tqdm

from dgpirl_ppl.mdp import TabularMDP

from ...models.starts import create_at_starts
from ._programs import noting_padding, pad_demonstration_args
from ._starts import _first_same, _restart_inits, _same_start_message
from ._steps import (
    _make_batched_chunk_fn,
    _restart_keys,
    _warm_start_mode,
    _warm_starts,
)
from ._threads import with_blas_threads
from .initialization import with_declared_starts
from .optimizers import _adapter
from .restarts import (
    _average_from,
    _fresh,
    _info,
    _initial_carry,
    _outcome,
    _result,
    _settings,
    _start,
    merge_model_kwargs,
    positive_int,
)
from .result import FitResult
from .scheduling import (
    BLOCK_SIZE,
    CPU_BLOCK_SIZE,
    _Block,
    _devices,
    _run_blocks,
    _share,
    _unstack,
    default_block_size,
    default_lanes,
)

__all__ = ["BLOCK_SIZE", "CPU_BLOCK_SIZE", "default_block_size", "default_lanes", "fit_batch"]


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
    warm_start: bool | str | int = "auto",
    average_from: int | None = None,
    pad_demonstrations: bool = True,
    model_kwargs: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> list[FitResult]:
    """:func:`~dgpirl_ppl.inference.fit` of every problem, batched.

    Args:
        model: a NumPyro program, as for :func:`fit`.
        guide: its guide, as for :func:`fit` (an AutoGuide is re-initialised
            for every problem and restart, as :func:`fit` does for its
            restarts).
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
        steps: the maximum number of optimisation steps per restart, as for
            :func:`fit`, the same for every problem.
        optimizer: an optax ``GradientTransformation`` or a ``numpyro.optim``
            optimiser (default ``optax.adam(1e-2)``), as for :func:`fit`.
        loss: the objective (default ``numpyro.infer.Trace_ELBO()``), as for
            :func:`fit`.
        restarts: independent runs per problem, the best of each problem's
            kept, as for :func:`fit`.
        progress: show a progress bar, as for :func:`fit`.
        tol: the relative change of the window-averaged loss below which a
            restart stops early, as for :func:`fit`.
        window: steps per averaging window, as for :func:`fit`.
        chunk_size: steps per compiled chunk, as for :func:`fit`.
        warm_start: ``"auto"``, ``True``, ``False`` or an integer: start each step's soft
            value iterations from the previous step's solutions, as for
            :func:`fit`.
        average_from: the step index from which the iterates are averaged
            (``None``: the last iterate), as for :func:`fit`.
        pad_demonstrations: pad every problem's
            :class:`~dgpirl_ppl.mdp.Demonstrations` with empty trajectories
            to :func:`~dgpirl_ppl.mdp.demonstration_bucket`'s count while
            fitting, as :func:`fit` does: problems with other numbers of
            demonstrations (4, 16 and 64 of 8 steps) then have one shape and
            run in one group, so as one compiled program. ``False`` for a
            model that fixes the number of demonstrations.
        model_kwargs: keyword arguments of model and guide as a dict, merged
            with ``**kwargs``, as for :func:`fit`, the same for every problem.
        **kwargs: as for :func:`fit`, the same for every problem.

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
    model_kwargs = merge_model_kwargs(model_kwargs, kwargs)
    problems = [tuple(p) for p in problems]
    if not problems:
        raise ValueError("problems is empty: give at least one tuple of model arguments")
    problems = _one_index_depth(problems)
    if not isinstance(pad_demonstrations, bool):
        raise TypeError(f"pad_demonstrations must be True or False; got {pad_demonstrations!r}")
    given = problems  # the results keep the problems as given
    if pad_demonstrations:
        problems = [pad_demonstration_args(args) for args in problems]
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

    # Initialise every element as fit does (restarts._start), and group them by shape.
    elements, groups, warned_same, solve_shapes = [], {}, False, {}
    guide = with_declared_starts(guide, model, problems[0], model_kwargs)
    program = create_at_starts(model)  # its parameters created at its starts
    for p, args in enumerate(problems):
        starts = []
        for r in range(restarts):
            init_key, run_key = _restart_keys(int(seeds[p]) + r)
            g = _fresh(guide) if (p, r) != (0, 0) and hasattr(guide, "prototype_trace") else guide
            svi = SVI(program, g, numpyro.optim.SGD(1.0), loss)
            with noting_padding((p, r) == (0, 0) and args is not given[p]):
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
                model_args=given[p],
                model_kwargs=model_kwargs,
            )  # fmt: skip
        )
    return results


def per_problem_seeds(seeds: int | Sequence[int], n: int) -> list[int]:
    """``seeds`` as one int per problem (one int is every problem's)."""
    if isinstance(seeds, int | np.integer):
        return [int(seeds)] * n
    seeds = [int(s) for s in seeds]
    if len(seeds) != n:
        raise ValueError(f"seeds has {len(seeds)} entries for {n} problems")
    return seeds
