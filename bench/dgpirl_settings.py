"""Choose DGP-IRL's recommended fit settings on tuning worlds, by a written rule.

The candidates differ in how the paper's bound is optimised (Adam or L-BFGS,
steps, restarts from different starts). Each is fitted on *tuning* worlds
that no other benchmark uses (object world and binary world 16x16, placement
seeds 100..; 4 and 16 demonstrations of length 8 drawn with the world's
seed), and scored by the greedy EVD on the training world and on one fresh
transfer world per seed. The rule (DESIGN-NOTES.md): a candidate replaces
the current recommendation (``adam500``) only when its mean of (training EVD
+ transfer EVD) / 2 over all tuning fits is lower by more than 5%, and among
such candidates the cheapest wins; the result is then checked on data it was
not tuned on, the original code's runs (``bench/vs_original.py``).

    python bench/dgpirl_settings.py [--seeds 4] [--demos 4,16] [--candidates a,b,...]
        [--out dgpirl_settings.jsonl]

Rows stream to ``--out`` and a rerun skips finished rows.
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

from _common import header  # noqa: E402

BASE_SEED = 100
TRANSFER_OFFSET = 500


def candidates():
    import optax

    return {
        "adam500": dict(steps=500, lr=0.05),
        "adam500_r4": dict(steps=500, lr=0.05, restarts=4),
        "adam500_w4": dict(steps=500, lr=0.05, layers=(4,)),
        "adam500_w6_noic": dict(steps=500, lr=0.05, layers=(6,), input_connected=False),
        "adam500_w4_noic": dict(steps=500, lr=0.05, layers=(4,), input_connected=False),
        "adam150": dict(steps=150, lr=0.05),
        "adam500_lr01": dict(steps=500, lr=0.01),
        "adam500_lr02": dict(steps=500, lr=0.02),
        "adam500_lam10": dict(steps=500, lr=0.05, lambda_factor=10.0),
        "adam500_lam250": dict(steps=500, lr=0.05, lambda_factor=250.0),
        "adam500_K128": dict(steps=500, lr=0.05, num_inducing=128),
        "adam500_learnlam": dict(steps=500, lr=0.05, learn_lambda=True),
        "adam500_learnk": dict(steps=500, lr=0.05, learn_kernel=True),
        "adam1000": dict(steps=1000, lr=0.05),
        "lbfgs300": dict(steps=300, optimizer=optax.lbfgs(), window=1),
        "lbfgs300_r4": dict(steps=300, optimizer=optax.lbfgs(), window=1, restarts=4),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--demos", default="4,16")
    p.add_argument("--worlds", default="objectworld,binaryworld")
    p.add_argument("--candidates", default=None)
    p.add_argument("--out", default="dgpirl_settings.jsonl")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    import dgpirl_ppl as dp
    from dgpirl_ppl.experiments import make_world, run_method

    cands = candidates()
    names = args.candidates.split(",") if args.candidates else list(cands)
    out = Path(args.out)
    done = {}
    if out.exists():
        for line in out.read_text().splitlines():
            row = json.loads(line)
            done[(row["candidate"], row["world"], row["demos"], row["seed"])] = row
    print(header("float64"), flush=True)
    rows = []
    for world in args.worlds.split(","):
        for seed in range(BASE_SEED, BASE_SEED + args.seeds):
            train = make_world(world, 16, seed)
            test = make_world(world, 16, seed + TRANSFER_OFFSET)
            for N in (int(x) for x in args.demos.split(",")):
                demos = train.sample_demonstrations(jax.random.PRNGKey(seed), num=N, length=8)
                for name in names:
                    key = (name, world, N, seed)
                    if key not in done:
                        t0 = time.perf_counter()
                        rm = run_method(
                            "dgpirl", train.features, train.mdp, demos, seed=0, **cands[name]
                        )
                        evd = float(
                            dp.expected_value_difference(train.mdp, train.reward, rm.reward)
                        )
                        r_t = rm.predict(test.features, test.mdp)
                        evd_t = float(dp.expected_value_difference(test.mdp, test.reward, r_t))
                        row = dict(
                            candidate=name, world=world, demos=N, seed=seed, evd_train=evd,
                            evd_transfer=evd_t, bound=-float(np.min(rm.fit.final_losses)),
                            seconds=time.perf_counter() - t0,
                        )  # fmt: skip
                        with out.open("a") as fh:
                            fh.write(json.dumps(row) + "\n")
                        done[key] = row
                    r = done[key]
                    rows.append(r)
                    print(
                        f"{world} N={N} seed={seed} {name:<12s} train {r['evd_train']:6.2f} "
                        f"transfer {r['evd_transfer']:6.2f} bound {r['bound']:10.2f} {r['seconds']:5.1f} s",
                        flush=True,
                    )
    print()
    print(table(rows))
    return 0


def table(rows) -> str:
    by = collections.defaultdict(list)
    for r in rows:
        by[r["candidate"]].append(r)
    lines = [
        "| candidate | fits | mean train EVD | mean transfer EVD | score | worst train | median s |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, rs in by.items():
        tr = np.mean([r["evd_train"] for r in rs])
        tt = np.mean([r["evd_transfer"] for r in rs])
        lines.append(
            f"| {name} | {len(rs)} | {tr:.2f} | {tt:.2f} | {(tr + tt) / 2:.2f} "
            f"| {max(r['evd_train'] for r in rs):.2f} | {np.median([r['seconds'] for r in rs]):.1f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
