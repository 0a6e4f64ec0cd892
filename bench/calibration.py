"""Simulation-based calibration of reward posteriors: NUTS, posterior="auto" and the variational families.

Each repetition draws a reward from the prior of the DGP-IRL model that
``run_method("dgpirl")`` fits (its recommended settings: ``layers=(2,)``,
input-connected; here every state inducing) on a 5x5 grid with 3 random
features, simulates 16 demonstrations of length 8 from it, and infers the
posterior with

* ``run_method(..., posterior="nuts")`` (NUTS on the fitted model, 4 chains),
* ``oracle`` (opt-in, ``--methods``): the same NUTS on the model at the
  parameters the truth was drawn with (its inducing inputs and kernels, not
  the fit's: a fit of one step of size 0) -- the exact posterior, calibrated
  by construction (simulation-based calibration), so it separates what the
  fit's empirical-Bayes parameters do to NUTS from what the sampler does;
* ``run_method(..., posterior="auto")`` (the Laplace posterior at the fit,
  linearised predictive),
* ``auto_mean`` and ``auto_sample`` (opt-in): the same Laplace posterior with
  ``predictive="mean"`` (each draw of the Gaussian sites run through the model,
  the per-state latents at their conditional means, instead of the reward
  linearised at the mode) and ``"sample"`` (those latents drawn from
  p(B | V, X) and p(D | B)),
* SVI with PaperGuide + PaperBound (the paper's family: q(f) a point mass),
* SVI with AutoNormal and with AutoLowRankMultivariateNormal (Trace_ELBO).

``prior`` (draws from the fitted model's prior) is the yardstick of the
intervals' width: a posterior should be narrower.

It reports, per method, the share of states whose true reward lies in the
central 50% and 90% intervals (± the standard error over repetitions), the
mean width of the 90% intervals, for
the reward and for the centred reward (r - mean_s r: a soft policy does not
see a constant, so only the prior informs it), seconds per fit (posterior
included), and the measures of the Bayesian-IRL literature:

* ``heldout``: log-probability of 16 held-out demonstrations under the
  posterior predictive (log mean_i p(demos | r_i)) minus that under the
  point estimate (``rm.reward``; the oracle's posterior mean); positive = the
  posterior predicts better;
* ``ks``: per-state two-sample Kolmogorov-Smirnov distance of the centred
  reward's draws to NUTS's, averaged over states (NUTS: 0 by definition);
* ``var95``: the share of repetitions in which the posterior's 95%
  value-at-risk of the EVD of the plug-in policy (greedy on the point
  estimate) bounds its true EVD (Brown and Niekum's high-confidence policy
  evaluation; about 95% when calibrated);
* NUTS's seconds per effective sample (smallest bulk ESS of the centred
  reward, warm-up included).

    python bench/calibration.py [--reps 20] [--nuts-reps 20] [--methods nuts,auto,...]
        [--structure ic|noic|deep] [--fit-structure ic|noic|deep] [--steps 500]
        [--out calibration.jsonl]

``--structure`` is the DGP-IRL the truth is drawn from (:data:`STRUCTURES`:
``ic`` the recommended, input-connected ``layers=(2,)``; ``noic`` the same
without the input connection; ``deep`` two latent layers ``(2, 2)``,
input-connected), and the one fitted unless ``--fit-structure`` names another
(a misspecified fit: the truth from one structure, the posterior of another).

Rows stream to ``--out`` (one JSON line per repetition and method) and a
rerun skips the rows already there.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
jax.config.update("jax_enable_x64", True)

import arviz as az  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
from _common import add_page_argument, header, write_pages  # noqa: E402
from numpyro.infer import Predictive, Trace_ELBO  # noqa: E402
from numpyro.infer.autoguide import AutoLowRankMultivariateNormal, AutoNormal  # noqa: E402
from scipy.special import logsumexp  # noqa: E402
from scipy.stats import ks_2samp  # noqa: E402

import dgpirl_ppl as dp  # noqa: E402
from dgpirl_ppl.experiments import run_method  # noqa: E402
from dgpirl_ppl.inference import sample_posterior  # noqa: E402

LEVELS = (0.5, 0.9)
N, S, DEMOS, LENGTH, DRAWS = 5, 25, 16, 8, 400
#: The DGP-IRL structures the truth is drawn from and fitted with (every state inducing).
STRUCTURES = {
    "ic": dict(layers=(2,), input_connected=True),
    "noic": dict(layers=(2,), input_connected=False),
    "deep": dict(layers=(2, 2), input_connected=True),
}
MODEL = dict(STRUCTURES["ic"], inducing=np.arange(S))  # the truth's (main sets it)
FIT = dict(MODEL)  # the fitted model's
FIT_STEPS: dict = {}  # run_method's steps for the point fits (--steps; default its own, 500)
METHODS = ("nuts", "auto", "paper", "autonormal", "lowrank", "prior")
EXTRA = ("oracle", "auto_mean", "auto_sample")  # opt-in: run with --methods
NUTS_LIKE = ("nuts", "oracle")  # run on the first --nuts-reps repetitions only
SVI = dict(steps=1500, optimizer=optax.adam(0.02), loss=Trace_ELBO(num_particles=4))


def coverage(draws: np.ndarray, truth: np.ndarray) -> list[float]:
    """Share of states whose truth lies in each central interval of the draws."""
    out = []
    for level in LEVELS:
        lo, hi = np.quantile(draws, [(1 - level) / 2, (1 + level) / 2], axis=0)
        out.append(float(np.mean((truth >= lo) & (truth <= hi))))
    return out


def centred(r: np.ndarray) -> np.ndarray:
    return r - r.mean(-1, keepdims=True)


def min_ess(reward_samples) -> float:
    """The smallest bulk ESS over states of the centred reward's draws (chain, draw, S)."""
    ess = az.ess(az.convert_to_dataset(centred(np.asarray(reward_samples))), method="bulk")
    return float(np.min(ess.to_array().values))


def problem(rep: int):
    """World, true reward, training and held-out demonstrations of one repetition."""
    rng = np.random.default_rng(rep)
    world = dp.worlds.gridworld(N, features=rng.normal(size=(S, 3)))
    X, mdp = world.features, world.mdp
    draw = Predictive(dp.models.dgpirl, num_samples=1)(
        jax.random.PRNGKey(100 + rep), X, mdp, None, num_demos=DEMOS, length=LENGTH, **MODEL
    )
    truth = np.asarray(draw["reward"][0])
    demos = dp.Demonstrations.from_array(np.asarray(draw["demos"][0]))
    policy = dp.soft_value_iteration(mdp, truth).policy
    heldout = dp.sample_demonstrations(jax.random.PRNGKey(200 + rep), mdp, policy, DEMOS, LENGTH)
    return X, mdp, truth, demos, heldout


def infer(method: str, X, mdp, demos, rep: int, nuts_opts: dict):
    """(draws (DRAWS, S), point reward (S,), seconds, extra dict) of one method."""
    t0 = time.perf_counter()
    if method == "prior":  # the fitted model's prior: what the intervals should narrow
        draws = Predictive(dp.models.dgpirl, num_samples=DRAWS)(
            jax.random.PRNGKey(300 + rep), X, None, None, **FIT
        )["reward"]
        draws = np.asarray(draws)
        return draws, draws.mean(0), time.perf_counter() - t0, {}
    auto = method.startswith("auto")
    if auto or method in NUTS_LIKE:
        opts = {"predictive": method[5:] or "linear"} if auto else nuts_opts
        # The oracle: a fit that does not move (one step of size 0) keeps the
        # model's initial parameters, those the truth was drawn with.
        hold = dict(steps=1, optimizer=optax.sgd(0.0)) if method == "oracle" else FIT_STEPS
        model = MODEL if method == "oracle" else FIT  # the oracle: the truth's own model
        rm = run_method("dgpirl", X, mdp, demos, seed=rep, posterior="auto" if auto else "nuts",
                        posterior_options=opts, **hold, **model)  # fmt: skip
        draws = rm.sample(DRAWS, seed=rep)
        extra = {} if auto else {"min_ess": min_ess(rm.posterior.samples["reward"])}
        point = draws.mean(0) if method == "oracle" else rm.reward  # the oracle's fit: no estimate
        return draws, point, time.perf_counter() - t0, extra
    guide = {"paper": "paper", "autonormal": AutoNormal, "lowrank": AutoLowRankMultivariateNormal}[method]  # fmt: skip
    opts = dict(FIT_STEPS) if method == "paper" else dict(SVI)
    rm = run_method("dgpirl", X, mdp, demos, seed=rep, guide=guide, **opts, **FIT)
    draws = sample_posterior(rm.fit, X, mdp, num_samples=DRAWS, seed=rep)["reward"]
    return np.asarray(draws), rm.reward, time.perf_counter() - t0, {}


_loglik = jax.jit(jax.vmap(dp.maxent_log_likelihood, in_axes=(None, 0, None)))
_evd = jax.jit(jax.vmap(dp.expected_value_difference, in_axes=(None, 0, None)))


def measures(draws, point, truth, mdp, heldout) -> dict:
    """Coverage, held-out log-probability gain and the EVD value-at-risk test."""
    ll = np.asarray(_loglik(mdp, draws, heldout))
    ll_point = float(dp.maxent_log_likelihood(mdp, point, heldout))
    evd_draws = np.asarray(_evd(mdp, draws, point))  # EVD of the plug-in policy under each draw
    true_evd = float(dp.expected_value_difference(mdp, truth, point))
    lo, hi = np.quantile(draws, [0.05, 0.95], axis=0)
    return dict(
        width90=float(np.mean(hi - lo)),
        cover=coverage(draws, truth),
        cover_centred=coverage(centred(draws), centred(truth)),
        heldout=float(logsumexp(ll) - np.log(len(ll)) - ll_point),
        var95=bool(true_evd <= np.quantile(evd_draws, 0.95)),
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=20)
    p.add_argument(
        "--nuts-reps", type=int, default=20, help="NUTS (and oracle) on the first this many"
    )
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--chains", type=int, default=4)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--samples", type=int, default=500)
    p.add_argument("--structure", choices=sorted(STRUCTURES), default="ic")
    p.add_argument("--fit-structure", choices=sorted(STRUCTURES), default=None)
    p.add_argument("--steps", type=int, default=None, help="steps of the point fits (500)")
    p.add_argument("--out", default="calibration.jsonl")
    add_page_argument(p, "calibration_STRUCTURE[_fit_FIT_STRUCTURE]")
    args = p.parse_args(argv)
    MODEL.update(STRUCTURES[args.structure])
    FIT.clear()
    FIT.update(MODEL, **STRUCTURES[args.fit_structure or args.structure])
    FIT_STEPS.clear()
    FIT_STEPS.update({} if args.steps is None else {"steps": args.steps})
    methods = [m for m in args.methods.split(",") if m]
    known = METHODS + EXTRA
    unknown = sorted(set(methods) - set(known))
    if unknown:
        p.error(f"--methods: unknown {unknown}; choose from {known}")
    methods.sort(key=known.index)  # NUTS first: its draws are the KS reference
    nuts_opts = dict(num_warmup=args.warmup, num_samples=args.samples, num_chains=args.chains)
    out = Path(args.out)
    rows = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else []
    done = {(r["rep"], r["method"]) for r in rows}
    machine = header("float64")
    print(machine)

    def describe(m):
        return f"dgpirl {m['layers']}{'' if m['input_connected'] else ' not'} input-connected"

    fitted = "" if FIT == MODEL else f", fitted with {describe(FIT)} (misspecified)"
    about = (f"{N}x{N} grid, 3 random features, {DEMOS} demonstrations of length {LENGTH}, truth "
             f"from {describe(MODEL)}{fitted}, every state inducing")  # fmt: skip
    if set(methods) & set(NUTS_LIKE):
        about += f"; NUTS {args.chains} chains x {args.warmup}+{args.samples}"
    print(f"# {about}")
    for rep in range(args.reps):
        X, mdp, truth, demos, heldout = problem(rep)
        nuts_path = out.with_name(f"{out.stem}_nuts{rep}.npy")  # NUTS's draws: the KS reference
        for method in methods:
            if (rep, method) in done or (method in NUTS_LIKE and rep >= args.nuts_reps):
                continue
            draws, point, seconds, extra = infer(method, X, mdp, demos, rep, nuts_opts)
            if method == "nuts":
                np.save(nuts_path, draws)
            row = dict(rep=rep, method=method, seconds=seconds, **extra)
            row.update(measures(draws, point, truth, mdp, heldout))
            if nuts_path.exists():
                ref = centred(np.load(nuts_path))
                row["ks"] = float(
                    np.mean([ks_2samp(centred(draws)[:, s], ref[:, s]).statistic for s in range(S)])
                )
            with out.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            rows.append(row)
            print(f"#   rep {rep} {method}: cover {np.round(row['cover'], 2).tolist()} centred "
                  f"{np.round(row['cover_centred'], 2).tolist()} ({seconds:.1f} s)", flush=True)  # fmt: skip
    print(table(rows, methods))
    section = f"calibration_{args.structure}" + (
        f"_fit_{args.fit_structure}" if args.fit_structure not in (None, args.structure) else ""
    )
    write_pages(args.page, section, machine, table(rows, methods).splitlines(), about)


def table(rows: list[dict], methods) -> str:
    def mean_se(values):
        v = np.asarray(values, float)
        se = v.std(0, ddof=1) / np.sqrt(len(v)) if len(v) > 1 else np.zeros(v.shape[1:])
        return v.mean(0), se

    lines = [
        "| inference | reps | 50% | 90% | 50% centred | 90% centred | 90% width | s per fit | heldout | KS to NUTS | VaR95 bounds |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        rs = [r for r in rows if r["method"] == m]
        if not rs:
            continue
        c, cs = mean_se([r["cover"] for r in rs])
        k, ks = mean_se([r["cover_centred"] for r in rs])
        ks_vals = [r["ks"] for r in rs if "ks" in r]
        kstext = f"{np.mean(ks_vals):.2f}" if ks_vals else "-"
        lines.append(
            f"| {m} | {len(rs)} | {100 * c[0]:.0f}% ± {100 * cs[0]:.0f} | {100 * c[1]:.0f}% ± {100 * cs[1]:.0f} "
            f"| {100 * k[0]:.0f}% ± {100 * ks[0]:.0f} | {100 * k[1]:.0f}% ± {100 * ks[1]:.0f} "
            f"| {np.mean([r.get('width90', np.nan) for r in rs]):.2f} "
            f"| {np.median([r['seconds'] for r in rs]):.1f} | {np.mean([r['heldout'] for r in rs]):+.2f} "
            f"| {kstext} | {100 * np.mean([r['var95'] for r in rs]):.0f}% |"
        )
    for m in NUTS_LIKE:
        nuts = [r for r in rows if r["method"] == m and "min_ess" in r]
        if nuts:
            spe = np.median([r["seconds"] / r["min_ess"] for r in nuts])
            lines.append(
                f"\n{m}: median smallest bulk ESS of the centred reward "
                f"{np.median([r['min_ess'] for r in nuts]):.0f}, {spe:.2f} s per effective sample "
                "(warm-up included)"
            )
    lines.append("nominal: 50% and 90%; ± one standard error over repetitions")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
