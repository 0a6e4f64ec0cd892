"""Choose DGP-IRL's recommended fit settings on tuning worlds, by a written rule.

The candidates differ in how the paper's bound is optimised (Adam or L-BFGS,
steps, restarts from different starts), in the model's options (widths,
lambda, inducing points, the fixed kernels' lengthscale factors), or average
several fits (an ensemble). Each is fitted on *tuning* worlds that no other
benchmark uses (object world and binary world 16x16, placement seeds 100..;
4 and 16 demonstrations of length 8 drawn with the world's seed), and scored
by the greedy EVD on the training world and on one fresh transfer world per
seed. The rule (DESIGN-NOTES.md): a candidate replaces the current
recommendation (``adam500``) only when its mean of (training EVD + transfer
EVD) / 2 over all tuning fits is lower by more than 5%, and among such
candidates the cheapest wins; the result is then checked on data it was not
tuned on, the original code's runs (``bench/vs_original.py``).

    python bench/dgpirl_settings.py [--seeds 4] [--demos 4,16] [--candidates a,b,...]
        [--determinism 0.7] [--out dgpirl_settings.jsonl]

``--determinism`` builds the tuning worlds at another determinism (the
original code's binary world runs use 1.0); rows record it.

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
#: The tuning worlds' determinism unless --determinism says otherwise (both worlds' default).
DEFAULT_DETERMINISM = 0.7
TRANSFER_OFFSET = 500


def candidates():
    import optax

    return {
        # run_method's recommendation (on 0/1 features: BINARY_FEATURES_DGPIRL)
        "adam500": dict(steps=500, lr=0.05),
        # the recommendation for continuous features, on every world
        "adam500_ic": dict(steps=500, lr=0.05, layers=(2,), input_connected=True),
        "adam500_r4": dict(steps=500, lr=0.05, restarts=4),
        "adam500_w4": dict(steps=500, lr=0.05, layers=(4,)),
        "adam500_w6_noic": dict(steps=500, lr=0.05, layers=(6,), input_connected=False),
        "adam500_w4_noic": dict(steps=500, lr=0.05, layers=(4,), input_connected=False),
        "adam500_noic": dict(steps=500, lr=0.05, input_connected=False),
        "adam150": dict(steps=150, lr=0.05),
        # the planner (and its derivative's solve) to 1e-6 instead of 1e-8
        "adam500_tol6": dict(steps=500, lr=0.05, planner_tol=1e-6),
        # ... and to 1e-10: what a perturbation of the solves alone moves
        "adam500_tol10": dict(steps=500, lr=0.05, planner_tol=1e-10),
        "adam500_lr01": dict(steps=500, lr=0.01),
        "adam500_lr02": dict(steps=500, lr=0.02),
        "adam500_lam10": dict(steps=500, lr=0.05, lambda_factor=10.0),
        "adam500_lam250": dict(steps=500, lr=0.05, lambda_factor=250.0),
        "adam500_K128": dict(steps=500, lr=0.05, num_inducing=128),
        "adam500_learnlam": dict(steps=500, lr=0.05, learn_lambda=True),
        "adam500_learnk": dict(steps=500, lr=0.05, learn_kernel=True),
        "adam1000": dict(steps=1000, lr=0.05),
        # Adam at 0.05 decayed to 0 over the 500 steps (the last iterates settle).
        "adam500_cos": dict(
            steps=500, optimizer=optax.adam(optax.cosine_decay_schedule(0.05, 500))
        ),
        "adam500_lin": dict(steps=500, optimizer=optax.adam(optax.linear_schedule(0.05, 0.0, 500))),
        # the mean of the iterates of the last 250 / 100 steps (fit's average_from)
        "adam500_avg250": dict(steps=500, lr=0.05, average_from=250),
        "adam500_avg400": dict(steps=500, lr=0.05, average_from=400),
        "lbfgs300": dict(steps=300, optimizer=optax.lbfgs(), window=1),
        "lbfgs300_r4": dict(steps=300, optimizer=optax.lbfgs(), window=1, restarts=4),
        "lbfgs500": dict(steps=500, optimizer=optax.lbfgs(), window=1),
        # minFunc's memory (the toolkit's and the DGP-IRL authors' L-BFGS: 100 corrections)
        "lbfgs500_m100": dict(steps=500, optimizer=optax.lbfgs(memory_size=100), window=1),
        # The fixed kernels' inverse squared lengthscales, factor / range^2
        # (default 10): the reward GP's (rls) and the latent layers' (lls).
        **{
            f"adam500_{tag}{f:g}": dict(steps=500, lr=0.05, **{option: float(f)})
            for tag, option in (
                ("rls", "reward_lengthscale_factor"),
                ("lls", "latent_lengthscale_factor"),
            )
            for f in (1, 3, 30)
        },
        "adam500_ls3": dict(
            steps=500, lr=0.05, reward_lengthscale_factor=3.0, latent_lengthscale_factor=3.0
        ),
        # Autoguides on the recommended model (Trace_ELBO, one particle), started at the
        # blocks' declared starts (init_to_declared, fit's default for them)
        "autonormal500": dict(steps=500, lr=0.02, guide="autonormal"),
        "autonormal500_lr05": dict(steps=500, lr=0.05, guide="autonormal"),
        "autonormal2000": dict(steps=2000, lr=0.02, guide="autonormal"),
        "autodelta500": dict(steps=500, lr=0.02, guide="autodelta"),
        # An ensemble: the mean reward of fits from the restarts' starts (see fit_and_score).
        "adam500_ens4": dict(steps=500, lr=0.05, ensemble=4),
    }


def fit_and_score(spec: dict, train, test, demos) -> dict:
    """Fit one candidate on ``train``; its EVDs on ``train`` and ``test`` and its bound.

    ``ensemble=K`` in ``spec`` fits K members instead, one from each of the K
    starts that ``restarts=K`` would use (:meth:`PaperGuide.starts`), and
    scores the mean of their rewards (on ``test``, the mean of their
    transferred rewards); the bound reported is the best member's, and each
    member's own EVDs are kept too (``members``: ``[[train, transfer], ...]``).
    """
    import dgpirl_ppl as dp
    from dgpirl_ppl.experiments import run_method
    from dgpirl_ppl.experiments.settings import _restart_starts, _svi_plan

    spec = dict(spec)
    members = spec.pop("ensemble", None)
    t0 = time.perf_counter()
    if members is None:
        fits = [run_method("dgpirl", train.features, train.mdp, demos, seed=0, **spec)]
    else:
        # the starts run_method(..., restarts=members) would give its restarts
        plan = _svi_plan("dgpirl", {**spec, "restarts": int(members)}, train.features)
        starts = _restart_starts(plan, 0, train.features, train.mdp, demos)
        fits = [
            run_method("dgpirl", train.features, train.mdp, demos, seed=0, init_params=s, **spec)
            for s in starts
        ]
    rewards = [rm.reward for rm in fits]
    rewards_t = [np.asarray(rm.predict(test.features, test.mdp)) for rm in fits]
    seconds = time.perf_counter() - t0

    def evds(reward, reward_t):
        return [
            float(dp.expected_value_difference(train.mdp, train.reward, reward)),
            float(dp.expected_value_difference(test.mdp, test.reward, reward_t)),
        ]

    evd, evd_t = evds(np.mean(rewards, 0), np.mean(rewards_t, 0))
    out = dict(
        evd_train=evd, evd_transfer=evd_t,
        bound=-min(float(np.min(rm.fit.final_losses)) for rm in fits), seconds=seconds,
    )  # fmt: skip
    if members is not None:
        out["members"] = [evds(r, r_t) for r, r_t in zip(rewards, rewards_t, strict=True)]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--demos", default="4,16")
    p.add_argument("--worlds", default="objectworld,binaryworld")
    p.add_argument("--candidates", default=None)
    p.add_argument(
        "--determinism",
        type=float,
        default=None,
        help="the worlds' determinism (default: the world's own, 0.7)",
    )
    p.add_argument("--out", default="dgpirl_settings.jsonl")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    from dgpirl_ppl.experiments import make_world

    cands = candidates()
    names = args.candidates.split(",") if args.candidates else list(cands)
    out = Path(args.out)
    done = {}
    if out.exists():
        for line in out.read_text().splitlines():
            row = json.loads(line)
            done[_row_key(row)] = row
    print(header("float64"), flush=True)
    rows = []
    opts = {} if args.determinism is None else {"determinism": args.determinism}
    det = DEFAULT_DETERMINISM if args.determinism is None else args.determinism
    for world in args.worlds.split(","):
        for seed in range(BASE_SEED, BASE_SEED + args.seeds):
            train = make_world(world, 16, seed, **opts)
            test = make_world(world, 16, seed + TRANSFER_OFFSET, **opts)
            for N in (int(x) for x in args.demos.split(",")):
                demos = train.sample_demonstrations(jax.random.PRNGKey(seed), num=N, length=8)
                for name in names:
                    row = dict(candidate=name, world=world, demos=N, seed=seed)
                    if det != DEFAULT_DETERMINISM:
                        row["determinism"] = det
                    key = _row_key(row)
                    if key not in done:
                        row.update(fit_and_score(cands[name], train, test, demos))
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


def _row_key(row: dict) -> tuple:
    return (row["candidate"], row["world"], row["demos"], row["seed"],
            row.get("determinism", DEFAULT_DETERMINISM))  # fmt: skip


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
