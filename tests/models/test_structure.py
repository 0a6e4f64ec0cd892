"""Each model's declared Structure names its real sites, and inference code reads only it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
import pytest
from numpyro.handlers import seed, trace
from numpyro.infer.autoguide import AutoNormal
from numpyro.infer.reparam import LocScaleReparam

import dgpirl_ppl as dp
from dgpirl_ppl.models import LatentLayer, Structure, structure_of


@pytest.fixture(scope="module")
def world():
    w = dp.worlds.objectworld(size=4, seed=0)
    return w, w.sample_demonstrations(jax.random.PRNGKey(0), num=4, length=5)


def _in_plate(site, plate):
    return any(f.name == plate for f in site["cond_indep_stack"])


@pytest.mark.parametrize(
    "model, options",
    [
        (dp.models.dgpirl, {"layers": (2,)}),
        (dp.models.dgpirl, {"layers": (3, 2)}),
        (dp.models.gpirl, {}),
        (dp.models.maxent, {}),
    ],
)
def test_declared_sites_are_the_programs(world, model, options):
    w, demos = world
    s = structure_of(model, **options)
    tr = trace(seed(model, 0)).get_trace(w.features, w.mdp, demos, **options)
    assert tr[s.reward]["type"] == "deterministic"
    assert tr[s.reward]["value"].shape == (w.num_states,)
    if s.reward_inducing is not None:
        assert tr[s.reward_inducing]["type"] == "sample"
    for layer in s.layers:
        assert not _in_plate(tr[layer.inducing], s.state_plate)
        for name in (layer.conditional, layer.latent):
            assert _in_plate(tr[name], s.state_plate) and not tr[name]["is_observed"]
    # every per-state latent of the program is one the structure names
    per_state = {
        n
        for n, site in tr.items()
        if site["type"] == "sample" and not site["is_observed"] and _in_plate(site, s.state_plate)
    }
    assert per_state == set(s.noisy_copies) | set(s.noisy_copies.values())
    assert s.predicts_without_mdp
    trace(seed(model, 0)).get_trace(w.features, None, None, **options)  # runs without an MDP


def test_dgpirl_structure_by_depth():
    s = structure_of(dp.models.dgpirl, layers=(4, 3, 2), input_connected=True)
    assert [layer.inducing for layer in s.layers] == ["V", "V2", "V3"]
    assert s.noisy_copies == {"D": "B", "D2": "B2", "D3": "B3"}
    assert set(s.noncentred()) == {"B", "D", "B2", "D2", "B3", "D3"}
    assert all(isinstance(r, LocScaleReparam) for r in s.noncentred().values())
    assert s.deep_gp and s.reward_inducing == "f"
    assert LatentLayer.numbered(1) == LatentLayer("V2", "B2", "D2")


def test_a_program_that_declares_nothing():
    def plain(features, mdp, demos=None):
        numpyro.sample("w", dist.Normal(0.0, 1.0))

    assert structure_of(plain) == Structure()
    assert not Structure().deep_gp and Structure().noncentred() == {}
    plain.structure = "dgpirl"
    with pytest.raises(TypeError, match="must be a Structure or a function returning one"):
        structure_of(plain)
    plain.structure = lambda **_: "dgpirl"
    with pytest.raises(TypeError, match="returned str, not a Structure"):
        structure_of(plain)


def test_paper_guide_follows_the_structure_not_the_name(world):
    """A wrapper under another name gets the paper's family: its layers are read off the
    blocks' marks (no declaration), or declared; a program whose structure declares no
    latent layers is refused at once, and one whose program has none at its first call,
    each with a message that says why."""
    w, demos = world

    def my_dgp(features, mdp, demos=None, **options):
        return dp.models.dgpirl(features, mdp, demos, **options)

    def my_maxent(features, mdp, demos=None, **options):
        return dp.models.maxent(features, mdp, demos, **options)

    read = structure_of(my_dgp, w.features, w.mdp, demos, layers=(3, 2))
    declared = dp.models.dgpirl.structure(layers=(3, 2))
    assert read.layers == declared.layers and read.reward_inducing == "f"
    assert read.state_plate == declared.state_plate and read.predicts_without_mdp
    with pytest.raises(TypeError, match="'my_maxent' has no latent layers"):
        seed(dp.inference.PaperGuide(my_maxent), 0)(w.features, w.mdp, demos)
    my_maxent.structure = dp.models.maxent.structure
    with pytest.raises(TypeError, match="'my_maxent' declares none"):
        dp.inference.PaperGuide(my_maxent)
    for declared in (False, True):
        if declared:
            my_dgp.structure = dp.models.dgpirl.structure
        _fit_and_predict(my_dgp, w, demos)


def _fit_and_predict(my_dgp, w, demos):
    guide = dp.inference.PaperGuide(my_dgp)
    res = dp.inference.fit(
        my_dgp, guide, w.features, w.mdp, demos, steps=5, optimizer=optax.adam(0.05),
        loss=dp.inference.PaperBound(), progress=False, layers=(2,),
    )  # fmt: skip
    assert np.all(np.isfinite(res.losses))
    r = dp.inference.predict_reward(res, w.features)
    assert r.shape == (w.num_states,) and np.all(np.isfinite(r))


def matern_variant(features, mdp, demos=None, **options):
    """dgpirl's sites, but a Matérn kernel in the latent layer: built from the blocks."""
    X = jnp.asarray(features)
    W = numpyro.param("W", X[::2])
    layer = LatentLayer.numbered(0)
    matern = dp.gp.ARDMatern52(1.0, jnp.ones(X.shape[1]))
    D = dp.models.latent_layer(layer, X, 2, W=W, kernel=matern, lam=50.0)
    Z = numpyro.param("Z", lambda _: jnp.zeros((W.shape[0], 2)) + jnp.arange(W.shape[0])[:, None])
    r = dp.models.reward_gp(D, Z=Z, kernel=dp.gp.ARDSquaredExponential(1.0, jnp.ones(2)))
    if mdp is not None:
        pairs = None if demos is None else demos.as_array()
        with numpyro.plate("demonstrations", 4 if pairs is None else pairs.shape[0]):
            numpyro.sample("demos", dp.MaxEntIRL(mdp, r, length=5), obs=pairs)


matern_variant.structure = dp.models.dgpirl.structure


def test_blocks_compose_a_variant_that_trains(world):
    w, demos = world
    guide = AutoNormal(matern_variant)
    res = dp.inference.fit(matern_variant, guide, w.features, w.mdp, demos, steps=5,
                           optimizer=optax.adam(0.02), progress=False)  # fmt: skip
    assert np.all(np.isfinite(res.losses))
    tr = trace(seed(matern_variant, 0)).get_trace(w.features, w.mdp, demos)
    assert {"V", "B", "D", "f", "reward", "demos"} <= set(tr)


def test_paper_guide_fits_a_variant_with_another_kernel(world):
    """PaperGuide reads the Matérn layer off the model (its exact bound is checked in
    tests/inference/test_bound.py); the fit trains and predicts on the training world."""
    w, demos = world
    res = dp.inference.fit(
        matern_variant, dp.inference.PaperGuide(matern_variant), w.features, w.mdp, demos,
        steps=20, optimizer=optax.adam(0.05), loss=dp.inference.PaperBound(), progress=False,
    )  # fmt: skip
    losses = res.best_losses
    assert np.all(np.isfinite(losses)) and losses[-1] < losses[0]
    r = dp.inference.predict_reward(res, w.features)
    assert r.shape == (w.num_states,) and np.all(np.isfinite(r))


def _plain_normal_variant(features, mdp, demos=None, **options):
    """A layer written by hand with B ~ Normal(A V^T, ...): the guide cannot read A."""
    X = jnp.asarray(features)
    W = X[::2]
    kern = dp.gp.ARDSquaredExponential(1.0, jnp.ones(X.shape[1]))
    mom = dp.gp.layer_moments(X, W, kern)
    V = numpyro.sample("V", dp.models.inducing_prior(mom.L_WW, 2))
    with numpyro.plate("states", X.shape[0], dim=-1):
        B = numpyro.sample("B", dist.Normal(mom.A @ V.T, 0.1).to_event(1))
        numpyro.sample("D", dist.Normal(B, 0.1).to_event(1))


_plain_normal_variant.structure = dp.models.dgpirl.structure


def test_paper_guide_says_what_a_layer_it_cannot_read_lacks(world):
    w, demos = world
    with pytest.raises(TypeError, match="GPConditional"):
        seed(dp.inference.PaperGuide(_plain_normal_variant), 0)(w.features, w.mdp, demos)
