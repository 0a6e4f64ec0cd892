"""fit(warm_start=...): each step's soft solves start from the previous step's."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from numpyro.infer import SVI, Trace_ELBO
from numpyro.infer.autoguide import AutoDelta, AutoNormal

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import run_method, run_method_batch
from dgpirl_ppl.inference import fit, fit_batch
from dgpirl_ppl.inference.engine import _steps
from dgpirl_ppl.inference.engine._steps import _chunk_inputs, _make_chunk_fn, _warm_starts
from dgpirl_ppl.inference.engine.optimizers import _adapter
from dgpirl_ppl.inference.engine.restarts import _initial_carry, _start


@pytest.fixture(scope="module")
def world():
    return dp.worlds.objectworld(size=6, seed=3)


@pytest.fixture(scope="module")
def demos(world):
    return world.sample_demonstrations(jax.random.PRNGKey(0), num=6, length=6)


OPTS = dict(steps=40, optimizer=optax.adam(0.05), progress=False)


def _maxent_fit(world, demos, **kw):
    model = dp.models.maxent
    return fit(model, AutoDelta(model), world.features, world.mdp, demos, **{**OPTS, **kw})


def test_a_warm_started_fit_is_the_cold_fit_to_the_planners_tolerance(world, demos):
    """The first step starts from zero, as a cold fit does (a carried zero, not a
    constant XLA may fold: the same loss but for the last bits); later steps differ
    by the planner's tolerance, and MaxEnt's MAP is unique, so the fits agree to far
    better than a fit's own accuracy."""
    cold = _maxent_fit(world, demos, warm_start=False)
    warm = _maxent_fit(world, demos, warm_start=True)
    assert warm.info["warm_start"] and not cold.info["warm_start"]
    assert_allclose(warm.losses[0, 0], cold.losses[0, 0], rtol=1e-13)
    assert not np.array_equal(warm.losses, cold.losses)  # the later solves did start elsewhere
    # Each V is within tol / (1 - discount) = 1e-7 of the fixed point: the loss's
    # 36 demonstrated steps (Q - V each) move by at most 7.2e-6.
    assert_allclose(warm.losses, cold.losses, rtol=0, atol=7.2e-6)
    assert_allclose(warm.params["w_auto_loc"], cold.params["w_auto_loc"], rtol=1e-7, atol=1e-9)


def test_each_step_starts_from_the_last_good_points_solution(world, demos):
    """The carry's start after a chunk is V at the last good point (the one the
    step evaluated), and starting there saves most of the next solve."""
    model, guide = dp.models.maxent, AutoDelta(dp.models.maxent)
    args = (world.features, world.mdp, demos)
    opt, loss = _adapter(optax.adam(0.05)), Trace_ELBO()
    svi = SVI(model, guide, numpyro.optim.SGD(1.0), loss)
    init_key, run_key = jax.random.split(jax.random.PRNGKey(0))
    start, frozen = _start(svi, init_key, args, None, {})
    carry = _initial_carry(opt, start, frozen)
    starts = _warm_starts(opt, loss, model, guide, args, {}, svi.constrain_fn, start, run_key,
                          True)  # fmt: skip
    assert len(starts) == 1 and starts[0].shape == (world.mdp.num_states,)
    assert not np.any(starts[0])  # zero: the cold start
    carry["starts"] = starts
    chunk = _make_chunk_fn(opt, loss, model, guide, args, {}, svi.constrain_fn)
    carry, _ = chunk(carry, run_key, _chunk_inputs(0, 30, 30))
    w_good = opt.params(carry["good"])["w_auto_loc"]
    w_cur = opt.params(carry["cur"])["w_auto_loc"]
    at_good = dp.soft_value_iteration(world.mdp, world.features @ w_good, tol=1e-12)
    assert_allclose(carry["starts"][0], at_good.v, atol=1e-6)
    again = dp.soft_value_iteration(world.mdp, world.features @ w_good, init=carry["starts"][0])
    assert int(again.iterations) <= 2 < int(at_good.iterations)
    next_reward = world.features @ w_cur
    cold = dp.soft_value_iteration(world.mdp, next_reward)
    warm = dp.soft_value_iteration(world.mdp, next_reward, init=carry["starts"][0])
    assert int(warm.iterations) < int(cold.iterations)


def test_a_numpyro_optimiser_warm_starts_too(world, demos):
    cold = _maxent_fit(world, demos, optimizer=numpyro.optim.Adam(0.05), warm_start=False)
    warm = _maxent_fit(world, demos, optimizer=numpyro.optim.Adam(0.05), warm_start=True)
    assert_allclose(warm.losses[0, 0], cold.losses[0, 0], rtol=1e-13)
    assert_allclose(warm.params["w_auto_loc"], cold.params["w_auto_loc"], rtol=1e-7, atol=1e-9)


def test_a_warm_started_batch_is_the_one_at_a_time_fits(world):
    """fit_batch carries every element's starts: the same fits as fit, problem by
    problem (the batch solves each element to its own tolerance)."""
    problems = [
        (world.features, world.mdp, world.sample_demonstrations(jax.random.PRNGKey(i), 6, 6))
        for i in range(3)
    ]
    model = dp.models.maxent
    batch = fit_batch(model, AutoDelta(model), problems, seeds=[0, 1, 2], warm_start=True,
                      **OPTS)  # fmt: skip
    for args, s, res in zip(problems, [0, 1, 2], batch, strict=True):
        one = fit(model, AutoDelta(model), *args, seed=s, warm_start=True, **OPTS)
        assert res.info["warm_start"]
        assert_allclose(res.params["w_auto_loc"], one.params["w_auto_loc"], rtol=1e-10, atol=1e-12)
        assert_allclose(res.best_losses, one.best_losses, rtol=1e-10)


def test_run_method_passes_warm_start_to_dgpirls_fit(world, demos):
    """The paper's bound and guide, warm-started: the first bound is the cold fit's
    and the fit the cold one to the planner's tolerance; the option is recorded
    where the caller chose it, and run_method_batch takes it too."""
    kw = dict(steps=15, inducing=np.arange(0, 36, 2))
    cold = run_method("dgpirl", world.features, world.mdp, demos, **kw)
    warm = run_method("dgpirl", world.features, world.mdp, demos, warm_start=True, **kw)
    assert warm.options["warm_start"] is True and "warm_start" not in cold.options
    assert warm.fit.info["warm_start"] and not cold.fit.info["warm_start"]  # "auto": 36 states
    assert_allclose(warm.fit.losses[0, 0], cold.fit.losses[0, 0], rtol=1e-13)
    assert_allclose(warm.fit.losses, cold.fit.losses, rtol=1e-8)
    assert_allclose(warm.reward, cold.reward, rtol=1e-6, atol=1e-8)
    (batched,) = run_method_batch("dgpirl", [(world.features, world.mdp, demos)],
                                  warm_start=True, **kw)  # fmt: skip
    assert batched.fit.info["warm_start"]
    # a batched program is another compiled program: equal to its last bits or so
    assert_allclose(batched.fit.losses[0, :1], warm.fit.losses[0, :1], rtol=1e-13)


def test_auto_warm_starts_large_solves_where_it_can(world, demos, monkeypatch):
    """The default, "auto": cold below WARM_START_STATES states (so small fits are
    the cold ones to the bit), warm from there on; cold, without an error, where a
    warm start cannot work (a line search, vectorised particles)."""
    model = dp.models.maxent
    auto = _maxent_fit(world, demos)
    cold = _maxent_fit(world, demos, warm_start=False)
    assert not auto.info["warm_start"]
    assert_array_equal(auto.losses, cold.losses)
    monkeypatch.setattr(_steps, "WARM_START_STATES", world.mdp.num_states)
    auto = _maxent_fit(world, demos)
    warm = _maxent_fit(world, demos, warm_start=True)
    assert auto.info["warm_start"]
    assert_array_equal(auto.losses, warm.losses)
    lbfgs = _maxent_fit(world, demos, optimizer=optax.lbfgs(), steps=3)
    assert not lbfgs.info["warm_start"]
    particles = dict(loss=Trace_ELBO(num_particles=2), steps=3)
    vectorised = fit(
        model, AutoNormal(model), world.features, world.mdp, demos, **{**OPTS, **particles}
    )
    assert not vectorised.info["warm_start"]
    with pytest.raises(ValueError, match="inside a transformation of its own"):
        fit(model, AutoNormal(model), world.features, world.mdp, demos, warm_start=True,
            **{**OPTS, **particles})  # fmt: skip


def _gauss(y):
    mu = numpyro.sample("mu", dist.Normal(0.0, 10.0))
    numpyro.sample("y", dist.Normal(mu, 1.0), obs=y)


def test_warm_start_is_refused_where_it_cannot_work(world, demos):
    with pytest.raises(ValueError, match="line search"):
        _maxent_fit(world, demos, optimizer=optax.lbfgs(), warm_start=True)
    with pytest.raises(ValueError, match="runs no soft value iteration"):
        fit(_gauss, AutoDelta(_gauss), jnp.ones(3), steps=2, progress=False, warm_start=True)
    with pytest.raises(TypeError, match="warm_start must be True, False, 'auto' or an integer"):
        run_method("maxent", world.features, world.mdp, demos, steps=2, warm_start="yes")
    for bad in (-1, 1.5):
        with pytest.raises(TypeError, match="warm_start must be True, False, 'auto' or an int"):
            _maxent_fit(world, demos, warm_start=bad)


def test_an_integer_warm_starts_mdps_of_that_many_states_where_it_can(world, demos):
    """warm_start=n: "auto" with n states in place of WARM_START_STATES, never
    refusing; run_method's maxent uses 0 (warm on any size, cold under a line
    search, where True would refuse)."""
    S = world.mdp.num_states
    assert _maxent_fit(world, demos, warm_start=S).info["warm_start"]
    assert not _maxent_fit(world, demos, warm_start=S + 1).info["warm_start"]
    assert not _maxent_fit(world, demos, optimizer=optax.lbfgs(), warm_start=0).info["warm_start"]
    rm = run_method("maxent", world.features, world.mdp, demos, steps=4, warn=False)
    assert rm.fit.info["warm_start"] and rm.options["warm_start"] == 0
    lbfgs = run_method("maxent", world.features, world.mdp, demos, steps=4, warn=False,
                       optimizer=optax.lbfgs())  # fmt: skip
    assert not lbfgs.fit.info["warm_start"]
