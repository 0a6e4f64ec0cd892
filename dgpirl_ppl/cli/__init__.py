"""The ``dgpirl-ppl`` command line: demo, fit, sweep, report, latent.

Every subcommand has ``--help``. Computation runs in float64 (JAX's 64-bit
mode, switched on for this process only) unless ``--float32`` is given
(README, "Precision"). The commands that fit (demo, fit, sweep) keep their
compiled programs in JAX's persistent compilation cache, so that running one
again compiles little (``~/.cache/dgpirl_ppl/jax``, or
``$JAX_COMPILATION_CACHE_DIR``; ``--no-cache`` turns it off; :mod:`._cache`).
"""

from __future__ import annotations

import argparse
import sys

from ._args import (
    BASELINES,
    PROBABILISTIC,
    _add_fitting,
    _add_own_problem,
    _add_precision,
    _add_world,
    _count,
    _methods,
    _part,
    _positive,
    add_batching,
    add_distributed,
)
from ._cache import add_cache_flag
from .commands import _demo, _fit, _latent, _report, _sweep
from .commands import _setup as _setup  # the tests switch precision through it

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dgpirl-ppl",
        description="Deep Gaussian Process IRL (Jin et al., UAI 2017) as a NumPyro extension.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    d = sub.add_parser(
        "demo",
        help="DGP-IRL vs MaxEnt on a built-in object world",
        description="Fit DGP-IRL and MaxEnt IRL on an object world, print their "
        "training and transfer EVD and draw truth vs learned rewards.",
    )
    d.add_argument("--size", type=_positive, default=16, help="grid side (default 16)")
    d.add_argument("--demos", type=_positive, default=32, help="demonstrations (default 32)")
    d.add_argument("--transfer", type=_count, default=2, help="transfer worlds (default 2)")
    d.add_argument("--steps", type=_positive, default=None, help="SVI steps (method default)")
    d.add_argument("--seed", type=int, default=0, help="world, demonstration and fit seed")
    d.add_argument("--out", default="dgpirl-demo", help="output folder (default ./dgpirl-demo)")
    d.add_argument("--small", action="store_true", help="a tiny, fast run (for tests)")
    d.add_argument("--quiet", action="store_true", help="no progress bars")
    _add_precision(d)
    add_cache_flag(d)
    d.set_defaults(func=_demo)

    f = sub.add_parser(
        "fit",
        help="one run: fit, EVD, transfer EVD, pictures (a built-in world or your own problem)",
        description="Fit one method on one problem and write to --out. --world: a built-in "
        "world (result.json, reward.npy, fit.npz for the probabilistic methods, PNGs). "
        "--env ID: a gymnasium environment with its model (e.g. FrozenLake-v1), demonstrated "
        "by the soft-optimal policy of 10 x its own reward; --data FILE.npz: your features, "
        "dynamics and demonstrations (docs/your_environment.md). --env and --data write "
        "result.json (with the training EVD where the true reward is known, and the fit's "
        "warnings), reward.npy, loss.png and, on a grid, rewards.png.",
    )
    _add_world(f, demos_list=False, own_problems=True)
    _add_own_problem(f)
    f.add_argument("--method", choices=PROBABILISTIC + BASELINES, default="dgpirl")
    _add_fitting(f)
    f.add_argument("--seed", type=_count, default=0, help="world, demonstration and fit seed")
    f.add_argument("--out", required=True, help="output folder")
    f.add_argument("--quiet", action="store_true", help="no progress bar")
    f.set_defaults(func=_fit)

    s = sub.add_parser(
        "sweep",
        help="the evaluation protocol over methods, demos and seeds",
        description="Run every method x demonstration count x seed; stream one "
        "JSON row per run to --out; a rerun skips the rows already there.",
    )
    _add_world(s, demos_list=True)
    s.add_argument(
        "--methods",
        type=_methods,
        default=list(PROBABILISTIC + BASELINES),
        help="comma-separated, from maxent,gpirl,dgpirl,mmp,mwal,learch (default all)",
    )
    _add_fitting(s)
    s.add_argument("--seeds", type=_positive, default=8, help="restarts: seeds 0..N-1 (8)")
    s.add_argument("--out", default="results.jsonl", help="results file (JSONL)")
    s.add_argument(
        "--part",
        type=_part,
        default=(0, 1),
        metavar="I/N",
        help="run only the seeds s with s %% N == I (part I of a sweep split over N hosts, "
        "each with its own --out; concatenate the files to report them together)",
    )
    add_distributed(s, "sweep")
    add_batching(s)
    s.add_argument(
        "--keep-going",
        action="store_true",
        help="record a failed run and go on (a rerun retries it)",
    )
    s.set_defaults(func=_sweep)

    r = sub.add_parser(
        "report",
        help="figures and tables from a results file",
        description="EVD-vs-demonstrations plots with ±1 std bands, reward maps, "
        "the highway speeding box plot, results.md and summary.csv.",
    )
    r.add_argument("results", help="a JSONL results file from sweep")
    r.add_argument("--out", default="report", help="output folder (default ./report)")
    r.add_argument("--seed", type=int, default=None, help="seed of the reward maps (smallest)")
    r.add_argument(
        "--demos",
        type=_positive,
        default=None,
        help="demonstration count of the reward maps (largest)",
    )
    r.set_defaults(func=_report)

    la = sub.add_parser(
        "latent",
        help="the paper's Figure 5 from a dgpirl fit folder",
        description="States in two input dimensions and two latent dimensions "
        "(PCA of D), coloured by the true reward.",
    )
    la.add_argument("--fit", required=True, help="a folder written by 'dgpirl-ppl fit'")
    la.add_argument("--out", default=None, help="the PNG (default FIT/latent.png)")
    _add_precision(la)
    la.set_defaults(func=_latent)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as err:
        parser.exit(2, f"dgpirl-ppl {args.command}: error: {err}\n")
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
