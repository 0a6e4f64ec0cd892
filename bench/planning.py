"""Speed of one MaxEnt-IRL log-likelihood value-and-gradient on grid worlds.

Compares the library's implicit-gradient soft value iteration (Anderson-
accelerated fixed point, its derivative one hand-written linear solve) against

* a naive version that unrolls a fixed 200-step ``lax.scan`` and
  differentiates through it, and
* a dense-matrix numpy MCE IRL step in the style of ``imitation``'s
  ``mce_irl``: soft value iteration with an (S, A, S) transition array to
  the same tolerance, then the gradient from the discounted occupancy of the
  soft policy, iterated to the same tolerance (grids up to ``--dense-max``
  states; the array takes 40 S^2 bytes in float64), and
* the same solve with the MDP's predecessor index dropped, so that the
  derivative's transposed map scatters (``segment_sum``) instead of
  gathering: the same bits, timed alternately with ours ("scatter ms"), and
* where the ``imitation`` package is installed (``pip install imitation``,
  which brings PyTorch), imitation's own MCE IRL planning step,
  ``imitation.algorithms.mce_irl.mce_occupancy_measures`` (its soft Bellman
  recursion ``mce_partition_fh`` and the occupancy it gives the gradient,
  ``MCEIRL._train_step``), on the same (S, A, S) array. It is finite-horizon:
  its horizon is the number of plain iterations the dense step's soft value
  iteration took to the tolerance, so that both do the same count of
  Bellman backups (``--imitation off`` skips it).

    python bench/planning.py [--sizes 32,64,128,256] [--dtype both|float32|float64]
        [--dense-max 4096] [--imitation auto|off]
"""

from __future__ import annotations

import argparse
import sys
import types
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
jax.config.update("jax_enable_x64", True)  # float64 rows need it; float32 rows use float32 inputs

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import add_page_argument, alternating_ms, header, median_ms, write_pages  # noqa: E402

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


def dense_mce_step(T, gamma, reward, states, actions, tol):
    """Log-likelihood sum_t log pi(a_t | s_t) and its gradient in r, by dense numpy.

    T: (S, A, S) transition probabilities. The gradient is
    ``counts + (I - gamma P_pi)^-T c`` with ``c = sum_t (gamma T[s_t, a_t] - e_{s_t})``
    (``P_pi`` the soft policy's state transitions), the adjoint solved by the
    same fixed-point iteration as the value.
    """
    S = T.shape[0]
    v = np.zeros(S)
    iterations = 0
    while True:  # soft value iteration
        q = reward[:, None] + gamma * (T @ v)
        m = q.max(1, keepdims=True)
        new = (m + np.log(np.exp(q - m).sum(1, keepdims=True)))[:, 0]
        done = np.max(np.abs(new - v)) < tol
        v = new
        iterations += 1
        if done:
            break
    q = reward[:, None] + gamma * (T @ v)
    log_pi = q - v[:, None]
    value = float(log_pi[states, actions].sum())
    P_pi = np.einsum("sa,sat->st", np.exp(log_pi), T)
    c = gamma * T[states, actions].sum(0) - np.bincount(states, minlength=S)
    x = c.copy()
    while True:  # the adjoint: x = c + gamma P_pi^T x
        new = c + gamma * (P_pi.T @ x)
        done = np.max(np.abs(new - x)) < tol * max(1.0, np.max(np.abs(new)))
        x = new
        if done:
            break
    return value, np.bincount(states, minlength=S) + x, iterations


def imitation_step(T, gamma, reward, horizon):
    """imitation's own MCE IRL planning step (``mce_occupancy_measures``, which
    runs ``mce_partition_fh``) on the dense array ``T``, or None when imitation is
    not installed. Its functions read only these attributes of the environment."""
    try:
        from imitation.algorithms.mce_irl import mce_occupancy_measures
    except ImportError:
        return None
    S, A = T.shape[:2]
    env = types.SimpleNamespace(horizon=horizon, state_dim=S, action_dim=A, transition_matrix=T,
                                reward_matrix=reward, initial_state_dist=np.full(S, 1.0 / S))  # fmt: skip
    return lambda: mce_occupancy_measures(env, reward=reward, discount=gamma)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="32,64,128,256")
    p.add_argument("--dtype", default="both", choices=["both", "float32", "float64"])
    p.add_argument("--demos", type=int, default=64)
    p.add_argument("--dense-max", type=int, default=4096, help="largest S for dense numpy")
    p.add_argument("--imitation", default="auto", choices=["auto", "off"],
                   help="time imitation's mce_occupancy_measures where it is installed")  # fmt: skip
    add_page_argument(p, "planning")
    args = p.parse_args(argv)
    dtypes = ["float64", "float32"] if args.dtype == "both" else [args.dtype]
    machine = header("/".join(dtypes))
    print(machine)
    about = (
        f"{args.demos} demonstrations of length 8; determinism 0.7, discount 0.9, "
        "5 actions x 5 successors; milliseconds of one value and gradient, medians"
    )
    print(f"# {about}")
    cols = (
        "grid",
        "S",
        "dtype",
        "tol",
        "iters",
        "ours ms",
        "scatter ms",
        "naive ms",
        "naive/ours",
        "dense numpy ms",
        "dense/ours",
        "imitation ms",
        "imitation/ours",
        "ours ns/(S*A*K)",
    )
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    print("\n".join(lines))
    rows = []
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
            rows.append(row(n, mdp, demos, dtype, rng, args.dense_max, args.imitation == "auto"))
            print(f"# {n}x{n} {dtype} timed", file=sys.stderr, flush=True)
    # imitation's steps last: importing it (PyTorch) and its multi-threaded numpy
    # products slowed the planner timed after them in one process (53 against 28 ms
    # at 128x128).
    for cells in rows:
        step, t_ours = cells.pop("step"), cells.pop("t_ours")
        if step is not None:
            t_im = median_ms(step, repeats=3)
            cells["imitation"] = f"{t_im:.1f} | {t_im / t_ours:.0f}x"
        lines.append("| " + " | ".join(cells.values()) + " |")
        print(lines[-1], flush=True)
    write_pages(args.page, "planning", machine, lines, about)


def row(n, mdp, demos, dtype, rng, dense_max, imitation) -> dict:
    """One row's cells (imitation's step still to time: a callable or None)."""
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

    scattering = m.without_predecessors()

    def scatter_ll(r):
        return dp.maxent_log_likelihood(scattering, r, demos, tol=tol)

    ours = jax.jit(jax.value_and_grad(ours_ll))
    scatter = jax.jit(jax.value_and_grad(scatter_ll))
    naive = jax.jit(jax.value_and_grad(naive_ll))
    (l1, g1), (l2, g2) = ours(reward), naive(reward)
    assert np.allclose(l1, l2, rtol=1e-3) and np.allclose(g1, g2, atol=1e-2), (
        "ours and naive disagree"
    )
    l0, g0 = scatter(reward)
    assert float(l0) == float(l1) and bool(jnp.all(g0 == g1)), "gather and scatter differ"
    iters = int(dp.soft_value_iteration(m, reward, tol=tol).iterations)
    t_ours, t_scatter = alternating_ms([ours, scatter], reward)
    t_naive = median_ms(naive, reward)
    dense, step = "— | —", None
    if dtype == "float64" and mdp.num_states <= dense_max:
        T = np.zeros((mdp.num_states, mdp.num_actions, mdp.num_states))
        np.add.at(
            T,
            (np.arange(mdp.num_states)[:, None, None], np.arange(mdp.num_actions)[None, :, None],
             np.asarray(mdp.successors)),
            np.asarray(mdp.probs),
        )  # fmt: skip
        s, a = np.asarray(demos.states).ravel(), np.asarray(demos.actions).ravel()
        r = np.asarray(reward, np.float64)
        l3, g3, plain = dense_mce_step(T, mdp.discount, r, s, a, tol)
        # Each solve's error is at most tol / (1 - discount) = 10 tol relative to its
        # size: the two gradients may differ by twice that.
        scale = 20 * tol * max(1.0, float(np.max(np.abs(g3))))
        assert np.isclose(l1, l3, rtol=1e-6) and np.allclose(g1, g3, atol=scale), (
            "ours and dense numpy disagree"
        )
        t_dense = median_ms(lambda: dense_mce_step(T, mdp.discount, r, s, a, tol), repeats=3)
        dense = f"{t_dense:.1f} | {t_dense / t_ours:.0f}x"
        step = imitation_step(T, mdp.discount, r, plain) if imitation else None
    sak = mdp.num_states * mdp.num_actions * mdp.num_successors
    return {
        "head": f"{n}x{n} | {n * n} | {dtype} | {tol:g} | {iters} | {t_ours:.2f} | "
        f"{t_scatter:.2f} | {t_naive:.2f} | {t_naive / t_ours:.1f}x | {dense}",
        "imitation": "— | —",
        "tail": f"{1e6 * t_ours / sak:.1f}",
        "step": step,
        "t_ours": t_ours,
    }


if __name__ == "__main__":
    main()
