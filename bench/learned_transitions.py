"""IRL on logged episodes with the transition model learned from the same logs.

Slippery FrozenLake 8x8 (issue 42's target): an expert, the soft-optimal policy
of ``--scale`` (100) x the environment's own reward, is rolled through the real ``env.step``
(``dgpirl_ppl.mdp.gymnasium.record``: ``--episodes`` episodes of at most
``--max-steps`` steps, each ending where the environment ends it). Every method
is then fitted twice on those demonstrations: with the environment's true model
(``TabularMDP.from_gymnasium``) and with the model estimated from the logged
transitions alone (``TabularMDP.from_transitions``, Laplace smoothing on the
observed successors, unvisited pairs staying put). Both learned rewards are
scored on the TRUE MDP (greedy EVD from the environment's start), so the
difference is what not knowing the dynamics costs. Also printed: how far the
learned model is from the true one (total-variation distance, mean over the
visited state-action pairs and over all pairs).

    python bench/learned_transitions.py [--episodes 32] [--max-steps 100]
        [--seeds 0-9] [--methods maxent,gpirl,dgpirl] [--features readme|tiles] [--scale 100]

At scale 10 the expert is close to uniform on this map (its largest action
probability averages 0.27, and few episodes reach the goal): there is little
to learn from its logs with either model.

The target: the learned model's EVD within 0.05 of the true model's. ``--page``
writes the section ``learned_transitions`` (README features) or
``learned_transitions_tiles`` (``--features tiles``).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
jax.config.update("jax_enable_x64", True)

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from _common import add_page_argument, header, write_pages  # noqa: E402

import dgpirl_ppl as dp  # noqa: E402
from dgpirl_ppl.experiments import ConvergenceWarning, run_method  # noqa: E402
from dgpirl_ppl.mdp import TabularMDP, gymnasium_reward  # noqa: E402
from dgpirl_ppl.mdp.gymnasium import record  # noqa: E402


def lake_features(env, kind: str) -> np.ndarray:
    """(S, F): the map's tiles (S/F/H/G one-hots), and with ``readme`` the row and column."""
    desc = env.unwrapped.desc
    n = desc.shape[0]
    tiles = np.stack([desc.reshape(-1) == t for t in (b"S", b"F", b"H", b"G")], 1)
    if kind == "tiles":
        return tiles.astype(float)
    row, col = np.divmod(np.arange(n * n), n)
    return np.column_stack([tiles, row / (n - 1), col / (n - 1)]).astype(float)


def seed_list(text: str) -> list[int]:
    """``"0-9"`` or ``"0,1,2"`` as a list of seeds."""
    if "-" in text:
        lo, hi = (int(x) for x in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(x) for x in text.split(",")]


def total_variation(a: TabularMDP, b: TabularMDP) -> np.ndarray:
    """(S, A) total-variation distance between two MDPs' next-state distributions."""
    return 0.5 * np.abs(np.asarray(a.to_dense()) - np.asarray(b.to_dense())).sum(-1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--max-steps", type=int, default=100)
    p.add_argument("--seeds", default="0-9", help="seeds: a range a-b or a list a,b,c")
    p.add_argument("--methods", default="maxent,gpirl,dgpirl")
    p.add_argument("--features", choices=("readme", "tiles"), default="readme")
    p.add_argument("--scale", type=float, default=100.0, help="the expert's inverse temperature")
    add_page_argument(p, "learned_transitions", "learned_transitions_tiles")
    args = p.parse_args(argv)
    machine = header("float64")
    print(machine, flush=True)
    env = gym.make("FrozenLake-v1", map_name="8x8", is_slippery=True)
    true = TabularMDP.from_gymnasium(env, discount=0.99)
    S, A = true.num_states, true.num_actions
    r_true = gymnasium_reward(env)
    expert = np.asarray(dp.soft_value_iteration(true, args.scale * r_true).policy)
    X = lake_features(env, args.features)
    zero = float(dp.expected_value_difference(true, r_true, np.zeros(S)))
    about = (
        f"FrozenLake-v1 8x8 slippery; expert: the soft-optimal policy of {args.scale:g} x "
        f"gymnasium_reward, {args.episodes} episodes of at most {args.max_steps} steps through "
        f"env.step; features {args.features} {X.shape}; greedy EVD on the true MDP from its "
        f"start; zero reward {zero:.4f}; TV: the learned model's total-variation distance to "
        "the true one"
    )
    print(f"# {about}", flush=True)
    lines = [
        "| seed | steps | TV visited / all | method | EVD true model | EVD learned model "
        "| difference | seconds true / learned | warnings true / learned |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    diffs: dict[str, list[float]] = {}
    seeds = seed_list(args.seeds)
    for seed in seeds:
        ep = record(env, expert, args.episodes, max_steps=args.max_steps, seed=seed)
        demos = ep.demonstrations
        learned = TabularMDP.from_transitions(
            ep.states, ep.actions, ep.next_states, S, A, discount=0.99, start=true.start
        )
        tv = total_variation(true, learned)
        visited = np.zeros((S, A), bool)
        for s_i, a_i in zip(ep.states, ep.actions, strict=True):
            visited[np.asarray(s_i), np.asarray(a_i)] = True
        steps = int(np.sum(np.asarray(demos.lengths)))
        for method in args.methods.split(","):
            evds, secs, fired = [], [], []
            for mdp in (true, learned):
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always", ConvergenceWarning)
                    t0 = time.perf_counter()
                    rm = run_method(method, X, mdp, demos, seed=seed)
                    secs.append(time.perf_counter() - t0)
                evds.append(float(dp.expected_value_difference(true, r_true, rm.reward)))
                checks = {getattr(w.message, "check", "?") for w in caught
                          if w.category is ConvergenceWarning}  # fmt: skip
                fired.append(",".join(sorted(checks)) or "-")
            diffs.setdefault(method, []).append(evds[1] - evds[0])
            lines.append(
                f"| {seed} | {steps} | {tv[visited].mean():.3f} / {tv.mean():.3f} | {method} | "
                f"{evds[0]:.4f} | {evds[1]:.4f} | {evds[1] - evds[0]:+.4f} | "
                f"{secs[0]:.1f} / {secs[1]:.1f} | {fired[0]} / {fired[1]} |"
            )
            print(lines[-1], flush=True)
    print()
    verdicts = []
    for method, d in diffs.items():
        worst = max(abs(v) for v in d)
        within = sum(abs(v) <= 0.05 for v in d)
        missed = [str(k) for k, v in zip(seeds, d, strict=True) if abs(v) > 0.05]
        verdicts.append(
            f"{method}: learned - true EVD, mean {np.mean(d):+.4f}, largest |.| {worst:.4f}; "
            f"within 0.05 on {within} of {len(d)} seeds"
            + ("" if not missed else f" (not on seed{'s' * (len(missed) > 1)} {', '.join(missed)})")
        )
        print(f"# {verdicts[-1]}")
    tail = ["", "The target, the learned model's EVD within 0.05 of the true model's:", ""]
    write_pages(
        args.page,
        "learned_transitions" + ("" if args.features == "readme" else f"_{args.features}"),
        machine,
        lines + tail + [f"- {v}" for v in verdicts],
        about,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
