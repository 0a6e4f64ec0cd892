"""Every model under the paper's guide and the autoguides; deeper stacks; transfer."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
import pytest
from numpy.testing import assert_allclose
from numpyro.handlers import seed, substitute, trace
from numpyro.infer import SVI, Predictive, Trace_ELBO
from numpyro.infer.autoguide import AutoDelta, AutoLowRankMultivariateNormal, AutoNormal

import dgpirl_ppl as dp
from dgpirl_ppl import gp
from dgpirl_ppl.inference import PaperBound, PaperGuide, predict_reward


@pytest.fixture(scope="module")
def setting():
    w = dp.worlds.objectworld(size=6, seed=0)
    demos = w.sample_demonstrations(jax.random.PRNGKey(0), num=6, length=5)
    return w, demos


class _Fit:
    def __init__(self, params, model, guide, **kw):
        self.params, self.model, self.guide, self.model_kwargs = params, model, guide, kw


def _run(model, guide, loss, w, demos, steps, lr=1e-2, **kw):
    svi = SVI(model, guide, optax.adam(lr), loss=loss)
    res = svi.run(jax.random.PRNGKey(0), steps, w.features, w.mdp, demos, progress_bar=False, **kw)
    return res


@pytest.mark.parametrize("model", [dp.models.maxent, dp.models.gpirl, dp.models.dgpirl])
@pytest.mark.parametrize("auto", [AutoDelta, AutoNormal, AutoLowRankMultivariateNormal])
def test_autoguides_drop_in(setting, model, auto):
    w, demos = setting
    guide = auto(model)
    res = _run(model, guide, Trace_ELBO(), w, demos, steps=15)
    assert np.all(np.isfinite(np.asarray(res.losses)))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in res.params.values())
    r = predict_reward(_Fit(res.params, model, guide), w.features, w.mdp)
    assert r.shape == (36,) and np.all(np.isfinite(r))


@pytest.mark.heavy
@pytest.mark.parametrize("guide_fn", [lambda m: PaperGuide(m), lambda m: AutoNormal(m)])
def test_deeper_stack_trains(setting, guide_fn):
    w, demos = setting
    model = dp.models.dgpirl
    guide = guide_fn(model)
    loss = PaperBound() if isinstance(guide, PaperGuide) else Trace_ELBO(num_particles=4)
    res = _run(model, guide, loss, w, demos, steps=150, lr=2e-2, layers=(3, 2))
    losses = np.asarray(res.losses)
    assert np.all(np.isfinite(losses))
    assert losses[-20:].mean() < losses[:20].mean()
    assert "V2" in trace(seed(substitute(guide, data=res.params), 0)).get_trace(
        w.features, w.mdp, demos, layers=(3, 2)
    )


@pytest.mark.parametrize("covariance", ["optimal", "full", "diagonal"])
def test_paper_guide_covariances_train(setting, covariance):
    w, demos = setting
    guide = PaperGuide(dp.models.dgpirl, covariance=covariance)
    res = _run(dp.models.dgpirl, guide, PaperBound(), w, demos, steps=60, layers=(2,))
    losses = np.asarray(res.losses)
    assert np.all(np.isfinite(losses)) and losses[-1] < losses[0]


def test_transfer_predictor(setting):
    w, demos = setting
    model, guide = dp.models.dgpirl, PaperGuide(dp.models.dgpirl)
    res = _run(model, guide, PaperBound(), w, demos, steps=40, layers=(2,))
    fit = _Fit(res.params, model, guide, layers=(2,))
    # On the training features: the fitted reward (the model's "reward" under q).
    r_train = predict_reward(fit, w.features, w.mdp)
    pred = Predictive(model, guide=guide, params=res.params, num_samples=2)(
        jax.random.PRNGKey(0), w.features, w.mdp, demos, layers=(2,)
    )
    assert_allclose(pred["reward"][0], r_train, rtol=1e-10)
    assert_allclose(pred["reward"][1], r_train, rtol=1e-10)  # deltas: no randomness in r
    # On new features: r* = K_{D*Z} K_ZZ^-1 f~ with D* = K_{X*W} K_WW^-1 v~.
    new = dp.worlds.objectworld(size=7, seed=11)
    r_new = predict_reward(fit, new.features, new.mdp)
    p = res.params
    kern = lambda pre, x1, x2: gp.ard_se(  # noqa: E731
        x1, x2, p[f"{pre}kernel_variance_default"], p[f"{pre}kernel_inv_lengthscales_default"],
        noise_var=p[f"{pre}kernel_noise_default"],
    )  # fmt: skip
    gram = lambda pre, x: gp.ard_se_gram(  # noqa: E731
        x, p[f"{pre}kernel_variance_default"], p[f"{pre}kernel_inv_lengthscales_default"],
        noise_var=p[f"{pre}kernel_noise_default"],
    ) + gp.jitter(p[f"{pre}kernel_variance_default"]) * jnp.eye(x.shape[0])  # fmt: skip
    X = jnp.asarray(new.features)
    D = kern("", X, p["W"]) @ jnp.linalg.solve(gram("", p["W"]), p["paper_V_loc"].T)
    expected = kern("reward_", D, p["Z"]) @ jnp.linalg.solve(
        gram("reward_", p["Z"]), p["paper_f_loc"]
    )
    assert r_new.shape == (49,)
    assert_allclose(r_new, expected, rtol=1e-7, atol=1e-9)


def test_predict_reward_needs_model(setting):
    with pytest.raises(TypeError, match="needs model= and guide="):
        predict_reward({}, setting[0].features, setting[0].mdp)
    with pytest.raises(TypeError, match="PaperGuide is the variational family"):
        PaperGuide(dp.models.gpirl)
    with pytest.raises(ValueError, match="covariance must be one of"):
        PaperGuide(dp.models.dgpirl, covariance="banded")


def test_degenerate_world_stays_finite():
    """An object world with no objects has constant features: everything still runs."""
    w = dp.worlds.objectworld(size=6, seed=2)
    assert np.ptp(w.features, axis=0).max() < 1e-12
    demos = w.sample_demonstrations(jax.random.PRNGKey(0), num=3, length=4)
    res = _run(
        dp.models.dgpirl,
        PaperGuide(dp.models.dgpirl),
        PaperBound(),
        w,
        demos,
        steps=10,
        layers=(3, 2),
    )
    assert np.all(np.isfinite(np.asarray(res.losses)))


def test_predict_reward_without_mdp(setting):
    """A reward on new states is a function of their features alone."""
    w, demos = setting
    new = dp.worlds.objectworld(size=7, seed=11)
    for model in (dp.models.maxent, dp.models.gpirl, dp.models.dgpirl):
        guide = PaperGuide(model) if model is dp.models.dgpirl else AutoDelta(model)
        loss = PaperBound() if isinstance(guide, PaperGuide) else Trace_ELBO()
        res = _run(model, guide, loss, w, demos, steps=5)
        fit = _Fit(res.params, model, guide)
        r_with = predict_reward(fit, new.features, new.mdp)
        r_without = predict_reward(fit, new.features)
        assert r_without.shape == (49,)
        assert_allclose(r_without, r_with, rtol=0, atol=0)
        # Without an MDP the program is the reward's prior: no demonstrations site.
        tr = trace(seed(substitute(model, data=res.params), 0)).get_trace(new.features, None)
        assert "reward" in tr and "demos" not in tr
        # With one, the features must have its row count.
        with pytest.raises(ValueError, match="49 rows but the MDP has 36 states"):
            predict_reward(fit, new.features, w.mdp)


def test_demos_need_an_mdp(setting):
    w, demos = setting
    for model in (dp.models.maxent, dp.models.gpirl, dp.models.dgpirl):
        with pytest.raises(ValueError, match="demos: observing demonstrations needs their mdp"):
            trace(seed(model, 0)).get_trace(w.features, None, demos)


def test_predict_reward_passes_the_mdp_to_a_users_model(setting):
    w, demos = setting
    seen = []

    def user_model(features, mdp, demos=None):
        seen.append(mdp)
        w_ = numpyro.sample("w", dist.Normal(0.0, 1.0).expand([features.shape[1]]).to_event(1))
        r = numpyro.deterministic("reward", jnp.asarray(features) @ w_)
        with numpyro.plate("demonstrations", 2 if demos is None else len(demos)):
            numpyro.sample("demos", dp.MaxEntIRL(mdp, r, length=5), obs=demos)

    guide = AutoDelta(user_model)
    res = _run(user_model, guide, Trace_ELBO(), w, demos.as_array(), steps=2)
    fit = _Fit(res.params, user_model, guide)
    seen.clear()
    r = predict_reward(fit, w.features, w.mdp)
    assert seen and all(m is w.mdp for m in seen) and r.shape == (36,)
    user_model.structure = dp.models.Structure(predicts_without_mdp=True)
    seen.clear()
    with pytest.raises(TypeError, match="mdp must be a TabularMDP; got NoneType"):
        predict_reward(fit, w.features, w.mdp)  # marked, but it does need one
    assert seen == [None]


@pytest.mark.parametrize("model", [dp.models.dgpirl, dp.models.gpirl])
def test_an_explicit_inducing_set_transfers_to_a_smaller_world(setting, model):
    """inducing= only chooses the (frozen) inducing inputs: a fit with indices up to 34 on
    36 states predicts on 16 states, where those indices do not exist."""
    w, demos = setting
    inducing = np.arange(0, w.num_states, 2)
    guide = PaperGuide(model) if model is dp.models.dgpirl else AutoDelta(model)
    kw = {"inducing": inducing} | ({"layers": (2,)} if model is dp.models.dgpirl else {})
    loss = PaperBound() if model is dp.models.dgpirl else Trace_ELBO()
    res = _run(model, guide, loss, w, demos, steps=3, **kw)
    fit = _Fit(res.params, model, guide, **kw)
    small = dp.worlds.objectworld(size=4, seed=3)
    r = predict_reward(fit, small.features, small.mdp)
    assert r.shape == (16,) and np.all(np.isfinite(r))
    assert_allclose(predict_reward(fit, w.features, w.mdp), predict_reward(fit, w.features))


def _counting(calls, concrete=False):
    """dgpirl, recording whether each run saw traced features; with ``concrete``,
    a numpy check of the features (concrete in a fit, where the data are
    constants of the program; traced in a compiled prediction)."""

    def model(features, mdp, demos=None, **options):
        calls.append(isinstance(features, jax.core.Tracer))
        if concrete and not np.all(np.isfinite(np.asarray(features))):
            raise ValueError("features must be finite")
        return dp.models.dgpirl(features, mdp, demos, **options)

    model.structure = dp.models.dgpirl.structure
    return model


@pytest.mark.parametrize("concrete", [False, True], ids=["traced", "needs-concrete"])
def test_paper_guide_prediction_is_compiled_once_per_shape(setting, concrete, monkeypatch):
    """PaperGuide's prediction runs as one compiled program per guide and shape
    (a second transfer world of the same size runs no Python), equal to the
    eager prediction to roundoff; a model that cannot be traced runs eagerly."""
    import dgpirl_ppl.inference.posteriors.predict as predict

    w, demos = setting
    calls = []
    model = _counting(calls, concrete)
    guide = PaperGuide(model)
    res = _run(model, guide, PaperBound(), w, demos, steps=5)
    fit = _Fit(res.params, model, guide)
    worlds = [w, dp.worlds.objectworld(size=7, seed=11), dp.worlds.objectworld(size=7, seed=12)]
    calls.clear()
    got, counts = [], []
    for world in worlds:
        got.append(np.asarray(predict_reward(fit, world.features, world.mdp)))
        counts.append(len(calls))
    monkeypatch.setattr(predict, "_compiled_reward", lambda *a: None)
    for world, r in zip(worlds, got, strict=True):
        assert_allclose(r, predict_reward(fit, world.features, world.mdp), rtol=1e-12, atol=1e-14)
    if concrete:
        assert calls.count(True) == 1  # one trace tried, then eager from then on
    else:
        assert all(calls[: counts[-1]])  # traced
        assert counts[1] > counts[0] and counts[2] == counts[1]  # the same shape: no retrace


def test_compiled_predictions_do_not_keep_the_guide_alive(setting):
    import gc
    import weakref

    import dgpirl_ppl.inference.posteriors.predict as predict

    w, demos = setting
    model, guide = dp.models.dgpirl, PaperGuide(dp.models.dgpirl)
    res = _run(model, guide, PaperBound(), w, demos, steps=2)
    predict_reward(_Fit(res.params, model, guide), w.features, w.mdp)
    assert guide in predict._COMPILED
    alive = weakref.ref(guide)
    del guide
    gc.collect()
    assert alive() is None  # the cache holds the guide weakly, and its program a copy
