"""Speed of one MaxEnt-IRL log-likelihood value-and-gradient on grid worlds.

Compares the library's implicit-gradient soft value iteration (Anderson-
accelerated fixed point, ``lax.custom_root``) against a naive version that
unrolls a fixed 200-step ``lax.scan`` and differentiates through it.

    python bench/planning.py [--sizes 32,64,128,256] [--dtype both|float32|float64]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
jax.config.update("jax_enable_x64", True)  # float64 rows need it; float32 rows use float32 inputs

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import header, median_ms  # noqa: E402

import dgpirl_ppl as dp  # noqa: E402
from dgpirl_ppl.mdp import planning  # noqa: E402
from dgpirl_ppl.worlds.grid import grid_transitions  # noqa: E402

TOL = {"float64": 1e-6, "float32": 1e-5}


def naive_log_likelihood(mdp, reward, states, actions, steps=200):
    """Soft VI unrolled for a fixed number of steps; reverse mode stores every step.

    It uses the library's own Bellman backup, so the ratio measures implicit
    differentiation + acceleration against unrolling, not a different kernel.
    """
    r_sa = planning.state_action_reward(mdp, reward)

    def body(v, _):
        return jax.nn.logsumexp(planning._backup(mdp, r_sa, v), axis=-1), None

    v, _ = jax.lax.scan(body, jnp.zeros(mdp.num_states, reward.dtype), None, length=steps)
    q = planning._backup(mdp, r_sa, v)
    log_pi = jax.nn.log_softmax(q, axis=-1)
    return jnp.sum(log_pi[states, actions])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="32,64,128,256")
    p.add_argument("--dtype", default="both", choices=["both", "float32", "float64"])
    p.add_argument("--demos", type=int, default=64)
    args = p.parse_args(argv)
    dtypes = ["float64", "float32"] if args.dtype == "both" else [args.dtype]
    print(header("/".join(dtypes)))
    print(
        f"# {args.demos} demonstrations of length 8; determinism 0.7, discount 0.9, 5 actions x 5 successors"
    )
    cols = (
        "grid",
        "S",
        "dtype",
        "tol",
        "iters",
        "ours ms",
        "naive ms",
        "naive/ours",
        "ours ns/(S*A*K)",
    )
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for n in [int(s) for s in args.sizes.split(",")]:
        succ, probs = grid_transitions(n, 0.7)
        mdp = dp.TabularMDP(succ, probs, 0.9)
        rng = np.random.default_rng(0)
        r_true = rng.normal(size=n * n)
        policy = dp.soft_value_iteration(mdp, r_true).policy
        demos = dp.sample_demonstrations(
            jax.random.PRNGKey(0), mdp, policy, num=args.demos, length=8
        )
        for dtype in dtypes:
            print(row(n, mdp, demos, dtype, rng), flush=True)


def row(n, mdp, demos, dtype, rng):
    dt = jnp.dtype(dtype)
    m = jax.tree_util.tree_map(
        lambda x: x.astype(dt) if jnp.issubdtype(x.dtype, jnp.floating) else x, mdp
    )
    reward = jnp.asarray(rng.normal(size=n * n), dt)
    tol = TOL[dtype]

    def ours_ll(r):
        return dp.maxent_log_likelihood(m, r, demos, tol=tol)

    def naive_ll(r):
        return naive_log_likelihood(m, r, demos.states, demos.actions)

    ours = jax.jit(jax.value_and_grad(ours_ll))
    naive = jax.jit(jax.value_and_grad(naive_ll))
    (l1, g1), (l2, g2) = ours(reward), naive(reward)
    assert np.allclose(l1, l2, rtol=1e-3) and np.allclose(g1, g2, atol=1e-2), (
        "ours and naive disagree"
    )
    iters = int(dp.soft_value_iteration(m, reward, tol=tol).iterations)
    t_ours = median_ms(ours, reward)
    t_naive = median_ms(naive, reward)
    sak = mdp.num_states * mdp.num_actions * mdp.num_successors
    return (
        f"| {n}x{n} | {n * n} | {dtype} | {tol:g} | {iters} | {t_ours:.2f} | {t_naive:.2f} | "
        f"{t_naive / t_ours:.1f}x | {1e6 * t_ours / sak:.1f} |"
    )


if __name__ == "__main__":
    main()
