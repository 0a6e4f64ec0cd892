"""Settings per minute of a DGP-IRL sweep: one fit at a time against batched.

The sweep is ``--seeds`` seeds x ``--demos`` demonstration counts on object
world ``--size`` (the protocol's worlds: seed s places world s and draws its
demonstrations with key s), DGP-IRL at its recommended settings. Printed in
one run, on the same machine:

* one seed, one fit (``run_method``) against ``--seeds`` seeds batched, at
  the middle demonstration count;
* every setting one at a time (``run_method`` in a loop);
* every setting batched (``run_method_batch``: one ``fit_batch`` per
  demonstration count, the inducing sets padded with inert points to one
  size, in blocks of at most ``--block-size`` fits, ``--lanes`` of them side
  by side on a device), optionally spread over ``--devices``;
* every setting in one ``run_method_batch`` call (the demonstrations padded
  to one count as ``fit`` pads them, so the counts share one group);

each in a fresh process (imports and compilation included, as a new user
runs a sweep), and for each setting the training EVD both ways (batched fits agree with the
one-at-a-time ones to roundoff, which a long fit amplifies; see
DESIGN-NOTES.md).

    python bench/sweep_speed.py [--size 16] [--seeds 8] [--demos 4,16,64]
        [--steps N] [--block-size B] [--lanes L] [--devices all] [--sharded 2]
        [--processes 2]

``--sharded N`` also runs the batched seeds in a process with N CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=N``), every batch's
blocks dealt out over them, and prints its wall time and how far its EVDs
are from one device's (at the same block size: not at all, unless something
is wrong). ``--processes N`` runs them in N processes of one CPU device
each, joined by ``jax.distributed`` on this machine (one set of devices, as
hosts would be; ``devices="global"``), likewise printed. The block size
and lanes default to the library's (on CPU blocks of 4, one lane a core
shared out over the devices): 8 seeds are two blocks, side by side on one
device's two lanes, or one a device over two devices; ``--block-size 8``
makes them one block on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _common import add_page_argument, header, recommended_steps, write_pages  # noqa: E402

import dgpirl_ppl as dp  # noqa: E402
from dgpirl_ppl.experiments import protocol, run_method, run_method_batch  # noqa: E402
from dgpirl_ppl.inference.engine.batch import default_block_size  # noqa: E402


def problems(size: int, seeds: int, num_demos: int) -> list:
    out = []
    for s in range(seeds):
        w = protocol.make_world("objectworld", size, s)
        demos = w.sample_demonstrations(jax.random.PRNGKey(s), num=num_demos, length=8)
        out.append((w, (w.features, w.mdp, demos)))
    return out


def evd(world, reward) -> float:
    return float(dp.expected_value_difference(world.mdp, world.reward, reward))


def job(kind: str, size: int, seeds: int, counts: list[int], steps: int, devices,
        block_size: int | None, lanes: int | None) -> dict:  # fmt: skip
    """One measured sweep, run in a fresh process: ``one`` (run_method in a loop),
    ``batch`` (run_method_batch per demonstration count) or ``sweep`` (one
    run_method_batch over every setting: the demonstrations padded to one count,
    so one group)."""
    out = {}
    if kind == "sweep":
        probs = {n: problems(size, seeds, n) for n in counts}
        t = time.perf_counter()
        flat = [p for n in counts for _, p in probs[n]]
        fits = run_method_batch("dgpirl", flat, seeds=list(range(seeds)) * len(counts),
                                devices=devices, block_size=block_size, lanes=lanes,
                                steps=steps)  # fmt: skip
        seconds = time.perf_counter() - t
        for i, n in enumerate(counts):
            mine = fits[i * seeds : (i + 1) * seeds]
            out[n] = dict(seconds=seconds, group=mine[0].options["batch"]["problems"],
                          evd=[evd(w, rm.reward) for (w, _), rm in zip(probs[n], mine, strict=True)])  # fmt: skip
        return out
    for n in counts:
        probs = problems(size, seeds, n)
        t = time.perf_counter()
        if kind == "one":
            fits = [run_method("dgpirl", *p, seed=s, steps=steps) for s, (_, p) in enumerate(probs)]
        else:
            fits = run_method_batch("dgpirl", [p for _, p in probs], seeds=list(range(seeds)),
                                    devices=devices, block_size=block_size, lanes=lanes,
                                    steps=steps)  # fmt: skip
        out[n] = dict(
            seconds=time.perf_counter() - t,
            evd=[evd(w, rm.reward) for (w, _), rm in zip(probs, fits, strict=True)],
        )
    return out


def fresh(
    kind: str, args, seeds: int, counts: list[int], devices: int = 0, processes: int = 0
) -> tuple[float, dict]:
    """Wall seconds of a fresh ``python`` running the job (imports and compilation
    included, as a new user's sweep), and the job's own numbers; with
    ``processes``, that many fresh processes joined into one (process 0's numbers)."""
    cmd = [
        sys.executable,
        __file__,
        "--job",
        kind,
        "--size",
        str(args.size),
        "--seeds",
        str(seeds),
        "--demos",
        ",".join(map(str, counts)),
        "--steps",
        str(args.steps),
    ]
    for flag, value in (("--block-size", args.block_size), ("--lanes", args.lanes)):
        if value is not None:
            cmd += [flag, str(value)]
    env = None
    if devices:  # that many CPU devices, and every batch's blocks dealt out over them
        flags = (
            f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}"
        )
        env = dict(os.environ, XLA_FLAGS=flags.strip())
        cmd += ["--devices", "all"]
    elif args.devices:
        cmd += ["--devices", args.devices]
    if processes:
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # one device each
        with socket.socket() as sock:
            sock.bind(("localhost", 0))
            port = sock.getsockname()[1]
        cmd += ["--devices", "global", "--join", f"localhost:{port},{processes}"]
    t = time.perf_counter()
    procs = [subprocess.Popen(cmd + ([] if not processes else ["--rank", str(i)]), env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(max(1, processes))]  # fmt: skip
    outs = [p.communicate() for p in procs]
    wall = time.perf_counter() - t
    for p, (_, err) in zip(procs, outs, strict=True):
        if p.returncode:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{err[-3000:]}")
    last = outs[0][0].strip().splitlines()[-1]
    return wall, {int(k): v for k, v in json.loads(last).items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=16)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--demos", default="4,16,64")
    ap.add_argument("--steps", type=int, default=None, help="Adam steps (default: the recommended)")
    ap.add_argument(
        "--block-size",
        type=int,
        default=None,
        help="fits per compiled program (default: the library's, 4 on CPU)",
    )
    ap.add_argument(
        "--lanes",
        type=int,
        default=None,
        help="blocks a device runs side by side (default: one a core)",
    )
    ap.add_argument("--devices", default=None, help="'all': each batch's blocks over every device")
    ap.add_argument(
        "--sharded",
        type=int,
        default=2,
        help="also run the batched seeds on this many CPU devices (0: skip)",
    )
    ap.add_argument(
        "--processes",
        type=int,
        default=2,
        help="also run the batched seeds in this many joined processes (0: skip)",
    )
    ap.add_argument("--job", choices=["one", "batch", "sweep"], help=argparse.SUPPRESS)
    ap.add_argument("--join", help=argparse.SUPPRESS)  # coordinator,processes of a job
    ap.add_argument("--rank", type=int, default=0, help=argparse.SUPPRESS)
    add_page_argument(ap, "sweep_speed")
    args = ap.parse_args()
    if args.steps is None:
        args.steps = recommended_steps("dgpirl")
    counts = [int(c) for c in args.demos.split(",")]
    if args.job:
        if args.join:
            address, processes = args.join.split(",")
            jax.distributed.initialize(address, int(processes), args.rank)
        print(json.dumps(job(args.job, args.size, args.seeds, counts, args.steps, args.devices,
                             args.block_size, args.lanes)))  # fmt: skip
        return
    machine = header("float64")
    blocks = f"blocks of {args.block_size or default_block_size()}" + (
        f", {args.lanes} lane(s)" if args.lanes else ""
    )
    print(machine, f"| {len(jax.local_devices())} device(s) | each row a fresh process | {blocks}")
    lines = ["| measurement | seconds | against one at a time | EVD |", "|---|---|---|---|"]

    def say(line):
        lines.append(line)
        print(line, flush=True)

    mid = [counts[len(counts) // 2]]
    w1, _ = fresh("one", args, 1, mid)
    w8, r8 = fresh("batch", args, args.seeds, mid)
    say(f"| 1 seed, {mid[0]} demonstrations | {w1:.1f} | | |")
    say(f"| {args.seeds} seeds, {mid[0]} demonstrations, batched | {w8:.1f} | {w8 / w1:.2f}x one "
        f"seed's wall time, {args.seeds * w1 / w8:.1f}x the throughput | |")  # fmt: skip
    if args.sharded:
        ws, rs = fresh("batch", args, args.seeds, mid, devices=args.sharded)
        diff = np.max(np.abs(np.subtract(rs[mid[0]]["evd"], r8[mid[0]]["evd"])))
        say(f"| the same on {args.sharded} CPU devices of one process | {ws:.1f} | | max "
            f"difference from 1 device {diff:.3g} |")  # fmt: skip
    if args.processes:
        wp, rp = fresh("batch", args, args.seeds, mid, processes=args.processes)
        diff = np.max(np.abs(np.subtract(rp[mid[0]]["evd"], r8[mid[0]]["evd"])))
        say(f"| the same over {args.processes} processes of 1 CPU device (jax.distributed) | "
            f"{wp:.1f} | | max difference from 1 device {diff:.3g} |")  # fmt: skip
    w_one, r_one = fresh("one", args, args.seeds, counts)
    w_batch, r_batch = fresh("batch", args, args.seeds, counts)
    total = args.seeds * len(counts)
    for n in counts:
        a, b = r_one[n], r_batch[n]
        say(f"| {n} demonstrations x {args.seeds} seeds, the fits alone: one at a time / batched | "
            f"{a['seconds']:.1f} / {b['seconds']:.1f} | {a['seconds'] / b['seconds']:.1f}x | mean "
            f"{np.mean(a['evd']):.2f} / {np.mean(b['evd']):.2f}, max difference "
            f"{np.max(np.abs(np.subtract(a['evd'], b['evd']))):.3g} |")  # fmt: skip
    say(f"| all {total} settings, a fresh process each way: one at a time / batched | "
        f"{w_one:.1f} / {w_batch:.1f} | {w_one / w_batch:.1f}x ({60 * total / w_one:.1f} / "
        f"{60 * total / w_batch:.1f} settings a minute) | |")  # fmt: skip
    w_sweep, r_sweep = fresh("sweep", args, args.seeds, counts)
    diffs = [np.max(np.abs(np.subtract(r_sweep[n]["evd"], r_batch[n]["evd"]))) for n in counts]
    group = max(r_sweep[n]["group"] for n in counts)
    say(f"| all {total} settings in one run_method_batch call ({group} problems in a group), "
        f"a fresh process | {w_sweep:.1f} | "
        f"{w_one / w_sweep:.1f}x ({60 * total / w_sweep:.1f} settings a minute) | max difference "
        f"from batched per count {max(diffs):.3g} |")  # fmt: skip
    about = (f"DGP-IRL at its recommended settings on object world {args.size}x{args.size}, "
             f"seeds 0-{args.seeds - 1} x {args.demos} demonstrations; "
             f"{len(jax.local_devices())} device(s), {blocks}; seconds of wall time, each row a "
             "fresh process (imports and compilation count) unless it says the fits alone")  # fmt: skip
    write_pages(args.page, "sweep_speed", machine, lines, about)


if __name__ == "__main__":
    main()
