"""DGP-IRL in float32 against float64, on the same worlds and demonstrations.

Object worlds 16x16 (placement seeds 100..), 16 demonstrations of length 8
drawn with the world's seed, ``run_method("dgpirl")`` at its recommended
settings; greedy-planner training EVD. Each precision runs in its own
process (JAX's x64 switch is global), the demonstrations are drawn in float64
in both, and the table prints both columns side by side.

    python bench/precision.py [--worlds 10] [--demos 16]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

BASE_SEED = 100


def _child(x64: bool, worlds: int, num: int) -> list[dict]:
    import jax

    jax.config.update("jax_enable_x64", True)
    import dgpirl_ppl as dp
    from dgpirl_ppl.experiments import run_method

    data = []
    for seed in range(BASE_SEED, BASE_SEED + worlds):
        world = dp.worlds.objectworld(size=16, seed=seed)
        demos = world.sample_demonstrations(jax.random.PRNGKey(seed), num=num, length=8)
        data.append((seed, world, np.asarray(demos.as_array())))
    jax.config.update("jax_enable_x64", x64)
    dtype = np.float64 if x64 else np.float32
    rows = []
    for seed, world, pairs in data:
        features = np.asarray(world.features, dtype)
        rm = run_method("dgpirl", features, world.mdp, pairs, seed=0)
        jax.config.update("jax_enable_x64", True)
        evd = float(dp.expected_value_difference(world.mdp, world.reward, np.asarray(rm.reward)))
        jax.config.update("jax_enable_x64", x64)
        rows.append(dict(seed=seed, evd=evd, seconds=rm.seconds))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", type=int, default=10)
    p.add_argument("--demos", type=int, default=16)
    p.add_argument("--child", choices=["32", "64"], default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        import warnings

        warnings.simplefilter("ignore")
        print(json.dumps(_child(args.child == "64", args.worlds, args.demos)))
        return 0
    from _common import header

    print(header("float32 and float64"), flush=True)
    out = {}
    for bits in ("64", "32"):
        cmd = [sys.executable, __file__, "--child", bits, "--worlds", str(args.worlds)]
        cmd += ["--demos", str(args.demos)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        out[bits] = json.loads(res.stdout.strip().splitlines()[-1])
    print("| world seed | float64 EVD | float32 EVD | float64 s | float32 s |")
    print("|---|---|---|---|---|")
    for a, b in zip(out["64"], out["32"], strict=True):
        print(
            f"| {a['seed']} | {a['evd']:.2f} | {b['evd']:.2f} | {a['seconds']:.1f} | {b['seconds']:.1f} |"
        )
    m64, m32 = (np.mean([r["evd"] for r in out[k]]) for k in ("64", "32"))
    print(f"| mean | {m64:.2f} | {m32:.2f} | | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
