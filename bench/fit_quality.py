"""Fit quality on object world: training and transfer EVD of MaxEnt, GPIRL and DGP-IRL.

Object world (continuous features, determinism 0.7, demonstrations of length
8), several demonstration counts and seeds, every method at its recommended
settings (``dgpirl_ppl.experiments.run_method``), greedy-planner EVD on the
training world and on fresh transfer worlds.

    python bench/fit_quality.py [--size 16] [--demos 4,16,64] [--seeds 3] [--transfer 2]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _common import add_page_argument, header, write_pages  # noqa: E402

import dgpirl_ppl as dp  # noqa: E402
from dgpirl_ppl.experiments import run_method  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=16)
    p.add_argument("--demos", default="4,16,64")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--transfer", type=int, default=2)
    p.add_argument("--methods", default="maxent,gpirl,dgpirl")
    add_page_argument(p, "fit_quality")
    args = p.parse_args(argv)
    methods = args.methods.split(",")
    machine = header("float64")
    print(machine)
    about = (f"object world {args.size}x{args.size}, continuous features, determinism 0.7, "
             f"length 8, {args.seeds} seeds, {args.transfer} transfer worlds per seed, greedy "
             "EVD (mean ± sd over seeds), median seconds of a fit")  # fmt: skip
    print(f"# {about}")
    rows = {}
    for n in [int(x) for x in args.demos.split(",")]:
        for seed in range(args.seeds):
            world = dp.worlds.objectworld(size=args.size, seed=seed)
            transfer = dp.worlds.transfer_worlds(
                lambda seed: dp.worlds.objectworld(size=args.size, seed=seed),
                1000 + 100 * seed,
                args.transfer,
            )
            demos = world.sample_demonstrations(jax.random.PRNGKey(seed), num=n, length=8)
            for method in methods:
                rm = run_method(method, world.features, world.mdp, demos, seed=seed)
                evd = float(dp.expected_value_difference(world.mdp, world.reward, rm.reward))
                evd_t = [
                    float(
                        dp.expected_value_difference(t.mdp, t.reward, rm.predict(t.features, t.mdp))
                    )
                    for t in transfer
                ]
                rows.setdefault((n, method), []).append((evd, np.mean(evd_t), rm.seconds))
                print(
                    f"#   N={n} seed={seed} {method}: EVD {evd:.2f}, transfer {np.mean(evd_t):.2f}, {rm.seconds:.1f} s",
                    flush=True,
                )
    lines = ["| demos | method | train EVD | transfer EVD | fit s |", "|---|---|---|---|---|"]
    for (n, method), vals in rows.items():
        v = np.asarray(vals)
        lines.append(f"| {n} | {method} | {v[:, 0].mean():.2f} ± {v[:, 0].std():.2f} | "
                     f"{v[:, 1].mean():.2f} ± {v[:, 1].std():.2f} | {np.median(v[:, 2]):.1f} |")  # fmt: skip
    print("\n".join(lines))
    write_pages(args.page, "fit_quality", machine, lines, about)


if __name__ == "__main__":
    main()
