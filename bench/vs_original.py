"""Every method against the original code, on the original code's own worlds and demonstrations.

``bench/data/runs/`` holds fits of the original MATLAB methods (the IRL
toolkit's MaxEnt, GPIRL, MWAL, LEARCH and the DGP-IRL authors' code) on
object world 32x32 and binary world 16x16 / 32x32 with 4, 16 and 64
demonstrations (see ``bench/data/README.md``). Every method's file of one
(world, size, N) holds the same world and demonstrations, so each dataset is
fitted once per method of ours (``dgpirl_ppl.experiments.run_method`` at its
recommended settings) and scored like the original: greedy-planner EVD on the
training world and on the file's two transfer worlds. The table prints ours
beside the original's EVDs and seconds, and whether ours is *no worse*
(training and mean transfer EVD each <= max(1.1 x original, original + 0.5)).

    python bench/vs_original.py [--methods maxent,gpirl,dgpirl,mwal,learch]
        [--only objectworld32] [--out vs_original.jsonl] [--float32] [--cache DIR]

Each row records whether it was its method's first fit of that world size in
the process (``first``: compilation included); the summary gives the median
seconds of first and later fits beside the original's. ``--cache DIR`` turns
JAX's persistent compilation cache on in DIR: run a command twice with it, in
two processes, for the seconds of a fresh process with the cache warm.

Rows stream to ``--out`` (one JSON line per fit) and a rerun skips the rows
already there, so an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import header, write_section  # noqa: E402

RUNS = Path(__file__).resolve().parent / "data" / "runs"
#: Our method name for the original's.
OURS = {
    "deepgpirl": "dgpirl",
    "gpirl": "gpirl",
    "maxent": "maxent",
    "mwal": "mwal",
    "learch": "learch",
}
METHODS = ("maxent", "gpirl", "dgpirl", "mwal", "learch")


def no_worse(ours: float, original: float) -> bool:
    """The comparison rule: ``ours <= max(1.1 * original, original + 0.5)``."""
    return ours <= max(1.1 * original, original + 0.5)


def load_datasets(only: str | None = None) -> dict[tuple[str, int, int], dict]:
    """``{(world, n, N): {"data": npz of one file, "originals": {method: npz}}}``."""
    out: dict[tuple[str, int, int], dict] = {}
    for path in sorted(RUNS.glob("*.npz")):
        if only and only not in path.stem:
            continue
        d = dict(np.load(path))
        key = (str(d["world"]), int(d["n"]), int(d["training_samples"]))
        entry = out.setdefault(key, {"data": d, "originals": {}})
        entry["originals"][OURS[str(d["method"])]] = d
    return out


def grid_mdp(d: dict):
    from dgpirl_ppl.mdp import TabularMDP
    from dgpirl_ppl.worlds.grid import grid_transitions

    succ, probs = grid_transitions(int(d["n"]), float(d["determinism"]))
    return TabularMDP(succ, probs, float(d["discount"]))


def evaluate(method: str, d: dict, mdp, **options) -> dict:
    """Fit ``method`` on one dataset and score it on the training and transfer worlds."""
    from dgpirl_ppl.experiments import run_method
    from dgpirl_ppl.mdp import Demonstrations, expected_value_difference

    demos = Demonstrations.from_array(np.asarray(d["demos_0based"], np.int64))
    t0 = time.perf_counter()
    rm = run_method(method, d["features"], mdp, demos, seed=0, **options)
    evd = float(expected_value_difference(mdp, d["r_true"], rm.reward))
    evd_t = []
    for k in (1, 2):
        r = rm.predict(d[f"transfer{k}_features"], mdp)
        evd_t.append(float(expected_value_difference(mdp, d[f"transfer{k}_r_true"], r)))
    return dict(
        evd_train=evd,
        evd_transfer=evd_t,
        seconds=float(rm.seconds),
        seconds_total=time.perf_counter() - t0,
        rejected=int(np.sum(rm.fit.rejected)) if rm.fit is not None else 0,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--only", default=None, help="substring of the run file names to keep")
    p.add_argument("--out", default="vs_original.jsonl")
    p.add_argument("--float32", action="store_true", help="fit in float32 (default float64)")
    p.add_argument(
        "--options",
        default="{}",
        help='JSON of per-method options, e.g. \'{"learch": {"visitation": "toolkit"}}\'',
    )
    p.add_argument("--cache", default=None, help="JAX persistent compilation cache folder")
    p.add_argument(
        "--page",
        action="append",
        default=[],
        help="a Markdown file whose <!-- bench:vs_original_summary --> and "
        "<!-- bench:vs_original_runs --> sections to rewrite with the tables (repeatable)",
    )
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", not args.float32)
    if args.cache:
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    methods = [m for m in args.methods.split(",") if m]
    options = json.loads(args.options)
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        p.error(f"--methods: unknown {unknown}; choose from {METHODS}")
    out = Path(args.out)
    done = {}
    if out.exists():
        for line in out.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[(row["world"], row["n"], row["demos"], row["method"], _key(row["options"]))] = row
    machine = header("float32" if args.float32 else "float64")
    print(machine, flush=True)
    rows, fitted = [], set()  # (method, world, n) fitted in this process
    for (world, n, N), entry in load_datasets(args.only).items():
        mdp = grid_mdp(entry["data"])
        for method in methods:
            opts = options.get(method, {})
            key = (world, n, N, method, _key(opts))
            if key not in done:
                row = dict(world=world, n=n, demos=N, method=method, options=opts)
                row.update(evaluate(method, entry["data"], mdp, **opts))
                row.update(first=(method, world, n) not in fitted, cache=bool(args.cache))
                fitted.add((method, world, n))
                orig = entry["originals"].get(method)
                if orig is not None:
                    row.update(
                        orig_train=float(orig["evd_train_std"]),
                        orig_transfer=[float(x) for x in orig["evd_transfer_std"]],
                        orig_seconds=float(orig["irl_seconds"]),
                    )
                with out.open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                done[key] = row
            rows.append(done[key])
            print(_line(done[key]), flush=True)
    print()
    print(table(rows))
    print()
    print(summary(rows))
    command = "python bench/vs_original.py" + (
        f" --methods {args.methods}" if args.methods != ",".join(METHODS) else ""
    )
    undated = machine.split(" | ", 1)[1]  # pages carry no dates: the CHANGELOG does
    stamp = f"`{command}` ({undated})"
    for page in args.page:
        wrote = [
            write_section(page, "vs_original_summary", f"{stamp}:\n\n{summary(rows)}"),
            write_section(page, "vs_original_runs", f"{stamp}:\n\n{table(rows)}"),
        ]
        print(f"{page}: {'rewrote its tables' if any(wrote) else 'no bench:vs_original_* markers'}")
    return 0


def _key(options: dict) -> str:
    return json.dumps(options, sort_keys=True)


def _line(r: dict) -> str:
    orig = (
        f" | original {r['orig_train']:.2f} / {np.mean(r['orig_transfer']):.2f}"
        if "orig_train" in r
        else ""
    )
    return (
        f"{r['world']}{r['n']} N={r['demos']:<3d} {r['method']:<7s} "
        f"train {r['evd_train']:.2f} transfer {np.mean(r['evd_transfer']):.2f} "
        f"({r['seconds']:.1f} s{', first of its size' if r.get('first') else ''}){orig}"
    )


def table(rows: list[dict]) -> str:
    """Markdown: one line per (dataset, method), ours beside the original."""
    lines = [
        "| world | N | method | ours train | original | ours transfer | original | ours s | original s | no worse |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ours_t = float(np.mean(r["evd_transfer"]))
        if "orig_train" in r:
            orig_t = float(np.mean(r["orig_transfer"]))
            ok = no_worse(r["evd_train"], r["orig_train"]) and no_worse(ours_t, orig_t)
            orig = (
                f"{r['orig_train']:.2f}",
                f"{orig_t:.2f}",
                f"{r['orig_seconds']:.0f}",
                "yes" if ok else "**no**",
            )
        else:
            orig = ("-", "-", "-", "-")
        lines.append(
            f"| {r['world']} {r['n']} | {r['demos']} | {r['method']} | {r['evd_train']:.2f} | {orig[0]} "
            f"| {ours_t:.2f} | {orig[1]} | {r['seconds']:.1f} | {orig[2]} | {orig[3]} |"
        )
    return "\n".join(lines)


def summary(rows: list[dict]) -> str:
    """Per method: runs no worse than the original, mean EVDs, largest seconds ratio."""
    by = collections.defaultdict(list)
    for r in rows:
        if "orig_train" in r:
            by[r["method"]].append(r)
    lines = [
        "| method | no worse | mean train ours / original | mean transfer ours / original "
        "| max seconds ours/original | median s: first of a size / later / original |",
        "|---|---|---|---|---|---|",
    ]
    for m in METHODS:
        rs = by.get(m)
        if not rs:
            continue
        ok = sum(
            no_worse(r["evd_train"], r["orig_train"])
            and no_worse(np.mean(r["evd_transfer"]), np.mean(r["orig_transfer"]))
            for r in rs
        )
        tr = np.mean([r["evd_train"] for r in rs]), np.mean([r["orig_train"] for r in rs])
        tt = (
            np.mean([np.mean(r["evd_transfer"]) for r in rs]),
            np.mean([np.mean(r["orig_transfer"]) for r in rs]),
        )
        ratio = max(r["seconds"] / r["orig_seconds"] for r in rs)
        ratio = f"1/{1 / ratio:.0f}" if ratio < 0.5 else f"{ratio:.2f}"
        first = [r["seconds"] for r in rs if r.get("first")]
        later = [r["seconds"] for r in rs if r.get("first") is False]
        med = " / ".join(
            f"{np.median(x):.1f}" if x else "-"
            for x in (first, later, [r["orig_seconds"] for r in rs])
        )
        lines.append(
            f"| {m} | {ok} of {len(rs)} | {tr[0]:.2f} / {tr[1]:.2f} | {tt[0]:.2f} / {tt[1]:.2f} "
            f"| {ratio} | {med} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
