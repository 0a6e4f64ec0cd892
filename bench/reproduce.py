"""Reproduce the paper's experiments at an affordable size: sweeps, then the report.

Object world and binary world 16x16, highway of length 32 (3 lanes, 4
speeds); MaxEnt, GPIRL, DGP-IRL and the baselines MMP, MWAL, LEARCH at their
recommended settings; 4, 16 and 64 demonstrations of length 8; 3 restarts,
each with 2 fresh transfer worlds; determinism 0.7, continuous features,
greedy-planner EVD (the protocol of ``dgpirl_ppl.experiments``). Results
stream to ``OUT/results.jsonl`` (rerun to resume after an interruption); the
figures and tables go to ``OUT/report/`` and the markdown table is printed.

    python bench/reproduce.py [--out reproduce] [--worlds objectworld,binaryworld,highway]
        [--methods maxent,gpirl,dgpirl,mmp,mwal,learch] [--demos 4,16,64] [--seeds 3]
        [--transfer 2] [--grid-size 16] [--highway-length 32] [--float32] [--one-at-a-time]
        [--distributed [--coordinator HOST:PORT --num-processes N --process-id I]]
    python bench/reproduce.py --toy --out /tmp/reproduce-toy     # a minute: proves the plumbing

The seeds of each method and demonstration count are fitted as one batch
(``sweep(batch=True)``, sharded over every local device); ``--one-at-a-time``
fits every setting on its own, as the record in REPRODUCTION.md was made.
Both write the same rows (batched fits equal the single ones up to the
roundoff of batched arithmetic, which a long DGP-IRL fit amplifies).
``--distributed``, the same command on every process or host, shards each
batch over the devices of all of them (``jax.distributed``, as
``dgpirl-ppl sweep --distributed``); process 0 writes the results and the
report.

Wall time, measured on 2 idle CPU cores in float64 (2026-12-24, the record in
REPRODUCTION.md): the default run (162 settings) took 552 s one at a time,
object world 32x32 (``--worlds objectworld --grid-size 32``, 54 settings)
247 s. Mean seconds per fit on the 16x16 worlds: DGP-IRL 4.7-6.1 and GPIRL
2.1-9.7, on highway 6.6-12.3 and 3.2-23.2, on object world 32x32 6.1-12.1
and 3.3-25.2; the other methods under 8. More
demonstrations cost more (more inducing states). ``--worlds`` and ``--seeds`` split the
run; finished rows are never redone.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_page_argument, header, write_pages  # noqa: E402

from dgpirl_ppl.cli._args import (  # noqa: E402
    add_batching,
    add_distributed,
    batch_devices,
    batching,
    check_batching,
    check_distributed,
    join_processes,
    lead_print,
    resolve_batching,
)

WORLDS = ("objectworld", "binaryworld", "highway")

#: The paper's results (its figures, as docs/design.md reads them): training EVD and
#: transfer EVD (None where the paper gives none), by (world, method, demos).
PAPER = {
    ("objectworld", "dgpirl"): {4: (5.6, 14.3), 16: (2.2, 10.9), 64: (0.8, 9.9)},
    ("objectworld", "gpirl"): {4: (9.6, 17.6), 16: (3.7, 11.3), 64: (1.0, 9.3)},
    ("objectworld", "maxent"): {4: (12.9, 19.6), 16: (14.2, 20.6), 64: (13.9, 19.8)},
    ("binaryworld", "dgpirl"): {4: (6.9, 16.9), 16: (1.8, 10.2), 64: (0.4, 8.9)},
    ("binaryworld", "gpirl"): {4: (9.5, 23.2), 16: (3.2, 19.5), 64: (0.5, 16.0)},
    ("highway", "dgpirl"): {4: (50.8, None), 16: (14.5, None), 64: (3.4, None)},
}
_LABELS = {"dgpirl": "DGP-IRL", "gpirl": "GPIRL", "maxent": "MaxEnt"}
_SHORT = {"objectworld": "OW", "binaryworld": "BW", "highway": "HW"}


def paper_table(summary) -> str:
    """Markdown: ours (mean ± std over seeds) beside the paper's, training (transfer);
    a setting is the world's short name and size (OW 16: object world 16x16)."""
    ours = {(r["world"], r["method"], r["demos"], r["size"]): r for r in summary}
    sizes = sorted({(r["world"], r["size"]) for r in summary})
    lines = [
        "| setting | demos | ours: training EVD | paper | ours: transfer EVD | paper |",
        "|---|---|---|---|---|---|",
    ]
    for (world, method), by_demos in PAPER.items():
        for size in [s for w, s in sizes if w == world]:
            for n, (train, transfer) in by_demos.items():
                r = ours.get((world, method, n, size))
                if r is None:
                    continue
                ours_t = f"{r['evd_train_mean']:.2f} ± {r['evd_train_std']:.2f}"
                ours_x = (
                    "–"
                    if r["evd_transfer_mean"] is None
                    else f"{r['evd_transfer_mean']:.2f} ± {r['evd_transfer_std']:.2f}"
                )
                paper_x = "–" if transfer is None else f"{transfer}"
                lines.append(
                    f"| {_SHORT[world]} {size} {_LABELS[method]} | {n} | {ours_t} | {train} "
                    f"| {ours_x} | {paper_x} |"
                )
    return "\n".join(lines)


def _list(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reproduce", help="output folder (default ./reproduce)")
    p.add_argument("--worlds", type=_list, default=list(WORLDS))
    p.add_argument(
        "--methods", type=_list, default=["maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch"]
    )
    p.add_argument("--demos", type=lambda t: [int(v) for v in _list(t)], default=[4, 16, 64])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--transfer", type=int, default=2)
    p.add_argument("--grid-size", type=int, default=16, help="object/binary world side (16)")
    p.add_argument("--highway-length", type=int, default=32, help="highway road length (32)")
    p.add_argument("--float32", action="store_true", help="keep JAX's float32 default")
    p.add_argument("--toy", action="store_true", help="tiny sizes and few steps (a smoke test)")
    p.add_argument(
        "--section",
        default="reproduce",
        help="the pages' sections to write: SECTION_methods and SECTION_paper (default reproduce)",
    )
    add_page_argument(p, "SECTION_methods", "SECTION_paper")
    add_batching(p)
    add_distributed(p, "reproduction")
    args = p.parse_args(argv)
    bad = sorted(set(args.worlds) - set(WORLDS))
    if bad:
        p.error(f"--worlds: unknown {bad}; choose from {','.join(WORLDS)}")
    try:
        check_distributed(args)
        check_batching(args)
    except ValueError as err:
        p.error(str(err))
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    join_processes(args)
    resolve_batching(args)
    lead = jax.process_index() == 0

    from dgpirl_ppl.experiments import aggregate, load_results, markdown_table, report, sweep

    sizes = {
        "objectworld": args.grid_size,
        "binaryworld": args.grid_size,
        "highway": args.highway_length,
    }
    world_options = {w: {} for w in WORLDS}
    method_options: dict[str, dict] = {}
    length = 8
    if args.toy:
        sizes = {"objectworld": 6, "binaryworld": 6, "highway": 8}
        world_options["highway"] = {"num_cars": (4, 3)}
        args.demos, args.seeds, args.transfer, length = [2, 4], 1, 1, 4
        method_options = {m: {"steps": 10} for m in ("maxent", "gpirl", "dgpirl")}
        method_options.update({m: {"iterations": 5} for m in ("mmp", "mwal", "learch")})
    out = Path(args.out)
    results = out / "results.jsonl"
    say = lead_print()
    machine = header("float32" if args.float32 else "float64")
    say(machine)
    how = batching(args)
    about = (
        f"worlds {', '.join(f'{w} {sizes[w]}' for w in args.worlds)}; methods "
        f"{', '.join(args.methods)}; {', '.join(map(str, args.demos))} demonstrations of length "
        f"{length}; {args.seeds} seeds, {args.transfer} transfer worlds each; {how}"
    )
    say(f"# {about} -> {results}", flush=True)
    t_all = time.perf_counter()
    for world in args.worlds:
        t0 = time.perf_counter()
        sweep(
            results,
            world,
            args.methods,
            args.demos,
            args.seeds,
            size=sizes[world],
            transfer=args.transfer,
            length=length,
            world_options=world_options[world],
            method_options=method_options,
            progress=lambda s: print("#  ", s, flush=True),
            batch=not args.one_at_a_time,
            devices=None if args.one_at_a_time else batch_devices(args),
            block_size=args.block_size,
            lanes=args.lanes,
        )
        say(f"# {world}: {time.perf_counter() - t0:.0f} s", flush=True)
    if not lead:
        return 0
    written = report(results, out / "report")
    print(f"# report: {', '.join(sorted(written))} in {out / 'report'}")
    print(f"# total {time.perf_counter() - t_all:.0f} s")
    methods_text = markdown_table(results)
    paper_text = paper_table(aggregate(load_results(results)))
    print()
    print(methods_text)
    print()
    print("## Beside the paper")
    print()
    print(paper_text)
    total = time.perf_counter() - t_all
    about += f"; {total:.0f} s in all (a world's first fits compile)"
    write_pages(args.page, f"{args.section}_methods", machine, methods_text.splitlines(), about)
    if "|---" in paper_text:
        write_pages(args.page, f"{args.section}_paper", machine, paper_text.splitlines(), about)
    return 0


if __name__ == "__main__":
    sys.exit(main())
