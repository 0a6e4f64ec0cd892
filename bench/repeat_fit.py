"""One fit repeated in one process: the first, then the same data with other seeds.

A repeat lowers to the program the first fit compiled, and runs it
(``dgpirl_ppl/inference/engine/_programs.py``); another demonstration count or
world is another program. On the original code's object world 32x32 run with
16 demonstrations (``bench/data/runs``):

    python bench/repeat_fit.py [--methods maxent,dgpirl] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_page_argument, header, write_pages  # noqa: E402
from vs_original import RUNS, grid_mdp  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--methods", default="maxent,dgpirl")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-reuse", action="store_true", help="compile every fit anew")
    add_page_argument(p, "repeat_fit", "repeat_fit_no_reuse")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import dgpirl_ppl as dp
    from dgpirl_ppl.inference.engine import _programs
    from dgpirl_ppl.mdp import Demonstrations

    if args.no_reuse:
        _programs.MAX_PROGRAMS = 0
    machine = header("float64")
    reuse = "off (--no-reuse)" if args.no_reuse else "on"
    print(machine, "| reuse", reuse, flush=True)
    d = dict(np.load(RUNS / "objectworld32_maxent_s1_N16.npz"))
    mdp = grid_mdp(d)
    demos = Demonstrations.from_array(np.asarray(d["demos_0based"], np.int64))
    lines = ["| method | first fit s | repeats (seeds 1, 2, ...) s |", "|---|---|---|"]
    print("\n".join(lines))
    for method in args.methods.split(","):
        seconds = []
        for seed in range(args.repeats + 1):
            t0 = time.perf_counter()
            dp.experiments.run_method(method, d["features"], mdp, demos, seed=seed, warn=False)
            seconds.append(time.perf_counter() - t0)
        lines.append(
            f"| {method} | {seconds[0]:.2f} | {' / '.join(f'{s:.2f}' for s in seconds[1:])} |"
        )
        print(lines[-1], flush=True)
    about = (
        "one process, the original code's object world 32x32 run with 16 demonstrations, "
        f"each method fitted at its recommended settings with seeds 0-{args.repeats}; "
        f"program reuse {reuse}; seconds of each run_method call"
    )
    section = "repeat_fit_no_reuse" if args.no_reuse else "repeat_fit"
    write_pages(args.page, section, machine, lines, about)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
