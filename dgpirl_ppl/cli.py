"""The ``dgpirl-ppl`` command line."""

from __future__ import annotations

import argparse
import sys
import time

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    from . import mdp as mdp_lib
    from .likelihood import maxent_log_likelihood
    from .worlds.grid import grid_transitions

    t0 = time.perf_counter()
    n = args.size
    succ, probs = grid_transitions(n, determinism=0.7)
    mdp = mdp_lib.TabularMDP(succ, probs, discount=0.9)
    rng = np.random.default_rng(args.seed)
    features = rng.normal(size=(n * n, 4))
    w_true = np.array([2.0, -1.0, 0.0, 0.5])
    r_true = features @ w_true
    policy = mdp_lib.soft_value_iteration(mdp, r_true).policy
    demos = mdp_lib.sample_demonstrations(
        jax.random.PRNGKey(args.seed), mdp, policy, num=args.demos, length=8
    )
    X = jnp.asarray(features, jnp.float32)

    def loss(w):
        return -maxent_log_likelihood(mdp, X @ w, demos) + 0.5 * jnp.sum(w**2)

    opt = optax.adam(0.1)
    w = jnp.zeros(4, jnp.float32)
    state = opt.init(w)
    step = jax.jit(lambda w, s: _adam_step(opt, loss, w, s))
    for _ in range(args.steps):
        w, state = step(w, state)
    evd = float(mdp_lib.expected_value_difference(mdp, r_true, np.asarray(X @ w, np.float64)))
    evd0 = float(mdp_lib.expected_value_difference(mdp, r_true, np.zeros(n * n)))
    print(f"MaxEnt IRL on a {n}x{n} grid, {args.demos} demonstrations of length 8")
    print(f"  true weights    {np.round(w_true, 3)}")
    print(f"  learned weights {np.round(np.asarray(w), 3)}")
    print(f"  EVD learned {evd:.3f}   (zero reward: {evd0:.3f})")
    print(f"  {time.perf_counter() - t0:.1f} s")
    return 0


def _adam_step(opt, loss, w, state):
    import jax
    import optax

    g = jax.grad(loss)(w)
    updates, state = opt.update(g, state, w)
    return optax.apply_updates(w, updates), state


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dgpirl-ppl",
        description="Deep Gaussian Process IRL (Jin et al., UAI 2017) as a NumPyro extension.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="run the main job on a built-in default world")
    d.add_argument("--size", type=int, default=16, help="grid side (default 16)")
    d.add_argument("--demos", type=int, default=32, help="number of demonstrations")
    d.add_argument("--steps", type=int, default=200, help="optimiser steps")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
