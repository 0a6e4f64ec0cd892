"""Many fits at once: :func:`fit_batch` runs :func:`~dgpirl_ppl.inference.fit`
over a batch of problems as one ``vmap``ped, compiled program.

A sweep of seeds, demonstration sets or worlds is a list of problems (the
model's positional arguments, e.g. ``(features, mdp, demos)``) that share one
model, guide, loss and options. Every (problem, restart) pair is one element
of the batch: its parameters are initialised as :func:`fit` initialises them
(the same keys, ``seed + r``), the elements whose parameters and arguments
have the same shapes are stacked, and each such group runs as one
``jit(vmap(scan))`` of :func:`fit`'s safe steps -- compiled once for the
group, however many problems it holds. Elements of other shapes (another
number of inducing states, of demonstrations) form their own groups rather
than being refused.

Each element keeps its own step count, early stopping (``tol``), rejection
bookkeeping and final evaluation, so a problem's :class:`FitResult` is the one
:func:`fit` returns for it alone, up to floating-point roundoff of the batched
computation (which a long non-convex fit may amplify; see DESIGN-NOTES.md).

With several local devices (GPUs, or CPU devices from
``XLA_FLAGS=--xla_force_host_platform_device_count=N``) ``devices=`` shards
each group along its batch axis over a one-axis mesh ``("runs",)``. With
``devices="global"``, after ``jax.distributed.initialize()``, the mesh holds
every device of every process: each process runs the same program on the
same problems (SPMD), holds its own devices' slices of a group, and gets
every element's result back.
"""

from __future__ import annotations

import contextlib
import functools
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
from jax import lax
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from numpyro.infer import SVI
from tqdm.auto import tqdm

from ._starts import _first_same, _restart_inits, _same_start_message
from ._steps import _EVAL, _SKIP, _STEP, _make_batched_chunk_fn
from .fit import (
    _fresh,
    _info,
    _initial_carry,
    _outcome,
    _relative_change,
    _result,
    _settings,
    _start,
)
from .optimizers import _adapter
from .result import FitResult

__all__ = ["fit_batch"]


def _signature(tree) -> tuple:
    """What must agree for two elements to share one compiled program."""
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves)


def _stack(trees: Sequence) -> Any:
    """The elements' trees stacked along a new leading axis (on the host: the
    same values, without compiling a concatenation per leaf)."""
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *trees)


def _unstack(tree, b: int) -> Any:
    return jax.tree.map(lambda x: x[b], tree)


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
            ``fit_batch`` with the same problems) or a list of devices: each
            group is sharded along its batch axis over a mesh of them
            (padded with copies of its last element to a multiple of their
            number; the copies are dropped).
        steps, optimizer, loss, restarts, progress, tol, window, chunk_size,
        **model_kwargs: as for :func:`fit`, the same for every problem.

    Returns:
        one :class:`FitResult` per problem, in order. Its ``seconds`` is the
        wall time of its group divided by the group's problems;
        ``info["batch"]`` holds the group's size, elements, devices and
        seconds.
    """
    steps, restarts, window, chunk, loss = _settings(
        model, guide, steps, restarts, window, tol, chunk_size, loss
    )
    problems = [tuple(p) for p in problems]
    if not problems:
        raise ValueError("problems is empty: give at least one tuple of model arguments")
    n = len(problems)
    seeds = per_problem_seeds(seeds, n)
    if init_params is not None and len(init_params) != n:
        raise ValueError(f"init_params has {len(init_params)} entries for {n} problems")
    inits = [_restart_inits(None if init_params is None else init_params[p], restarts)
             for p in range(n)]  # fmt: skip
    opt = _adapter(optimizer)
    mesh_devices = _devices(devices)

    # Initialise every element eagerly, as fit does, and group them by shape.
    elements, groups, warned_same = [], {}, False
    for p, args in enumerate(problems):
        starts = []
        for r in range(restarts):
            init_key, run_key = jax.random.split(jax.random.PRNGKey(seeds[p] + r))
            g = _fresh(guide) if (p, r) != (0, 0) and hasattr(guide, "prototype_trace") else guide
            svi = SVI(model, g, numpyro.optim.SGD(1.0), loss)
            start, frozen = _start(svi, init_key, args, inits[p][r], model_kwargs)
            same = _first_same(start, starts)
            if same is not None and not warned_same:  # as fit warns, once
                warned_same = True
                where = f"problem {p}: " if n > 1 else ""
                warnings.warn(where + _same_start_message(r, same, guide, inits[p]), UserWarning,
                              stacklevel=2)  # fmt: skip
            starts.append(start)
            carry = _initial_carry(opt, start, frozen)
            elements.append(dict(problem=p, restart=r, carry=carry, key=run_key, args=args,
                                 constrain_fn=svi.constrain_fn))  # fmt: skip
            sig = (_signature(carry), _signature(args))
            groups.setdefault(sig, []).append(len(elements) - 1)

    outcomes: dict[int, tuple] = {}
    group_info: dict[int, dict] = {}
    for members in groups.values():
        t0 = time.perf_counter()
        first = elements[members[0]]
        fn = _make_batched_chunk_fn(opt, loss, model, guide, model_kwargs, first["constrain_fn"])
        size = len(members)
        padded = members + [members[-1]] * (-size % len(mesh_devices) if mesh_devices else 0)
        carry = _stack([elements[i]["carry"] for i in padded])
        keys = _stack([elements[i]["key"] for i in padded])
        args = _stack([elements[i]["args"] for i in padded])
        sharding = None
        if mesh_devices:
            mesh = Mesh(np.asarray(mesh_devices), ("runs",))
            sharding = NamedSharding(mesh, PartitionSpec("runs"))
            fn = _per_device(fn, mesh)
            carry, keys, args = _put((carry, keys, args), sharding)
        fn = _unbatched_lapack_calls(fn)
        B = len(padded)
        traces = np.full((B, steps), np.nan)
        done = np.zeros(B, np.int64)
        active = np.ones(B, bool)
        quiet = not progress or jax.process_index() != 0  # across processes, process 0 reports
        bar = tqdm(total=steps * size, desc=f"fit batch of {size}", disable=quiet)
        while active.any():
            counts = np.where(active, np.minimum(chunk, steps - done), 0)
            idx = (done[:, None] + np.arange(chunk)[None, :]).astype(np.int32)
            mode = np.where(np.arange(chunk)[None, :] < counts[:, None], _STEP, _SKIP)
            carry, losses = fn(carry, keys, _put((idx, mode.astype(np.int32)), sharding), args)
            losses = _fetch(losses)
            for b in np.flatnonzero(active):
                traces[b, done[b] : done[b] + counts[b]] = losses[b, : counts[b]]
            done += counts
            bar.update(int(counts[:size].sum()))
            for b in np.flatnonzero(active):
                change = None if tol is None else _relative_change(traces[b, : done[b]], window)
                if done[b] >= steps or (change is not None and change < tol):
                    active[b] = False
        bar.close()
        # One evaluation-only step scores every element's final iterate.
        mode = np.zeros((B, chunk), np.int32)
        mode[:, 0] = _EVAL
        idx = np.repeat(done[:, None], chunk, 1).astype(np.int32)
        carry, _ = fn(carry, keys, _put((idx, mode), sharding), args)
        carry = _fetch(carry)
        seconds = time.perf_counter() - t0
        for b, i in enumerate(members):
            el = elements[i]
            final, count, params = _outcome(opt, _unstack(carry, b), el["constrain_fn"])
            outcomes[i] = (traces[b], int(done[b]), final, count, params)
        problems_in_group = len({elements[i]["problem"] for i in members})
        info = dict(size=size, problems=problems_in_group, seconds=seconds,
                    devices=max(1, len(mesh_devices)))  # fmt: skip
        for i in members:
            group_info[i] = dict(info, seconds_per_problem=seconds / problems_in_group)

    results = []
    for p in range(n):
        mine = [i for i, el in enumerate(elements) if el["problem"] == p]
        traces, steps_run, finals, rejected, params = zip(*(outcomes[i] for i in mine), strict=True)
        batch = group_info[mine[0]]
        info = _info(optimizer, loss, guide, model, opt, steps=steps, restarts=restarts, tol=tol,
                     window=window, chunk_size=chunk, init_params=inits[p][0] is not None,
                     batch=batch)  # fmt: skip
        results.append(
            _result(
                list(traces),
                list(steps_run),
                list(finals),
                list(rejected),
                list(params),
                window,
                tol,
                batch["seconds_per_problem"],
                seed=seeds[p],
                info=info,
                model=model,
                guide=guide,
                model_args=problems[p],
                model_kwargs=model_kwargs,
            )  # fmt: skip
        )
    return results


def _unbatched_lapack_calls(fn: Callable) -> Callable:
    """``fn`` (jitted) traced under :func:`lapack_unbatched` on CPU (elsewhere
    the batched solvers are the device's own, and ``fn`` is left alone)."""
    if jax.default_backend() != "cpu":
        return fn

    @functools.wraps(fn)
    def call(*args):
        with lapack_unbatched():
            return fn(*args)

    return call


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


def _per_device(fn: Callable, mesh: Mesh) -> Callable:
    """``fn`` (batched) run by every device of ``mesh`` on its own slice of the
    batch, with no communication between devices.

    Left to the SPMD partitioner, the batched program gathered every
    element's LAPACK calls (a loop over the batch, see
    :func:`lapack_unbatched`) onto every device, and its planner's loops,
    whose trip count is the batch's slowest element's, agreed on that count
    across devices at every iteration: 40 all-gathers and 100-odd
    all-reduces a DGP-IRL step, across processes a network round trip each.
    Under ``shard_map`` each device runs the one-device program on its
    elements, and its loops stop when its own elements have converged.
    """
    spec = PartitionSpec("runs")
    return jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))


def _put(tree, sharding: NamedSharding | None):
    """``tree`` (host arrays, batch axis first) on the mesh of ``sharding``
    (``None``: left for the compiled program to place on the default device).

    On a mesh that spans other processes each process supplies the slices of
    its own devices, from the same host values every process holds.
    """
    if sharding is None:
        return jax.tree.map(jnp.asarray, tree)
    if sharding.is_fully_addressable:
        return jax.device_put(tree, sharding)

    def place(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(place, tree)


def _fetch(tree):
    """Host (numpy) copies of ``tree``'s arrays, gathered from every process
    when they span several."""
    if all(getattr(x, "is_fully_addressable", True) for x in jax.tree.leaves(tree)):
        return jax.device_get(tree)
    return multihost_utils.process_allgather(tree, tiled=True)
