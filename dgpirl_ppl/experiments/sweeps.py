"""A resumable sweep of the protocol over methods x demonstration counts x seeds.

A sweep writes one JSON line per finished setting, flushed and fsynced, so an
interrupted sweep loses nothing it finished; rerunning it skips the settings
already in the file.

With ``batch=True`` the settings that differ only in their seed are fitted
together: one :func:`~dgpirl_ppl.experiments.run_method_batch` per method
and demonstration count (one compiled program for up to ``block_size``
seeds, the blocks spread over ``devices``), then every setting is scored
and written as a one-at-a-time sweep writes it, with ``batched`` (how many settings shared
the fit) and ``devices`` in its row. A batch is written when it finishes, so
an interruption loses the batch in progress, never a finished one.

With ``devices="global"`` (after ``jax.distributed.initialize()``) every
process runs the same sweep and each batch's blocks are spread over the
devices of all of them; process 0 alone reads and writes the file (its
finished rows are sent to the others, so the hosts need not share a file
system) and prints the progress. A setting that is not batched runs on one process, its
row sent to the others.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ..inference.engine.fit import positive_int
from ..inference.engine.scheduling import broadcast_bytes
from . import protocol
from .batched import batchable, run_method_batch
from .results import append_row, load_results, recorded_options, row_key

__all__ = ["sweep"]


def _method_specs(methods, method_options) -> list[tuple[str, Any, dict]]:
    if isinstance(methods, str) or callable(methods):
        methods = [methods]
    specs = []
    for m in methods:
        if isinstance(m, tuple):
            if len(m) != 3 or not isinstance(m[0], str) or not isinstance(m[2], Mapping):
                raise ValueError(
                    f"methods: a tuple entry must be (label, method, options); got {m!r}"
                )
            label, method, opts = m[0], m[1], dict(m[2])
        elif isinstance(m, str) or callable(m):
            label = m if isinstance(m, str) else getattr(m, "__name__", "model")
            method, opts = m, {}
        else:
            raise ValueError(
                f"methods: expected names, models or (label, method, options); got {m!r}"
            )
        extra = (method_options or {}).get(label, (method_options or {}).get(method, {}))
        specs.append((label, method, {**dict(extra), **opts}))
    labels = [s[0] for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"methods: labels must be distinct; got {labels}")
    return specs


class _Worlds:
    """The training and transfer worlds of each seed, and its demonstrations,
    built once, when first needed."""

    def __init__(self, world, size, transfer, length, world_options):
        self.world, self.size, self.transfer = world, size, transfer
        self.length, self.options = length, world_options
        self._worlds, self._demos = {}, {}

    def worlds(self, seed: int):
        if seed not in self._worlds:
            train = protocol.make_world(self.world, self.size, seed, **self.options)
            tests = protocol._transfer_for(self.world, self.size, seed, self.transfer, self.options)
            self._worlds[seed] = (train, tests)
        return self._worlds[seed]

    def demos(self, seed: int, num: int):
        if (seed, num) not in self._demos:
            train = self.worlds(seed)[0]
            key = jax.random.PRNGKey(seed)
            self._demos[seed, num] = train.sample_demonstrations(key, num=num, length=self.length)
        return self._demos[seed, num]


def sweep(
    path: str | os.PathLike,
    world: str,
    methods: Iterable[Any],
    demos: Iterable[int],
    seeds: int | Iterable[int],
    *,
    size: int | None = None,
    transfer: int = 4,
    length: int = 8,
    world_options: Mapping[str, Any] | None = None,
    method_options: Mapping[str, Mapping[str, Any]] | None = None,
    progress: bool | Callable[[str], Any] = True,
    on_error: str = "raise",
    batch: bool = False,
    devices: Sequence[Any] | str | None = None,
    block_size: int | None = None,
    lanes: int | None = None,
) -> list[dict[str, Any]]:
    """Run the protocol over methods x demonstration counts x seeds, resumably.

    Each finished setting is appended to ``path`` as one JSON line (flushed
    and fsynced). Settings whose :func:`row_key` is already in the file are
    skipped, so an interrupted sweep picks up where it stopped.

    Args:
        path: the JSONL results file (created if missing).
        world: the world kind (a key of :data:`WORLDS`).
        methods: method names, NumPyro models (with ``guide=`` in their
            options), or ``(label, method, options)`` tuples, e.g.
            ``("dgpirl-6-4", "dgpirl", {"layers": (6, 4)})``. Give a user
            model's guide as a class (``AutoNormal``), so that every fit
            builds a fresh one.
        demos: the demonstration counts.
        seeds: the number of restarts (seeds ``0..seeds-1``) or the seeds.
        size: grid side / road length.
        transfer: transfer worlds per restart.
        length: steps per demonstration.
        world_options: the world constructor's options.
        method_options: ``{label or method name: options}`` for :func:`run_method`.
        progress: print one line per setting (``True``), call a function with
            it, or stay quiet (``False``).
        on_error: ``"raise"`` or ``"skip"`` (report the failure, write a row
            with ``error``; a rerun retries it).
        batch: fit the unfinished seeds of each method and demonstration
            count together (:func:`run_method_batch`; the methods it cannot
            batch run one at a time). The rows are those of a one-at-a-time
            sweep (same keys, so either kind resumes the other), their fits
            equal up to floating-point roundoff (which a long non-convex fit
            amplifies; the roundoff depends on the batch, so a resumed
            batched sweep need not repeat an uninterrupted one's digits);
            ``seconds`` is a setting's share of its batch.
        devices: with ``batch``, spread each batch's blocks over these devices
            (``"all"``: every local device; ``"global"``: every device of
            every process, each process running this same call, process 0
            the only one that reads and writes ``path``; see
            :func:`~dgpirl_ppl.inference.fit_batch`). With ``"global"``
            the settings fitted alone (the methods ``run_method_batch``
            cannot batch, or a single pending seed) are shared out: each
            runs on one process, in rounds of one per process after the
            batches, and its row gains ``process``, the one that fitted it.
        block_size: with ``batch``, the most fits one compiled program runs
            (a batch of more seeds runs as several blocks; ``None``: 4 on CPU
            devices, 8 on accelerators). A batched fit's roundoff depends on
            its block's size, not on ``devices`` or ``lanes``.
        lanes: with ``batch``, how many blocks one device runs side by side
            (``None``: one per core on CPU devices, 1 on accelerators; see
            :func:`~dgpirl_ppl.inference.fit_batch`).

    Returns:
        The rows of the requested settings (earlier and new), in sweep order:
        seed by seed, then demonstration count, then method.
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip'; got {on_error!r}")
    if devices is not None and not batch:
        raise ValueError("devices= spreads batched fits: pass batch=True as well")
    if block_size is not None:
        block_size = positive_int("block_size", block_size)
    if lanes is not None:
        lanes = positive_int("lanes", lanes)
    if (block_size is not None or lanes is not None) and not batch:
        which = "block_size= sizes" if block_size is not None else "lanes= runs"
        raise ValueError(f"{which} batched fits: pass batch=True as well")
    many = isinstance(devices, str) and devices == "global" and jax.process_count() > 1
    writer = not many or jax.process_index() == 0
    say = (print if progress is True else progress) if progress and writer else (lambda _m: None)
    specs = _method_specs(methods, method_options)
    demos = [int(n) for n in ([demos] if isinstance(demos, int) else demos)]
    seeds = list(range(seeds)) if isinstance(seeds, int | np.integer) else [int(s) for s in seeds]
    world_options = dict(world_options or {})
    path = Path(path)
    if writer:
        path.parent.mkdir(parents=True, exist_ok=True)
    rows = load_results(path) if writer and path.exists() else []
    if many:  # every process resumes what process 0's file holds
        rows = _broadcast_json(rows, source=0)
    done = {row_key(r): r for r in rows if "error" not in r}

    # Every setting in sweep order; the finished ones are taken from the file.
    settings, total = [], len(specs) * len(demos) * len(seeds)
    for seed in seeds:
        for n in demos:
            spec = protocol._spec(world, size, n, seed, transfer, length, world_options)
            for label, method, opts in specs:
                key = row_key(dict(spec, method=label, options=recorded_options(opts)))
                head = (
                    f"[{len(settings) + 1}/{total}] {world}{spec['size']} {label} N={n} seed={seed}"
                )
                settings.append(dict(seed=seed, n=n, spec=spec, label=label, method=method,
                                     opts=opts, key=key, head=head))  # fmt: skip
    out: list[dict | None] = [None] * len(settings)
    pending = []
    for i, s in enumerate(settings):
        if s["key"] in done:
            say(f"{s['head']}: done already")
            out[i] = done[s["key"]]
        else:
            pending.append(i)

    side = settings[0]["spec"]["size"] if settings else size
    worlds = _Worlds(world, side, transfer, length, world_options)
    groups = _groups(pending, settings) if batch else [[i] for i in pending]

    def record(members: list[int], results: list) -> None:
        for i, result in zip(members, results, strict=True):
            s = settings[i]
            if isinstance(result, str):  # a failure's repr
                row = dict(s["spec"], method=s["label"], options=recorded_options(s["opts"]),
                           error=result)  # fmt: skip
                say(f"{s['head']}: FAILED {result}")
            else:
                row = result
                done[s["key"]] = row
                say(f"{s['head']}: {_summary(row)}")
            if writer:
                append_row(path, row)
            out[i] = row

    # Across processes, a setting fitted alone runs on one process, not on
    # all of them: rounds of one such setting per process, the rows sent to
    # every process after each round (sorted so that a round's settings are
    # alike in cost: one method and demonstration count, several seeds).
    alone = [g[0] for g in groups if len(g) == 1] if many else []
    for members in (g for g in groups if not (many and len(g) == 1)):
        try:
            results = _fit_group([settings[i] for i in members], worlds, devices, block_size,
                                 lanes)  # fmt: skip
        except Exception as err:
            if on_error == "raise":
                raise
            results = [repr(err)] * len(members)
        record(members, results)
    alone.sort(key=lambda i: (settings[i]["label"], settings[i]["n"], settings[i]["seed"]))
    width = jax.process_count()
    for start in range(0, len(alone), width):
        members = alone[start : start + width]
        mine = members[jax.process_index()] if jax.process_index() < len(members) else None
        result, error = None, None
        if mine is not None:
            try:
                result = _fit_group([settings[mine]], worlds, None, block_size, lanes)[0]
            except Exception as err:
                result, error = repr(err), err
        results = _rows_of_round(result, len(members))
        record(members, results)
        if on_error == "raise":
            if error is not None:
                raise error
            failed = [r for r in results if isinstance(r, str)]
            if failed:
                raise RuntimeError(f"sweep: a setting failed on another process: {failed[0]}")
    return out


def _rows_of_round(mine: dict | str | None, count: int) -> list[dict | str]:
    """Every process's result of one round (a row with the process that fitted
    it, or a failure's ``repr``), processes ``0..count-1`` in order, on every
    process (every process calls it, in the same order)."""
    if isinstance(mine, dict):
        mine = dict(mine, process=jax.process_index())
    return [_broadcast_json(mine, source=p) for p in range(count)]


def _broadcast_json(obj: Any, source: int) -> Any:
    """Process ``source``'s JSON-able ``obj``, on every process (every process
    calls it, in the same order; see :func:`broadcast_bytes`)."""
    return json.loads(broadcast_bytes(json.dumps(obj, allow_nan=True).encode(), source))


def _groups(pending: list[int], settings: list[dict]) -> list[list[int]]:
    """The pending settings that one batched fit can share (same method, options
    and demonstration count; different seeds), in order of first appearance."""
    groups: dict[tuple, list[int]] = {}
    for i in pending:
        s = settings[i]
        if batchable(s["method"], s["opts"]):
            groups.setdefault((s["n"], s["label"]), []).append(i)
        else:
            groups[("alone", i)] = [i]
    return list(groups.values())


def _fit_group(group: list[dict], worlds: _Worlds, devices, block_size: int | None,
               lanes: int | None) -> list[dict]:  # fmt: skip
    """The rows of a group of settings, fitted together when there are several."""
    first = group[0]
    if len(group) == 1:
        train, tests = worlds.worlds(first["seed"])
        sample = worlds.demos(first["seed"], first["n"])
        return [protocol._evaluate(train, tests, sample, label=first["label"],
                                   method=first["method"], seed=first["seed"], spec=first["spec"],
                                   options=first["opts"]).row]  # fmt: skip
    t0 = time.perf_counter()
    problems = []
    for s in group:
        train = worlds.worlds(s["seed"])[0]
        problems.append((train.features, train.mdp, worlds.demos(s["seed"], s["n"])))
    fits = run_method_batch(first["method"], problems, seeds=[s["seed"] for s in group],
                            devices=devices, block_size=block_size, lanes=lanes,
                            **first["opts"])  # fmt: skip
    share = (time.perf_counter() - t0) / len(group)
    rows = []
    for s, rm in zip(group, fits, strict=True):
        train, tests = worlds.worlds(s["seed"])
        rows.append(protocol._score(train, tests, worlds.demos(s["seed"], s["n"]), rm,
                                    label=s["label"], method=s["method"], spec=s["spec"],
                                    options=s["opts"],
                                    started=time.perf_counter() - share).row)  # fmt: skip
    return rows


def _summary(row: Mapping[str, Any]) -> str:
    text = f"EVD {row['evd_train']:.3g}"
    if row.get("evd_transfer"):
        text += f", transfer {row['evd_transfer_mean']:.3g} ({len(row['evd_transfer'])} worlds)"
    if row.get("speeding_prob") is not None:
        text += f", speeding {row['speeding_prob']:.3f}"
    text += f", {row['seconds']:.1f} s"
    if row.get("batched", 1) > 1:
        text += f" (a batch of {row['batched']} on {row['devices']} device(s))"
    return text
