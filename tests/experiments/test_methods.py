"""run_method's routing: the toolkit's GPIRL scheme, its options, and the float32 warning."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import run_method


@pytest.fixture(scope="module")
def tiny():
    world = dp.worlds.objectworld(size=5, seed=0)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=3, length=4)
    return world, demos


@pytest.mark.heavy
def test_gpirl_runs_the_toolkit_scheme_with_svi_names_mapped(tiny):
    world, demos = tiny
    rm = run_method("gpirl", world.features, world.mdp, demos, steps=3, restarts=2)
    info = rm.fit.info
    assert info["scheme"] == "gpirlrun"
    # 2 random starts, the restart at the defaults, the finalisation run.
    assert [r["stage"] for r in info["runs"]] == ["start", "start", "restart", "final"]
    assert np.all(rm.fit.steps_run <= 3)
    assert rm.reward.shape == (world.num_states,) and np.all(np.isfinite(rm.reward))
    with pytest.raises(ValueError, match=r"\['lr'\] are SVI settings"):
        run_method("gpirl", world.features, world.mdp, demos, lr=0.1)
    data = run_method("gpirl", world.features, world.mdp, demos, hyperparameters="data", steps=3)
    assert data.fit.info["optimizer"] != info["optimizer"]


@pytest.mark.filterwarnings("ignore:Explicitly requested dtype")
def test_float32_fits_warn(tiny):
    world, demos = tiny
    jax.config.update("jax_enable_x64", False)
    try:
        features = np.asarray(world.features, np.float32)
        with pytest.warns(UserWarning, match="fitting in float32"):
            run_method("maxent", features, world.mdp, demos, steps=2)
    finally:
        jax.config.update("jax_enable_x64", True)


@pytest.mark.parametrize("method", ["maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch"])
def test_predict_from_features_alone(tiny, method):
    """RewardModel.predict(features) for every method; an mdp only checks the rows."""
    world, demos = tiny
    options = {"steps": 3} if method in ("maxent", "gpirl", "dgpirl") else {"iterations": 2}
    rm = run_method(method, world.features, world.mdp, demos, **options)
    new = dp.worlds.objectworld(size=6, seed=3)
    r = rm.predict(new.features)
    assert r.shape == (new.num_states,) and r.dtype == np.float64 and np.all(np.isfinite(r))
    np.testing.assert_array_equal(r, rm.predict(new.features, new.mdp))
    np.testing.assert_allclose(rm.predict(world.features), rm.reward, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="rows but the MDP has"):
        rm.predict(new.features, world.mdp)
