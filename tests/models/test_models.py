"""The reward models: sites, shapes, simulation, and bad input."""

from __future__ import annotations

import jax
import numpy as np
import numpyro
import pytest
from numpyro.infer import Predictive

import dgpirl_ppl as dp


@pytest.fixture(scope="module")
def world():
    w = dp.worlds.objectworld(size=6, seed=0)
    demos = w.sample_demonstrations(jax.random.PRNGKey(0), num=5, length=4)
    return w, demos


def _trace(model, *args, **kwargs):
    return numpyro.handlers.trace(numpyro.handlers.seed(model, 0)).get_trace(*args, **kwargs)


def test_maxent_sites(world):
    w, demos = world
    tr = _trace(dp.models.maxent, w.features, w.mdp, demos, bias=True)
    assert tr["w"]["value"].shape == (4,) and tr["b"]["value"].shape == ()
    assert tr["reward"]["value"].shape == (36,)
    assert tr["demos"]["is_observed"] and tr["demos"]["value"].shape == (5, 4, 2)
    lp = tr["demos"]["fn"].log_prob(tr["demos"]["value"])
    assert lp.shape == (5,)
    np.testing.assert_allclose(
        lp.sum(), dp.maxent_log_likelihood(w.mdp, tr["reward"]["value"], demos), rtol=1e-10
    )


def test_gpirl_sites(world):
    w, demos = world
    tr = _trace(dp.models.gpirl, w.features, w.mdp, demos, num_inducing=10)
    K = tr["u"]["value"].shape[0]
    assert K >= 10 and tr["Xu"]["value"].shape == (K, 4)
    assert tr["kernel_inv_lengthscales"]["value"].shape == (4,)
    # The inducing inputs hold every demonstrated state's features.
    visited = np.unique(np.asarray(demos.states))
    feats = {tuple(np.round(r, 12)) for r in np.asarray(tr["Xu"]["value"])}
    assert all(tuple(np.round(w.features[s], 12)) in feats for s in visited)
    tr = _trace(dp.models.gpirl, w.features, w.mdp, demos, learn_kernel=False)
    assert "kernel_variance" not in tr


@pytest.mark.parametrize("layers", [(3,), (6,), (3, 2)])
@pytest.mark.parametrize("input_connected", [False, True])
def test_dgpirl_sites(world, layers, input_connected):
    w, demos = world
    tr = _trace(
        dp.models.dgpirl, w.features, w.mdp, demos, layers=layers, input_connected=input_connected
    )
    K = tr["W"]["value"].shape[0]
    for l, m in enumerate(layers):
        tag = "" if l == 0 else str(l + 1)
        assert tr[f"V{tag}"]["value"].shape == (m, K)
        assert tr[f"B{tag}"]["value"].shape == (36, m)
        assert tr[f"D{tag}"]["value"].shape == (36, m)
    top = layers[-1] + (4 if input_connected else 0)
    assert tr["Z"]["value"].shape == (K, top)
    assert tr["f"]["value"].shape == (K,)
    assert tr["reward"]["value"].shape == (36,)
    assert np.all(np.isfinite(tr["reward"]["value"]))


def test_learned_hyperparameters_are_latent(world):
    w, demos = world
    tr = _trace(dp.models.dgpirl, w.features, w.mdp, demos, learn_kernel=True, learn_lambda=True)
    for name in ("kernel_variance", "kernel_inv_lengthscales", "lambda", "reward_kernel_variance"):
        assert tr[name]["type"] == "sample" and not tr[name]["is_observed"]


@pytest.mark.parametrize("model", [dp.models.maxent, dp.models.gpirl, dp.models.dgpirl])
def test_predictive_simulates(world, model):
    w, _ = world
    out = Predictive(model, num_samples=3)(
        jax.random.PRNGKey(1), w.features, w.mdp, num_demos=7, length=5
    )
    assert out["demos"].shape == (3, 7, 5, 2)
    assert out["reward"].shape == (3, 36)
    x = np.asarray(out["demos"])
    assert x[..., 0].min() >= 0 and x[..., 0].max() < 36 and x[..., 1].max() < 5
    # Different draws give different rewards.
    assert not np.allclose(out["reward"][0], out["reward"][1])


@pytest.mark.parametrize("model", [dp.models.maxent, dp.models.gpirl, dp.models.dgpirl])
def test_bad_input(world, model):
    w, demos = world
    with pytest.raises(ValueError, match="features has 35 rows but the MDP has 36 states"):
        model(w.features[:35], w.mdp, demos)
    bad = np.array(w.features)
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="features contains non-finite values"):
        model(bad, w.mdp, demos)
    other = dp.worlds.objectworld(size=8, seed=0)
    far = other.sample_demonstrations(jax.random.PRNGKey(0), num=20, length=8)
    with pytest.raises(ValueError, match="demos visit state .* outside the MDP's 36 states"):
        model(w.features, w.mdp, far)
    with pytest.raises(TypeError, match="mdp must be a TabularMDP or None"):
        model(w.features, "grid", demos)
    with pytest.raises(ValueError, match="demos: observing demonstrations needs their mdp"):
        model(w.features, None, demos)


def test_dgpirl_bad_options(world):
    w, demos = world
    for layers, match in [
        ((), "at least one latent layer"),
        ((0,), "positive integers"),
        ((2, -1), "positive integers"),
        ("ab", "positive integers"),
    ]:
        with pytest.raises(ValueError, match=match):
            dp.models.dgpirl(w.features, w.mdp, demos, layers=layers)
    with pytest.raises(
        ValueError, match="num_inducing=40 is more inducing points than the 36 states"
    ):
        dp.models.dgpirl(w.features, w.mdp, demos, num_inducing=40)
    with pytest.raises(ValueError, match="num_inducing=40 is more inducing points"):
        dp.models.gpirl(w.features, w.mdp, demos, num_inducing=40)
    with pytest.raises(ValueError, match="inducing must index states"):
        dp.models.dgpirl(w.features, w.mdp, demos, inducing=[0, 99])
    with pytest.raises(ValueError, match="prior must be one of"):
        dp.models.maxent(w.features, w.mdp, demos, prior="cauchy")


def test_dgpirl_lengthscale_factors(world):
    """The fixed kernels' inverse squared lengthscales scale with their factor (default 10)."""
    w, demos = world

    def ils(**kw):
        tr = _trace(dp.models.dgpirl, w.features, w.mdp, demos, **kw)
        return {
            k: np.asarray(tr[f"{k}kernel_inv_lengthscales_default"]["value"])
            for k in ("", "reward_")
        }

    base = ils()
    scaled = ils(latent_lengthscale_factor=1.0, reward_lengthscale_factor=30.0)
    np.testing.assert_allclose(scaled[""], base[""] / 10, rtol=1e-12)
    np.testing.assert_allclose(scaled["reward_"], base["reward_"] * 3, rtol=1e-12)
    for name in ("latent_lengthscale_factor", "reward_lengthscale_factor"):
        with pytest.raises(ValueError, match=f"{name} must be positive"):
            dp.models.dgpirl(w.features, w.mdp, demos, **{name: 0.0})


@pytest.mark.parametrize("model", ["maxent", "gpirl", "dgpirl"])
def test_planner_tol(world, model):
    """``planner_tol`` reaches the demonstrations' soft solve: the site's likelihood
    is the one solved at that tolerance (the default's when None)."""
    w, demos = world
    fn = getattr(dp.models, model)
    default = _trace(fn, w.features, w.mdp, demos)["demos"]["fn"].base_dist
    loose = _trace(fn, w.features, w.mdp, demos, planner_tol=1e-3)["demos"]["fn"]
    loose = loose.base_dist  # the plate's expansion
    r = loose.reward
    assert default.tol == (1e-8 if r.dtype == np.float64 else 1e-5) and loose.tol == 1e-3
    got = [d.log_prob(demos.as_array()).sum() for d in (default, loose)]
    for value, d in zip(got, (default, loose), strict=True):
        want = dp.maxent_log_likelihood(w.mdp, r, demos, tol=d.tol)
        np.testing.assert_allclose(value, want, rtol=1e-12)
    assert abs(float(got[0] - got[1])) > 1e-6  # the loose solve stopped earlier
    for bad in (0.0, -1e-6, float("nan"), True):
        with pytest.raises(ValueError, match="planner_tol must be a positive number"):
            fn(w.features, w.mdp, demos, planner_tol=bad)
