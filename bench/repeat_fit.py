"""One fit repeated in one process: the first, then the same data with other seeds.

A repeat lowers to the program the first fit compiled, and reuses it
(``dgpirl_ppl/inference/_programs.py``); another demonstration count or world
is another program. On the original code's object world 32x32 run with 16
demonstrations (``bench/data/runs``):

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

from _common import header  # noqa: E402
from vs_original import RUNS, grid_mdp  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--methods", default="maxent,dgpirl")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import dgpirl_ppl as dp
    from dgpirl_ppl.mdp import Demonstrations

    print(header("float64"), flush=True)
    d = dict(np.load(RUNS / "objectworld32_maxent_s1_N16.npz"))
    mdp = grid_mdp(d)
    demos = Demonstrations.from_array(np.asarray(d["demos_0based"], np.int64))
    print("| method | first fit s | repeats (seeds 1, 2, ...) s |\n|---|---|---|")
    for method in args.methods.split(","):
        seconds = []
        for seed in range(args.repeats + 1):
            t0 = time.perf_counter()
            dp.experiments.run_method(method, d["features"], mdp, demos, seed=seed, warn=False)
            seconds.append(time.perf_counter() - t0)
        print(f"| {method} | {seconds[0]:.2f} | {' / '.join(f'{s:.2f}' for s in seconds[1:])} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
