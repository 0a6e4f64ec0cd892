"""Simulation-based calibration of reward credible intervals: NUTS vs the variational families.

Rewards are drawn from the DGP-IRL model's own prior on a small grid with
random features, demonstrations are simulated from them, and the posterior is
inferred by NUTS, by SVI with the paper's guide (PaperBound) and by SVI with
AutoNormal (Trace_ELBO). For every state and repetition we check whether the
true reward lies in the central 50% and 90% credible intervals; a calibrated
posterior covers it 50% and 90% of the time.

    python bench/calibration.py [--size 6] [--reps 6] [--demos 16]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import optax  # noqa: E402
from _common import header  # noqa: E402
from numpyro.infer import Predictive, Trace_ELBO  # noqa: E402
from numpyro.infer.autoguide import AutoNormal  # noqa: E402

import dgpirl_ppl as dp  # noqa: E402
from dgpirl_ppl.inference import PaperBound, PaperGuide, fit, run_nuts, sample_posterior  # noqa: E402

LEVELS = (0.5, 0.9)


def coverage(draws: np.ndarray, truth: np.ndarray) -> list[float]:
    """Fraction of states whose true reward lies in each central interval."""
    out = []
    for level in LEVELS:
        lo, hi = np.quantile(draws, [(1 - level) / 2, (1 + level) / 2], axis=0)
        out.append(float(np.mean((truth >= lo) & (truth <= hi))))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=6)
    p.add_argument("--reps", type=int, default=6)
    p.add_argument("--demos", type=int, default=16)
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--samples", type=int, default=300)
    p.add_argument("--steps", type=int, default=1500)
    args = p.parse_args(argv)
    n = args.size
    S = n * n
    model = dp.models.dgpirl
    opts = dict(layers=(2,), inducing=np.arange(0, S, max(1, S // 12)), noise=True)
    print(header("float64"))
    print(f"# {n}x{n} grid, 3 random features, determinism 0.7, {args.demos} demonstrations of length 8, "
          f"dgpirl layers=(2,), K={len(opts['inducing'])} inducing states, {args.reps} repetitions")  # fmt: skip
    results = {"NUTS": [], "PaperGuide SVI": [], "AutoNormal SVI": []}
    seconds = {k: [] for k in results}
    for rep in range(args.reps):
        rng = np.random.default_rng(rep)
        world = dp.worlds.gridworld(n, features=rng.normal(size=(S, 3)))
        X, mdp = world.features, world.mdp
        prior = Predictive(model, num_samples=1)(
            jax.random.PRNGKey(100 + rep), X, mdp, None, num_demos=args.demos, length=8, **opts
        )
        truth = np.asarray(prior["reward"][0])
        demos = dp.Demonstrations.from_array(np.asarray(prior["demos"][0]))

        t = time.perf_counter()
        nuts = run_nuts(
            model,
            X,
            mdp,
            demos,
            num_warmup=args.warmup,
            num_samples=args.samples,
            num_chains=2,
            seed=rep,
            progress=False,
            **opts,
        )
        seconds["NUTS"].append(time.perf_counter() - t)
        results["NUTS"].append(coverage(np.asarray(nuts.samples["reward"]).reshape(-1, S), truth))

        for name, guide, loss in (
            ("PaperGuide SVI", PaperGuide(model), PaperBound()),
            ("AutoNormal SVI", AutoNormal(model), Trace_ELBO(num_particles=4)),
        ):
            t = time.perf_counter()
            res = fit(
                model,
                guide,
                X,
                mdp,
                demos,
                steps=args.steps,
                optimizer=optax.adam(0.02),
                loss=loss,
                seed=rep,
                progress=False,
                **opts,
            )
            draws = sample_posterior(res, X, mdp, num_samples=400, seed=rep)["reward"]
            seconds[name].append(time.perf_counter() - t)
            results[name].append(coverage(np.asarray(draws).reshape(-1, S), truth))
        print(
            f"#   rep {rep}: "
            + ", ".join(f"{k} {np.round(v[-1], 2).tolist()}" for k, v in results.items()),
            flush=True,
        )
    print("| inference | 50% interval coverage | 90% interval coverage | seconds per fit |")
    print("|---|---|---|---|")
    for name, cov in results.items():
        c = np.asarray(cov)
        se = c.std(0, ddof=1) / np.sqrt(len(c)) if len(c) > 1 else np.zeros(2)
        print(f"| {name} | {100 * c[:, 0].mean():.1f}% ± {100 * se[0]:.1f} | {100 * c[:, 1].mean():.1f}% ± {100 * se[1]:.1f} | {np.median(seconds[name]):.1f} |")  # fmt: skip
    print(
        "# nominal: 50% and 90%; ± is the standard error over repetitions (states within a repetition are correlated)"
    )


if __name__ == "__main__":
    main()
