"""A fit's compiled steps report their planner's convergence through their
outputs (no host callback), so JAX's persistent compilation cache keeps them:
the warnings are those a user saw before, and a second process compiles nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import warnings

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
import optax
import pytest
from numpyro.infer import SVI, Trace_ELBO
from numpyro.infer.autoguide import AutoDelta

import dgpirl_ppl as dp
from dgpirl_ppl.inference import fit, fit_batch
from dgpirl_ppl.inference.engine._steps import _chunk_inputs, _make_chunk_fn, _restart_keys
from dgpirl_ppl.inference.engine.optimizers import _adapter
from dgpirl_ppl.inference.engine.restarts import _initial_carry, _start
from dgpirl_ppl.likelihood import maxent_log_likelihood

UNCONVERGED = "soft_value_iteration did not converge: stopped after 3 iterations"


def capped(features, mdp, demos, max_iter=None):
    """MaxEnt IRL whose planner stops after ``max_iter`` iterations."""
    w = numpyro.sample("w", dist.Normal(0.0, 1.0).expand([features.shape[1]]).to_event(1))
    numpyro.factor("demos", maxent_log_likelihood(mdp, features @ w, demos, max_iter=max_iter))


@pytest.fixture(scope="module")
def world():
    return dp.worlds.objectworld(size=5, seed=0)


@pytest.fixture(scope="module")
def demos(world):
    return world.sample_demonstrations(jax.random.PRNGKey(0), num=3, length=4)


def _fit_warnings(run):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = run()
    return out, [w for w in caught if issubclass(w.category, dp.ConvergenceWarning)]


def test_a_fit_warns_for_each_unconverged_step_without_a_callback(world, demos):
    args, kwargs = (world.features, world.mdp, demos), {"max_iter": 3}
    guide = AutoDelta(capped)
    # The steps' program holds no host callback (the same solve in a user's jit does).
    opt, loss = _adapter(optax.adam(0.05)), Trace_ELBO()
    svi = SVI(capped, guide, numpyro.optim.SGD(1.0), loss)
    init_key, run_key = _restart_keys(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", dp.ConvergenceWarning)  # the eager initialisation
        start, frozen = _start(svi, init_key, args, None, kwargs)
    carry = _initial_carry(opt, start, frozen)
    chunk = _make_chunk_fn(opt, loss, capped, guide, args, kwargs, svi.constrain_fn)
    assert "callback" not in chunk.lower(carry, run_key, _chunk_inputs(0, 2, 2)).as_text()
    planner = jax.jit(lambda r: dp.soft_value_iteration(world.mdp, r, max_iter=3).v)
    assert "callback" in planner.lower(jnp.zeros(world.mdp.num_states)).as_text()

    # 3 steps in chunks of 2 and the final evaluation: one warning each, on the
    # host after its chunk, at the caller's line, with the step's own numbers
    res, caught = _fit_warnings(
        lambda: fit(capped, guide, *args, steps=3, chunk_size=2, progress=False, **kwargs)
    )
    line = [w for w in caught if w.filename == __file__]
    assert len(line) == 4 and all(str(w.message).startswith(UNCONVERGED) for w in line)
    w = res.params["w_auto_loc"]
    with warnings.catch_warnings(record=True) as last:
        warnings.simplefilter("always")
        at_end = dp.soft_value_iteration(world.mdp, world.features @ w, max_iter=3)
    assert f"max|dV| = {float(at_end.residual):.3g};" in str(line[-1].message)
    assert last  # the same solve, eagerly, warns too

    # converged: nothing
    _, caught = _fit_warnings(lambda: fit(capped, guide, *args, steps=3, progress=False))
    assert caught == []


def test_a_batch_warns_once_a_step_with_its_worst_element(world, demos):
    other = world.sample_demonstrations(jax.random.PRNGKey(1), num=3, length=4)
    problems = [(world.features, world.mdp, demos), (world.features, world.mdp, other)]
    guide = AutoDelta(capped)
    results, caught = _fit_warnings(
        lambda: fit_batch(
            capped, guide, problems, seeds=[0, 1], steps=2, progress=False, max_iter=3
        )  # fmt: skip
    )
    steps = [w for w in caught if "dgpirl_ppl/inference/" in w.filename.replace(os.sep, "/")
             or w.filename == __file__]  # fmt: skip
    assert len(steps) == 3  # 2 steps and the final evaluation, one warning for both elements
    assert all(str(w.message).startswith(UNCONVERGED) for w in steps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", dp.ConvergenceWarning)
        worst = max(
            float(
                dp.soft_value_iteration(
                    world.mdp, world.features @ r.params["w_auto_loc"], max_iter=3
                ).residual
            )  # fmt: skip
            for r in results
        )
    assert f"max|dV| = {worst:.3g};" in str(steps[-1].message)


def test_a_line_search_fit_still_warns(world, demos):
    # L-BFGS evaluates the loss inside its line search's loop: those solves call back
    args = (world.features, world.mdp, demos)
    _, caught = _fit_warnings(
        lambda: fit(
            capped,
            AutoDelta(capped),
            *args,
            steps=2,
            optimizer=optax.lbfgs(),
            progress=False,
            max_iter=3,
        )  # fmt: skip
    )
    jax.effects_barrier()
    assert any(str(w.message).startswith(UNCONVERGED) for w in caught)


# -- the persistent compilation cache --------------------------------------------
CHILD = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    events = {}
    def count(name, **_):
        events[name] = events.get(name, 0) + 1
    jax.monitoring.register_event_listener(count)

    import numpyro, optax
    from numpyro.infer.autoguide import AutoDelta
    import dgpirl_ppl as dp

    world = dp.worlds.objectworld(size=5, seed=0)
    demos = [world.sample_demonstrations(jax.random.PRNGKey(i), num=3, length=4)
             for i in range(2)]
    model = dp.models.maxent
    one = dp.inference.fit(model, AutoDelta(model), world.features, world.mdp, demos[0],
                           steps=3, optimizer=optax.adam(0.05), progress=False)
    batch = dp.inference.fit_batch(model, AutoDelta(model),
                                   [(world.features, world.mdp, d) for d in demos],
                                   seeds=[0, 1], steps=3, optimizer=optax.adam(0.05),
                                   progress=False)
    losses = [one.losses.tolist()] + [r.losses.tolist() for r in batch]
    print(json.dumps({"events": events, "losses": losses}))
    """
)


@pytest.mark.heavy
def test_a_second_process_finds_the_fits_programs_in_the_cache(tmp_path):
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE",
                                "JAX_ENABLE_COMPILATION_CACHE"))}  # fmt: skip
    env.update(JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    # One string hash for both: NumPyro's Trace_ELBO takes its sites' terms in the
    # order of a set of their names, so its program's text (not its value: fit sums
    # the terms in the names' order) changes with the hash seed of the process
    # (DESIGN-NOTES.md).
    env["PYTHONHASHSEED"] = "0"
    script = tmp_path / "child.py"
    script.write_text(CHILD)

    def run():
        out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True,
                             text=True, timeout=900)  # fmt: skip
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    first = run()
    files = sorted(p.name for p in cache.iterdir())
    misses = first["events"].get("/jax/compilation_cache/cache_misses", 0)
    assert misses > 0 and files
    # the steps' programs were written (fit's and fit_batch's)
    assert sum(name.startswith("jit_chunk_fn-") for name in files) == 1
    assert len([n for n in files if n.startswith("jit_") and "scan" in n]) >= 1, files
    second = run()
    events = second["events"]
    assert events.get("/jax/compilation_cache/cache_misses", 0) == 0, events
    assert events.get("/jax/compilation_cache/cache_hits", 0) >= misses
    assert sorted(p.name for p in cache.iterdir()) == files
    assert second["losses"] == first["losses"]  # the same programs, the same bits
