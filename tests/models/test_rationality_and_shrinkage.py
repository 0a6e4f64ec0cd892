"""The models' ``rationality`` option and MaxEnt's horseshoe prior."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import pytest
import scipy.stats as st
from numpy.testing import assert_allclose, assert_array_equal
from numpyro.infer.autoguide import AutoDelta, AutoNormal
from numpyro.infer.util import log_density

import dgpirl_ppl as dp
from dgpirl_ppl.inference.engine.gpirl_scheme import fit_gpirl

MODELS = {
    "maxent": (dp.models.maxent, {}),
    "gpirl": (dp.models.gpirl, {}),
    "gpirl-data": (dp.models.gpirl, {"hyperparameters": "data"}),
    "dgpirl": (dp.models.dgpirl, {}),
}


@pytest.fixture(scope="module")
def world():
    w = dp.worlds.objectworld(size=4, seed=0)
    demos = w.sample_demonstrations(jax.random.PRNGKey(0), num=4, length=5)
    return w, demos


def _trace(model, *args, **kwargs):
    return numpyro.handlers.trace(numpyro.handlers.seed(model, 0)).get_trace(*args, **kwargs)


def _log_likelihood(tr):
    site = tr["demos"]
    return site["fn"].log_prob(site["value"]).sum()


# --- rationality -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(MODELS))
def test_fixed_rationality_scales_the_reward(world, name):
    w, demos = world
    model, opts = MODELS[name]
    tr = _trace(model, w.features, w.mdp, demos, rationality=2.5, **opts)
    r = tr["reward"]["value"]
    assert "rationality" not in tr
    want = dp.maxent_log_likelihood(w.mdp, 2.5 * r, demos)
    assert_allclose(_log_likelihood(tr), want, rtol=1e-10)
    assert not np.allclose(want, dp.maxent_log_likelihood(w.mdp, r, demos))


@pytest.mark.parametrize("name", sorted(MODELS))
def test_unit_rationality_is_the_default(world, name):
    w, demos = world
    model, opts = MODELS[name]
    default = _trace(model, w.features, w.mdp, demos, **opts)
    unit = _trace(model, w.features, w.mdp, demos, rationality=1.0, **opts)
    assert list(unit) == list(default)
    for k in default:
        assert_array_equal(unit[k]["value"], default[k]["value"])
    assert_array_equal(_log_likelihood(unit), _log_likelihood(default))


@pytest.mark.parametrize("name", sorted(MODELS))
def test_learned_rationality_site(world, name):
    w, demos = world
    model, opts = MODELS[name]
    tr = _trace(model, w.features, w.mdp, demos, rationality="learned", **opts)
    site = tr["rationality"]
    assert site["type"] == "sample" and not site["is_observed"]
    assert isinstance(site["fn"], numpyro.distributions.LogNormal)
    assert float(site["fn"].loc) == 0.0 and float(site["fn"].scale) == 1.0
    order = list(tr)
    assert order.index("reward") < order.index("rationality") < order.index("demos")
    beta, r = site["value"], tr["reward"]["value"]
    assert_allclose(
        _log_likelihood(tr), dp.maxent_log_likelihood(w.mdp, beta * r, demos), rtol=1e-10
    )


@pytest.mark.parametrize("name", sorted(MODELS))
@pytest.mark.parametrize("bad", [0, 0.0, -1.0, float("nan"), float("inf"), True, "learn", None])
def test_bad_rationality(world, name, bad):
    w, demos = world
    model, opts = MODELS[name]
    with pytest.raises(ValueError, match="rationality"):
        _trace(model, w.features, w.mdp, demos, rationality=bad, **opts)


def test_toolkit_scheme_takes_a_fixed_rationality(world):
    w, demos = world
    opts = dict(initial_rewards=1, max_iter=3, num_inducing=6)
    res = fit_gpirl(w.features, w.mdp, demos, rationality=2.5, **opts)
    assert res.model_kwargs["rationality"] == 2.5
    # The scheme's objective is the model's negative log joint at that rationality.
    point = {**res.guide.median(res.params), "Xu": res.params["Xu"]}
    args = (w.features, w.mdp, demos)
    nll = -log_density(dp.models.gpirl, args, res.model_kwargs, point)[0]
    assert_allclose(res.final_losses[-1], nll, rtol=1e-10)
    unit = {**res.model_kwargs, "rationality": 1.0}
    assert not np.isclose(nll, -log_density(dp.models.gpirl, args, unit, point)[0])
    reward = dp.inference.predict_reward(res, w.features, w.mdp)
    assert reward.shape == (16,) and np.all(np.isfinite(reward))


def test_toolkit_scheme_refuses_learned_rationality(world):
    w, demos = world
    with pytest.raises(ValueError, match=r"rationality='learned'.*AutoDelta"):
        fit_gpirl(w.features, w.mdp, demos, rationality="learned")
    with pytest.raises(ValueError, match="rationality"):
        fit_gpirl(w.features, w.mdp, demos, rationality=-2.0)


def test_learned_rationality_fits_by_svi(world):
    w, demos = world
    model = dp.models.maxent
    res = dp.inference.fit(
        model, AutoDelta(model), w.features, w.mdp, demos, steps=20, progress=False,
        rationality="learned",
    )  # fmt: skip
    beta = res.guide.median(res.params)["rationality"]
    assert np.isfinite(beta) and beta > 0


# --- horseshoe -------------------------------------------------------------------------------


def test_horseshoe_sites(world):
    w, demos = world
    F = w.features.shape[1]
    tr = _trace(dp.models.maxent, w.features, w.mdp, demos, prior="horseshoe", bias=True)
    shapes = {"w_tau": (), "w_lambda": (F,), "w_z": (F,), "w": (F,), "b": (), "reward": (16,)}
    for k, shape in shapes.items():
        assert tr[k]["value"].shape == shape, k
    for k in ("w_tau", "w_lambda", "w_z", "b"):
        assert tr[k]["type"] == "sample" and not tr[k]["is_observed"]
    assert tr["w"]["type"] == "deterministic"
    v = {k: np.asarray(tr[k]["value"]) for k in tr if k != "demos"}
    assert v["w_tau"] > 0 and np.all(v["w_lambda"] > 0)
    assert_array_equal(v["w"], v["w_z"] * v["w_lambda"] * v["w_tau"])
    assert_allclose(v["reward"], np.asarray(w.features) @ v["w"] + v["b"], rtol=1e-12)
    for prior in ("normal", "laplace"):  # unchanged
        tr = _trace(dp.models.maxent, w.features, w.mdp, demos, prior=prior)
        assert [k for k in tr if tr[k]["type"] == "sample"] == ["w", "demos"]


def test_horseshoe_log_joint(world):
    w, demos = world
    F = w.features.shape[1]
    rng = np.random.default_rng(1)
    values = {
        "w_tau": 0.7,
        "w_lambda": rng.uniform(0.2, 3.0, F),
        "w_z": rng.normal(size=F),
        "b": 0.3,
    }
    s = 0.4
    kwargs = dict(prior="horseshoe", prior_scale=s, bias=True)
    lp = log_density(dp.models.maxent, (w.features, w.mdp, demos), kwargs, values)[0]
    wt = values["w_z"] * values["w_lambda"] * values["w_tau"]
    r = jnp.asarray(np.asarray(w.features) @ wt + values["b"])
    want = (
        st.halfcauchy.logpdf(values["w_tau"], scale=s)
        + st.halfcauchy.logpdf(values["w_lambda"]).sum()
        + st.norm.logpdf(values["w_z"]).sum()
        + st.norm.logpdf(values["b"], scale=s)
        + float(dp.maxent_log_likelihood(w.mdp, r, demos))
    )
    assert_allclose(lp, want, rtol=1e-10)


def test_horseshoe_fits_and_transfers(world):
    w, demos = world
    other = dp.worlds.objectworld(size=5, seed=1)
    model = dp.models.maxent
    assert model.structure.predicts_without_mdp
    res = dp.inference.fit(
        model, AutoNormal(model), w.features, w.mdp, demos, steps=50, progress=False,
        prior="horseshoe",
    )  # fmt: skip
    assert np.all(np.isfinite(res.losses[np.isfinite(res.losses)]))
    assert np.isfinite(res.final_losses).all()
    reward = dp.inference.predict_reward(res, other.features)
    assert reward.shape == (25,) and np.all(np.isfinite(reward))
    draws = dp.inference.sample_posterior(res, other.features, other.mdp, num_samples=5)
    assert draws["reward"].shape == (5, 25) and draws["w"].shape == (5, w.features.shape[1])
    assert np.all(np.isfinite(draws["reward"]))


def test_horseshoe_nuts(world):
    w, demos = world
    t0 = time.perf_counter()
    res = dp.inference.run_nuts(
        dp.models.maxent, w.features, w.mdp, demos, prior="horseshoe",
        num_warmup=50, num_samples=50, num_chains=1, progress=False,
    )  # fmt: skip
    assert res["w"].shape == (50, w.features.shape[1])
    assert np.all(np.isfinite(res["w"]))
    assert_allclose(res["w"], res["w_z"] * res["w_lambda"] * res["w_tau"][:, None], rtol=1e-12)
    print(f"horseshoe NUTS: {time.perf_counter() - t0:.1f} s")
