"""Every method on gymnasium's own problems, experts from the environment's own reward.

Five toy-text problems (issue 42): CliffWalking-v1, CliffWalking-v1 with
``is_slippery=True``, Taxi (v4, or v3 where v4 is not registered), FrozenLake
8x8 slippery and not. Each is the environment's model as a
:class:`~dgpirl_ppl.mdp.TabularMDP` (``from_gymnasium``: terminal states
absorbing, the environment's own start, discount 0.99); the expert is the
soft-optimal policy of 10 x ``gymnasium_reward(env)`` (``--expert soft``, close
to uniform on slippery FrozenLake: its demonstrations' log-likelihood is the
uniform policy's to 0.1 nat in 640 steps) or the optimal policy of the reward
itself (``--expert optimal``), 32 demonstrations of 20 steps from the
environment's start (``jax.random.PRNGKey(seed)``). The
features are README-style (``features``): tiles or one-hots, and the row and
column scaled to [0, 1] where the state is a cell. On CliffWalkingSlippery every
method also fits a state-action model, features (S, A, F) = the state's
one-hot next to the action's one-hot (a CliffWalking step into the cliff and
a step along it can lead to the same state: only a state-action reward tells
them apart).

Every method runs through ``run_method`` at its recommended settings (with
``--dgpirl '{"steps": 1000}'``: DGP-IRL with those options instead). Printed per
fit: the training EVD (greedy planner, from the environment's start), the zero
reward's, seconds, and which of run_method's warnings
(:class:`~dgpirl_ppl.experiments.ConvergenceWarning`) fired: ``loss`` (the
loss still falling at the end), ``agreement`` (the learned reward's greedy
policy agrees with the demonstrations no more often than a uniformly random
policy); then the issue's target per problem: DGP-IRL's EVD at most MaxEnt's
plus 5% of the zero reward's, and below the zero reward's (on
CliffWalkingSlippery also: the state-action DGP-IRL below half the zero
reward's).

    python bench/own_environments.py [--problems cliff,cliff_slippery,taxi,frozen,frozen_slippery]
        [--methods maxent,gpirl,dgpirl,mmp,mwal,learch] [--num 32] [--length 20] [--seed 0]
        [--expert soft|optimal]
        [--dgpirl '{"steps": 1000}']
"""

from __future__ import annotations

import argparse
import json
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
from dgpirl_ppl.mdp import TabularMDP, gymnasium_reward, state_action_features  # noqa: E402

METHODS = ("maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch")


def _taxi_id() -> str:
    return "Taxi-v4" if "Taxi-v4" in gym.registry else "Taxi-v3"


#: name: (gymnasium id, make options, a state-action model as well)
PROBLEMS = {
    "cliff": ("CliffWalking-v1", {}, False),
    "cliff_slippery": ("CliffWalking-v1", {"is_slippery": True}, True),
    "taxi": (None, {}, False),
    "frozen": ("FrozenLake-v1", {"map_name": "8x8", "is_slippery": False}, False),
    "frozen_slippery": ("FrozenLake-v1", {"map_name": "8x8", "is_slippery": True}, False),
}


def _cells(n_rows: int, n_cols: int) -> np.ndarray:
    """(S, 2) row and column of each cell, scaled to [0, 1]."""
    row, col = np.divmod(np.arange(n_rows * n_cols), n_cols)
    return np.column_stack([row / (n_rows - 1), col / (n_cols - 1)])


def features(env) -> np.ndarray:
    """README-style (S, F) state features of a toy-text environment."""
    u = env.unwrapped
    name = type(u).__name__
    if name == "FrozenLakeEnv":  # the README's: S/F/H/G tiles, row, column
        desc = u.desc.reshape(-1)
        tiles = np.stack([desc == t for t in (b"S", b"F", b"H", b"G")], 1)
        return np.column_stack([tiles, _cells(*u.desc.shape)]).astype(float)
    if name == "CliffWalkingEnv":  # start, cliff, goal, other; row, column
        n_rows, n_cols = u.shape
        S = n_rows * n_cols
        start, goal = int(u.start_state_index), S - 1
        cliff = np.asarray(u._cliff).reshape(-1)
        is_start, is_goal = np.arange(S) == start, np.arange(S) == goal
        other = ~(cliff | is_start | is_goal)
        tiles = np.stack([is_start, other, cliff, is_goal], 1)
        return np.column_stack([tiles, _cells(n_rows, n_cols)]).astype(float)
    if name == "TaxiEnv":  # the taxi's row and column; passenger's place (5), destination (4)
        S = u.observation_space.n
        dec = np.array([list(u.decode(s)) for s in range(S)])  # taxi row, col, passenger, dest
        n_rows, n_cols = u.desc.shape[0] - 2, (u.desc.shape[1] - 1) // 2
        place, dest = np.eye(5)[dec[:, 2]], np.eye(4)[dec[:, 3]]
        return np.column_stack(
            [dec[:, 0] / (n_rows - 1), dec[:, 1] / (n_cols - 1), place, dest]
        ).astype(float)
    raise ValueError(f"no features for {name}")


#: the experts ``--expert`` chooses from: the soft-optimal policy of 10 x the
#: environment's reward, or the optimal (greedy) policy of the reward itself
EXPERT_NAMES = {
    "soft": "the soft-optimal policy of 10 x gymnasium_reward",
    "optimal": "the optimal (greedy) policy of gymnasium_reward",
}
EXPERTS = tuple(EXPERT_NAMES)


def expert_policy(mdp, r_true, expert: str):
    """(S, A) action probabilities of the expert named by ``--expert``."""
    if expert == "soft":
        return dp.soft_value_iteration(mdp, 10.0 * r_true).policy
    if expert == "optimal":
        return dp.value_iteration(mdp, r_true).policy
    raise ValueError(f"expert must be one of {EXPERTS}; got {expert!r}")


def problem(name: str, num: int, length: int, seed: int, expert: str = "soft"):
    env_id, make_opts, state_action = PROBLEMS[name]
    env = gym.make(env_id or _taxi_id(), **make_opts)
    mdp = TabularMDP.from_gymnasium(env, discount=0.99)
    r_true = gymnasium_reward(env)
    policy = expert_policy(mdp, r_true, expert)
    demos = dp.sample_demonstrations(jax.random.PRNGKey(seed), mdp, policy, num=num, length=length)
    label = env.spec.id + ("" if not make_opts.get("is_slippery") else " slippery")
    if "map_name" in make_opts:
        label = label.replace("-v1", f"-v1 {make_opts['map_name']}")
    return label, mdp, r_true, demos, features(env), state_action


def fit_one(method, X, mdp, demos, r_true, options):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        t0 = time.perf_counter()
        rm = run_method(method, X, mdp, demos, **options)
        seconds = time.perf_counter() - t0
    fired = sorted(
        {getattr(w.message, "check", "?") for w in caught if w.category is ConvergenceWarning}
    )
    evd = float(dp.expected_value_difference(mdp, r_true, rm.reward))
    return evd, seconds, fired


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--problems", default=",".join(PROBLEMS))
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--num", type=int, default=32)
    p.add_argument("--length", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--expert", choices=EXPERTS, default="soft")
    p.add_argument("--dgpirl", default="{}", help="DGP-IRL's options, as JSON (default: none)")
    add_page_argument(p, "own_environments[_optimal]")
    args = p.parse_args(argv)
    dgp_opts = json.loads(args.dgpirl)
    if "layers" in dgp_opts:
        dgp_opts["layers"] = tuple(dgp_opts["layers"])
    methods = args.methods.split(",")
    machine = header("float64")
    print(machine, flush=True)
    about = (
        f"experts: {EXPERT_NAMES[args.expert]}; {args.num} demonstrations "
        f"of {args.length} steps from the environment's start, key {args.seed}; discount 0.99; "
        f"greedy EVD; DGP-IRL options {dgp_opts or 'recommended'}; warnings: run_method's "
        "ConvergenceWarning checks that fired"
    )
    print(f"# {about}", flush=True)
    lines = [
        "| problem | features | method | train EVD | zero EVD | seconds | warnings |",
        "|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    verdicts = []
    for name in args.problems.split(","):
        label, mdp, r_true, demos, X, state_action = problem(
            name, args.num, args.length, args.seed, args.expert
        )
        zero = float(dp.expected_value_difference(mdp, r_true, np.zeros(mdp.num_states)))
        kinds = [("state", X)]
        if state_action:
            one_hot = np.eye(mdp.num_states)  # the state's one-hot next to the action's
            kinds.append(("state-action", state_action_features(one_hot, mdp.num_actions)))
        evds = {}
        for kind, feats in kinds:
            for method in methods:
                options = dict(dgp_opts) if method == "dgpirl" else {}
                evd, seconds, fired = fit_one(method, feats, mdp, demos, r_true, options)
                evds[kind, method] = evd
                lines.append(
                    f"| {label} | {kind} {feats.shape} | {method} | {evd:.4f} | {zero:.4f} | "
                    f"{seconds:.1f} | {', '.join(fired) or '-'} |"
                )
                print(lines[-1], flush=True)
        if ("state", "dgpirl") in evds and ("state", "maxent") in evds:
            d, m = evds["state", "dgpirl"], evds["state", "maxent"]
            ok = d <= m + 0.05 * zero and d < zero
            line = f"{label}: DGP-IRL {d:.4f} <= MaxEnt {m:.4f} + 0.05 x zero {zero:.4f}"
            line += f" and < zero: {'yes' if ok else 'NO'}"
            if ("state-action", "dgpirl") in evds:
                sa = evds["state-action", "dgpirl"]
                line += f"; state-action DGP-IRL {sa:.4f} < zero / 2: "
                line += "yes" if sa < zero / 2 else "NO"
            verdicts.append(line)
    print()
    for line in verdicts:
        print("# " + line)
    verdict_lines = ["", "The issue's targets:", ""] + [f"- {line}" for line in verdicts]
    section = "own_environments" + ("" if args.expert == "soft" else f"_{args.expert}")
    write_pages(args.page, section, machine, lines + verdict_lines, about)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
