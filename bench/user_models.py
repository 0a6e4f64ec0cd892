"""Reward models written from the public blocks, through run_method: every scheme, scored.

Four variants a user writes from ``dgpirl_ppl.models``' blocks alone (no
``Structure``, no internal site names): a Matérn latent layer, a three-layer
stack with a kernel per layer, a learned rationality after the reward, and
MaxEnt under a horseshoe prior. Each is fitted through
``run_method(model, ...)`` with PaperGuide (where it has layers), an autoguide,
and a posterior, then scored by training EVD and transfer EVD (greedy, from
the uniform start) on an object world, and, for NUTS (``--nuts``), by the
chains' R-hat and bulk ESS on the identified quantities
(``identified_diagnostics``: the reward, the centred reward, the soft policy).

    python bench/user_models.py [--size 8] [--demos 16] [--steps 500]
        [--nuts-size 6] [--nuts-samples 1000] [--no-nuts]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import header  # noqa: E402


def variants():
    import jax.numpy as jnp
    import numpyro
    import numpyro.distributions as dist

    from dgpirl_ppl import gp
    from dgpirl_ppl.models import (
        inducing_states,
        latent_layer,
        maxent,
        observe_demonstrations,
        reward_gp,
    )

    def matern(features, mdp, demos=None):
        idx = inducing_states(features, demos)
        D = latent_layer(1, features, 2, inducing=idx, kernel=gp.ARDMatern52)
        r = reward_gp(jnp.concatenate([D, jnp.asarray(features)], 1), inducing=idx)
        observe_demonstrations(r, mdp, demos)

    def three_layers(features, mdp, demos=None):
        idx = inducing_states(features, demos)
        D = latent_layer(1, features, 3, inducing=idx, kernel=gp.ARDMatern52)
        D2 = latent_layer(2, D, 2, inducing=idx)
        D3 = latent_layer(3, D2, 2, inducing=idx, kernel=gp.ARDMatern52)
        observe_demonstrations(reward_gp(D3, inducing=idx), mdp, demos)

    def rationality(features, mdp, demos=None):
        idx = inducing_states(features, demos)
        D = latent_layer(1, features, 2, inducing=idx)
        r = reward_gp(jnp.concatenate([D, jnp.asarray(features)], 1), inducing=idx)
        beta = numpyro.sample("beta", dist.LogNormal(0.0, 1.0))
        observe_demonstrations(r, mdp, demos, rationality=beta)

    def horseshoe(features, mdp, demos=None):
        return maxent(features, mdp, demos, prior="horseshoe")

    return {"matern": matern, "three_layers": three_layers, "rationality": rationality,
            "horseshoe": horseshoe}  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--size", type=int, default=8)
    p.add_argument("--demos", type=int, default=16)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--nuts-size", type=int, default=6)
    p.add_argument("--nuts-samples", type=int, default=1000)
    p.add_argument("--nuts-warmup", type=int, default=1000)
    p.add_argument("--no-nuts", action="store_true")
    p.add_argument("--only", default=None, help="comma-separated variants")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import dgpirl_ppl as dp
    from dgpirl_ppl.experiments import run_method
    from dgpirl_ppl.inference import identified_diagnostics
    from dgpirl_ppl.models import structure_of

    print(header("float64"))
    world = dp.worlds.objectworld(size=args.size, seed=0)
    new = dp.worlds.objectworld(size=args.size, seed=1)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=args.demos, length=8)
    zero = dp.expected_value_difference(world.mdp, world.reward, np.zeros(world.num_states))
    print(f"object world {args.size}x{args.size}, {args.demos} demonstrations; zero reward "
          f"EVD {zero:.2f}")  # fmt: skip
    print(f"{'variant':14s} {'guide':11s} {'posterior':9s} {'train':>7s} {'transfer':>8s} "
          f"{'90% width':>9s} {'fit s':>6s} {'post s':>6s}")  # fmt: skip
    chosen = variants()
    if args.only:
        chosen = {k: chosen[k] for k in args.only.split(",")}
    for name, model in chosen.items():
        deep = structure_of(model, world.features, world.mdp, demos).deep_gp
        schemes = [("paper", None), ("paper", "auto")] if deep else []
        schemes += [("autonormal", None), ("autodelta", "auto")]
        for guide, posterior in schemes:
            rm = run_method(model, world.features, world.mdp, demos, guide=guide,
                            steps=args.steps, posterior=posterior)  # fmt: skip
            train = dp.expected_value_difference(world.mdp, world.reward, rm.reward)
            transfer = dp.expected_value_difference(new.mdp, new.reward, rm.predict(new.features))
            width = "-"
            if posterior is not None or guide == "autonormal":
                draws = rm.sample(500, seed=1)
                lo, hi = np.percentile(draws - draws.mean(1, keepdims=True), [5, 95], axis=0)
                width = f"{np.mean(hi - lo):.2f}"
            print(f"{name:14s} {guide:11s} {str(posterior):9s} {train:7.2f} {transfer:8.2f} "
                  f"{width:>9s} {rm.seconds:6.1f} {rm.posterior_seconds:6.1f}", flush=True)  # fmt: skip
    if args.no_nuts:
        return 0
    small = dp.worlds.objectworld(size=args.nuts_size, seed=0)
    small_demos = small.sample_demonstrations(jax.random.PRNGKey(0), num=args.demos, length=8)
    for name in ("matern",) if not args.only else [k for k in chosen if k != "horseshoe"]:
        t0 = time.perf_counter()
        rm = run_method(chosen[name], small.features, small.mdp, small_demos, steps=args.steps,
                        posterior="nuts",
                        posterior_options=dict(num_warmup=args.nuts_warmup,
                                               num_samples=args.nuts_samples))  # fmt: skip
        diag = identified_diagnostics(rm.posterior, small.mdp)
        div = int(np.sum(rm.posterior.extra_fields["diverging"]))
        steps = float(np.mean(rm.posterior.extra_fields["num_steps"]))
        print(f"\nNUTS on {name}, object world {args.nuts_size}x{args.nuts_size} "
              f"({rm.posterior.num_chains} chains x {rm.posterior.num_samples} draws, "
              f"{time.perf_counter() - t0:.0f} s, {div} divergences, {steps:.0f} leapfrog "
              "steps per draw):")  # fmt: skip
        print(diag.to_string(float_format=lambda v: f"{v:.3f}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
