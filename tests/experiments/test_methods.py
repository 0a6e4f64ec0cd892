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


def test_dgpirl_recommends_the_authors_structure_on_binary_features():
    from dgpirl_ppl.experiments import (
        BINARY_FEATURES_DGPIRL,
        METHODS,
        binary_features,
        recommended_options,
    )

    binary = dp.worlds.binaryworld(size=4, seed=0).features
    continuous = dp.worlds.objectworld(size=4, seed=0).features
    assert binary_features(binary) and not binary_features(continuous)
    assert not binary_features(np.full((3, 2), 0.5)) and binary_features(np.eye(3))
    on_binary = recommended_options("dgpirl", binary)
    assert on_binary == {**METHODS["dgpirl"], **BINARY_FEATURES_DGPIRL}
    assert on_binary["layers"] == (6,) and on_binary["input_connected"] is False
    assert recommended_options("dgpirl", continuous) == METHODS["dgpirl"]
    assert recommended_options("dgpirl") == METHODS["dgpirl"]
    # only DGP-IRL's structure depends on the features
    assert recommended_options("maxent", binary) == METHODS["maxent"]
    with pytest.raises(ValueError, match="method must be one of"):
        recommended_options("mwal")


@pytest.mark.heavy
def test_run_method_uses_the_structure_of_the_features_and_options_override_it():
    world = dp.worlds.binaryworld(size=4, seed=0)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=2, length=3)
    rm = run_method("dgpirl", world.features, world.mdp, demos, steps=2)
    assert rm.options["layers"] == (6,) and rm.options["input_connected"] is False
    # six latent dimensions, and the reward GP's inputs are D alone (not D and the 9 cells)
    assert rm.fit.params["paper_V_loc"].shape[0] == 6 and rm.fit.params["Z"].shape[1] == 6
    mine = run_method("dgpirl", world.features, world.mdp, demos, steps=2, layers=(2,))
    assert mine.options["layers"] == (2,) and mine.options["input_connected"] is False
    assert mine.fit.params["paper_V_loc"].shape[0] == 2 and mine.fit.params["Z"].shape[1] == 2


@pytest.mark.heavy
def test_run_method_batch_splits_problems_by_feature_kind():
    from dgpirl_ppl.experiments import run_method_batch

    worlds = [
        dp.worlds.binaryworld(size=4, seed=0),
        dp.worlds.objectworld(size=4, seed=0),
        dp.worlds.binaryworld(size=4, seed=1),
    ]
    problems = [
        (w.features, w.mdp, w.sample_demonstrations(jax.random.PRNGKey(i), num=2, length=3))
        for i, w in enumerate(worlds)
    ]
    out = run_method_batch("dgpirl", problems, seeds=[0, 1, 2], steps=2)
    assert [rm.options["layers"] for rm in out] == [(6,), (2,), (6,)]
    assert [rm.options["input_connected"] for rm in out] == [False, True, False]
    # the binary pair ran as one batch
    assert [rm.options["batch"]["problems"] for rm in out] == [2, 1, 2]
    for rm, w in zip(out, worlds, strict=True):
        assert rm.reward.shape == (w.num_states,) and np.all(np.isfinite(rm.reward))


def test_run_method_averages_the_tail_it_is_asked_to(tiny):
    """average_tail is a trailing fraction of the steps; average_from a step
    index that wins over it; both reach fit (the same losses, another reward)."""
    world, demos = tiny
    last = run_method("maxent", world.features, world.mdp, demos, steps=8)
    half = run_method("maxent", world.features, world.mdp, demos, steps=8, average_tail=0.5)
    assert "average_from" not in last.options and last.fit.info["average_from"] is None
    assert half.options["average_from"] == 4 and half.fit.info["average_from"] == 4
    np.testing.assert_allclose(half.fit.losses, last.fit.losses, rtol=1e-10)  # the same steps
    assert not np.allclose(half.reward, last.reward)
    both = run_method("maxent", world.features, world.mdp, demos, steps=8, average_tail=0.5,
                      average_from=6)  # fmt: skip
    assert both.fit.info["average_from"] == 6
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="average_tail"):
            run_method("maxent", world.features, world.mdp, demos, steps=8, average_tail=bad)
    with pytest.raises(ValueError, match=r"\['average_tail'\] are SVI settings"):
        run_method("gpirl", world.features, world.mdp, demos, average_tail=0.5)


@pytest.mark.parametrize(
    "method, option, near",
    [("dgpirl", "layer", "layers"), ("maxent", "priors", "prior"), ("mwal", "iteration", "iterations"),
     ("gpirl", "num_inducng", "num_inducing")],
)  # fmt: skip
def test_an_unknown_option_is_refused_with_the_known_ones(tiny, method, option, near):
    world, demos = tiny
    with pytest.raises(TypeError, match=rf"unknown option \['{option}'\] for {method}.*'{near}'"):
        run_method(method, world.features, world.mdp, demos, **{option: 1})


def test_an_unknown_option_of_a_users_model_is_refused_and_kwargs_models_take_any(tiny):
    world, demos = tiny

    def model(features, mdp, demos=None, *, scale=1.0):
        dp.models.maxent(features, mdp, demos, prior_scale=scale)

    with pytest.raises(TypeError, match=r"unknown option \['scael'\].*'scale'.*'steps'"):
        run_method(model, world.features, world.mdp, demos, scael=2.0)
    rm = run_method(model, world.features, world.mdp, demos, scale=2.0, steps=2, warn=False)
    assert rm.fit.model_kwargs == {"scale": 2.0}


def test_model_seed_is_the_models_seed_and_seed_the_fits(tiny):
    """run_method's ``seed`` is the fit's; the model's own ``seed`` (dgpirl's inducing
    top-up) is ``model_seed``, so the two never shadow each other."""
    world, demos = tiny
    opts = dict(steps=1, warn=False, num_inducing=12)
    a = run_method("dgpirl", world.features, world.mdp, demos, seed=1, **opts)
    b = run_method("dgpirl", world.features, world.mdp, demos, seed=1, model_seed=5, **opts)
    assert "seed" not in a.fit.model_kwargs and b.fit.model_kwargs["seed"] == 5
    assert a.fit.seed == b.fit.seed == 1
    # W, the inducing inputs: the demonstrated states topped up at random by the model's seed
    assert not np.array_equal(np.asarray(a.fit.params["W"]), np.asarray(b.fit.params["W"]))


def test_dgpirl_shows_every_option_in_its_signature():
    import inspect

    from dgpirl_ppl.models.deepgp import configure

    params = inspect.signature(dp.models.dgpirl).parameters
    options = [k for k in params if k not in ("features", "mdp", "demos")]
    assert options and all(params[k].kind is params[k].KEYWORD_ONLY for k in options)
    world = dp.worlds.objectworld(size=4, seed=0)
    cfg = configure(world.features, world.mdp)  # configure takes dgpirl's defaults
    assert cfg.layers == params["layers"].default and cfg.lambda_factor == 50.0
    with pytest.raises(TypeError, match=r"unexpected keyword arguments \['layer'\]"):
        configure(world.features, world.mdp, layer=(2,))
