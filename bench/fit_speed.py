"""Seconds of one DGP-IRL fit as the world grows, and the planner's share of them.

Object world of side ``--sizes`` (continuous features, determinism 0.7, seed
0), 16 demonstrations of length 8, DGP-IRL at its recommended settings
(``run_method("dgpirl")``: PaperGuide + PaperBound, its recommended Adam steps), float64.
Each size runs in a fresh process, so the seconds include compilation and
start-up as a user's first fit does. Beside them: one MaxEnt log-likelihood
value and gradient on that world (the planner a DGP-IRL step calls once), in
milliseconds, and that times the steps taken, as a share of the fit.
``--warm-start both`` (the default) fits every size twice, cold
(``warm_start=False``) and warm (``warm_start=True``: each step's planner
starting from the previous step's solution), one after the other, each in
its own process. The recommended setting, ``"auto"``, is the cold fit below
4,096 states and the warm one from there (64x64 and 128x128 here).

``--posterior`` times ``run_method(..., posterior="auto")`` instead (the fit
at the recommended warm start, then the Laplace posterior at it), and a
second ``laplace_posterior`` of the same fit in the same process, which runs
the first one's compiled programs (page section ``fit_speed_posterior``).

    python bench/fit_speed.py [--sizes 16,32,64,128] [--steps N] [--warm-start both|off|on]
    python bench/fit_speed.py --posterior [--sizes 16,32,64]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
jax.config.update("jax_enable_x64", True)

from _common import add_page_argument, header, median_ms, recommended_steps, write_pages  # noqa: E402


def job(size: int, steps: int, warm: bool) -> dict:
    """One fit (timed from before the world is built) and the planner's value+grad."""
    import numpy as np

    import dgpirl_ppl as dp
    from dgpirl_ppl.experiments import run_method

    t0 = time.perf_counter()
    world = dp.worlds.objectworld(size=size, seed=0)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=16, length=8)
    rm = run_method("dgpirl", world.features, world.mdp, demos, seed=0, steps=steps,
                    warm_start=warm)  # fmt: skip
    seconds = time.perf_counter() - t0
    evd = float(dp.expected_value_difference(world.mdp, world.reward, rm.reward))
    reward = jax.numpy.asarray(np.random.default_rng(0).normal(size=world.mdp.num_states))
    vg = jax.jit(jax.value_and_grad(lambda r: dp.maxent_log_likelihood(world.mdp, r, demos)))
    return dict(seconds=seconds, fit_seconds=rm.seconds, evd=evd,
                steps=int(rm.fit.steps_run[rm.fit.best_restart]),
                planner_ms=median_ms(vg, reward))  # fmt: skip


def posterior_job(size: int, steps: int) -> dict:
    """``run_method(..., posterior="auto")`` timed, then a second Laplace at its fit."""
    import dgpirl_ppl as dp
    from dgpirl_ppl.experiments import run_method
    from dgpirl_ppl.inference import laplace_posterior

    t0 = time.perf_counter()
    world = dp.worlds.objectworld(size=size, seed=0)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=16, length=8)
    rm = run_method("dgpirl", world.features, world.mdp, demos, seed=0, steps=steps,
                    posterior="auto")  # fmt: skip
    seconds = time.perf_counter() - t0
    t = time.perf_counter()
    again = laplace_posterior(rm.fit)
    info = again.info["laplace"]
    return dict(seconds=seconds, fit_seconds=rm.seconds, posterior_seconds=rm.posterior_seconds,
                again_seconds=time.perf_counter() - t, dimension=info["dimension"],
                newton_steps=info["newton_steps"])  # fmt: skip


def fresh_job(size: int, steps: int, *flags: str) -> tuple[float, dict]:
    """One job in a fresh process: (its wall seconds, its result)."""
    t = time.perf_counter()
    cmd = [sys.executable, __file__, "--job", str(size), "--steps", str(steps), *flags]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return time.perf_counter() - t, json.loads(out.stdout.strip().splitlines()[-1])


def start_table(about: str, head: list[str]) -> tuple[str, list[str]]:
    """Print the machine line, ``about`` and the table's head; (machine line, lines)."""
    machine = header("float64")
    print(machine)
    print(f"# {about}")
    print("\n".join(head))
    return machine, list(head)


def add_row(lines: list[str], *cells) -> None:
    """Append the table row of ``cells`` to ``lines`` and print it."""
    lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    print(lines[-1], flush=True)


def posterior_table(args) -> int:
    about = ("object world, 16 demonstrations of length 8, DGP-IRL recommended, "
             'run_method(..., posterior="auto"); a fresh process each')  # fmt: skip
    machine, lines = start_table(about, [
        "| grid | S | wall s (fresh process) | fit s | posterior s | again s "
        "| Gaussian dimension | Newton steps |",
        "|---|---|---|---|---|---|---|---|",
    ])  # fmt: skip
    for n in [int(v) for v in args.sizes.split(",")]:
        wall, r = fresh_job(n, args.steps, "--posterior")
        add_row(lines, f"{n}x{n}", n * n, f"{wall:.1f}", f"{r['fit_seconds']:.1f}",
                f"{r['posterior_seconds']:.1f}", f"{r['again_seconds']:.1f}", r["dimension"],
                r["newton_steps"])  # fmt: skip
    write_pages(args.page, "fit_speed_posterior", machine, lines, about)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="16,32,64,128")
    p.add_argument("--steps", type=int, default=None, help="Adam steps (default: the recommended)")
    p.add_argument("--warm-start", default="both", choices=["both", "off", "on"])
    p.add_argument("--job", type=int, help=argparse.SUPPRESS)
    p.add_argument("--warm", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--posterior",
        action="store_true",
        help='time run_method(..., posterior="auto") (section fit_speed_posterior)',
    )
    add_page_argument(p, "fit_speed", "fit_speed_posterior")
    args = p.parse_args(argv)
    if args.steps is None:
        args.steps = recommended_steps("dgpirl")
    if args.job is not None:
        run = (
            posterior_job(args.job, args.steps)
            if args.posterior
            else job(args.job, args.steps, args.warm)
        )
        print(json.dumps(run))
        return 0
    if args.posterior:
        return posterior_table(args)
    about = "object world, 16 demonstrations of length 8, DGP-IRL recommended; a fresh process each"
    machine, lines = start_table(about, [
        "| grid | S | warm start | wall s (fresh process) | fit s | steps | EVD "
        "| planner value+grad ms | planner x steps / fit |",
        "|---|---|---|---|---|---|---|---|---|",
    ])  # fmt: skip
    warms = {"both": [False, True], "off": [False], "on": [True]}[args.warm_start]
    for n in [int(v) for v in args.sizes.split(",")]:
        for warm in warms:
            wall, r = fresh_job(n, args.steps, *(["--warm"] if warm else []))
            share = r["planner_ms"] * r["steps"] / 1e3 / r["fit_seconds"]
            add_row(lines, f"{n}x{n}", n * n, "yes" if warm else "no", f"{wall:.1f}",
                    f"{r['fit_seconds']:.1f}", r["steps"], f"{r['evd']:.2f}",
                    f"{r['planner_ms']:.2f}", f"{share:.0%}")  # fmt: skip
    write_pages(args.page, "fit_speed", machine, lines, about)
    return 0


if __name__ == "__main__":
    sys.exit(main())
