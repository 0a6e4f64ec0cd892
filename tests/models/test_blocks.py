"""A reward model written from the public blocks is a first-class model.

``dgpirl`` itself is the blocks; a user's copy of it from the blocks alone is
the same model to the bit (its bound, its fit, its transfer); a program made of
blocks needs no Structure; every latent site, before or after the reward, gets
PaperGuide's point mass; autoguides and NUTS start where PaperGuide starts; and
the fits of ``dgpirl`` recorded before it was rewritten from the blocks
(``tests/data/dgpirl_before_blocks.npz``) stay.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from numpyro.handlers import seed, substitute, trace
from numpyro.infer.autoguide import AutoDelta, AutoNormal

import dgpirl_ppl as dp
from dgpirl_ppl import gp
from dgpirl_ppl.inference import PaperBound, PaperGuide, bound_terms, fit, predict_reward
from dgpirl_ppl.inference.engine.initialization import init_to_declared
from dgpirl_ppl.models import (
    frozen_param,
    inducing_states,
    latent_layer,
    observe_demonstrations,
    reward_gp,
    structure_of,
)
from dgpirl_ppl.models.setup import latent_init

DATA = Path(__file__).resolve().parents[1] / "data" / "dgpirl_before_blocks.npz"


@pytest.fixture(scope="module")
def world():
    w = dp.worlds.objectworld(size=6, seed=0)
    demos = w.sample_demonstrations(jax.random.PRNGKey(0), num=8, length=6)
    return w, demos, dp.worlds.objectworld(size=5, seed=1)


def my_dgpirl(features, mdp, demos=None):
    """dgpirl(layers=(3, 2), input_connected=True), written from the public blocks
    (on two latent layers dgpirl holds the reward GP's Z at its start)."""
    idx = inducing_states(features, demos)
    D = latent_layer(1, features, 3, inducing=idx)
    D2 = latent_layer(2, D, 2, inducing=idx)
    r = reward_gp(jnp.concatenate([D2, jnp.asarray(features)], 1), inducing=idx,
                  learn_inducing=False)  # fmt: skip
    observe_demonstrations(r, mdp, demos)


ADAM = dict(optimizer=optax.adam(0.05), loss=PaperBound(), progress=False)


def test_a_users_copy_of_dgpirl_is_dgpirl(world):
    """The bound at the start to 1e-10 and the fitted reward to 1e-8, on the
    training world and on a transfer world of another size (float64)."""
    w, demos, new = world
    args = (w.features, w.mdp, demos)
    built_in = fit(dp.models.dgpirl, PaperGuide(dp.models.dgpirl), *args, steps=30,
                   layers=(3, 2), input_connected=True, **ADAM)  # fmt: skip
    mine = fit(my_dgpirl, PaperGuide(my_dgpirl), *args, steps=30, **ADAM)
    assert set(mine.params) == set(built_in.params)
    assert_allclose(mine.losses[0][0], built_in.losses[0][0], rtol=1e-10)
    for features in (w.features, new.features):
        assert_allclose(
            predict_reward(mine, features), predict_reward(built_in, features), atol=1e-8
        )
    # the bound's terms, site by site, at the built-in's fitted parameters
    params = {k: jnp.asarray(v) for k, v in built_in.params.items()}
    key = jax.random.PRNGKey(0)
    ours = bound_terms(key, params, my_dgpirl, PaperGuide(my_dgpirl), *args)
    theirs = bound_terms(key, params, dp.models.dgpirl, PaperGuide(dp.models.dgpirl), *args,
                         layers=(3, 2), input_connected=True)  # fmt: skip
    assert list(ours) == list(theirs)
    for name in theirs:
        assert_allclose(ours[name], theirs[name], rtol=1e-10, atol=1e-10, err_msg=name)


def matern_by_hand(features, mdp, demos=None, *, inducing, num_demos=8, length=6):
    """The Matérn-5/2 DGP-IRL as written before the blocks' defaults (notebook 02's
    earlier version): every default computed and frozen by hand (lazily, so that a
    transfer world reuses the training values), the demonstrations' site written
    out, and the layer declared in a Structure."""
    X = jnp.asarray(features)
    D0 = latent_init(np.asarray(features), 2, 0)  # the PCA start
    H0 = np.concatenate([D0, np.asarray(features)], 1)
    lat = gp.default_hyperparameters(X)
    rew = gp.default_hyperparameters(jnp.asarray(H0))
    kernel = gp.ARDMatern52(frozen_param("kernel_variance_default", lambda _: lat.variance),
                            frozen_param("kernel_inv_lengthscales_default",
                                         lambda _: lat.inv_lengthscales))  # fmt: skip
    D = latent_layer(dp.models.LatentLayer("V", "B", "D"), X, 2,
                     W=frozen_param("W", lambda _: X[jnp.asarray(inducing)]), kernel=kernel,
                     lam=frozen_param("lambda_default", lambda _: jnp.asarray(50.0 / D0.var())),
                     init=lambda: D0[inducing].T)  # fmt: skip
    Z = numpyro.param("Z", lambda _: jnp.asarray(H0[inducing]))
    r = reward_gp(jnp.concatenate([D, X], 1), Z=Z, kernel=gp.ARDSquaredExponential(
        frozen_param("reward_kernel_variance_default", lambda _: rew.variance),
        frozen_param("reward_kernel_inv_lengthscales_default", lambda _: rew.inv_lengthscales)))  # fmt: skip
    pairs = None if demos is None else demos.as_array()
    n, T = (num_demos, length) if pairs is None else pairs.shape[:2]
    with numpyro.plate("demonstrations", n):
        numpyro.sample("demos", dp.MaxEntIRL(mdp, r, length=T), obs=pairs)


matern_by_hand.structure = dp.models.Structure(
    layers=(dp.models.LatentLayer("V", "B", "D"),), reward_inducing="f"
)


def matern_from_blocks(features, mdp, demos=None):
    idx = inducing_states(features, demos)
    D = latent_layer(1, features, 2, inducing=idx, kernel=gp.ARDMatern52)
    r = reward_gp(jnp.concatenate([D, jnp.asarray(features)], 1), inducing=idx, noise=False)
    observe_demonstrations(r, mdp, demos)


def test_a_variant_written_by_hand_is_the_blocks_variant(world):
    """The blocks' defaults are the choices a by-hand program makes (the inducing
    states, the kernels' data-driven values, lambda, the PCA starts of v~ and Z):
    the bound at the start to 1e-10, the fitted reward to 1e-8, on the training
    world and on a transfer world, where the hand-written unobserved MaxEntIRL
    site is the demonstrations' to PaperGuide, not a discrete latent."""
    w, demos, new = world
    args = (w.features, w.mdp, demos)
    idx = np.asarray(inducing_states(w.features, demos))
    hand = fit(matern_by_hand, PaperGuide(matern_by_hand), *args, steps=10, inducing=idx, **ADAM)
    blocks = fit(matern_from_blocks, PaperGuide(matern_from_blocks), *args, steps=10, **ADAM)
    assert_allclose(blocks.losses[0][0], hand.losses[0][0], rtol=1e-10)
    for world_ in (w, new):  # the hand-written site needs an MDP to be run at all
        assert_allclose(
            predict_reward(blocks, world_.features),
            predict_reward(hand, world_.features, world_.mdp, inducing=idx),
            atol=1e-8,
        )


#: The deep stacks' records were made when every stack fitted the reward GP's Z.
CONFIGS = {
    "default": {},
    "deep": {"layers": (3, 2), "learn_reward_inducing": True},
    "ic": {"layers": (2,), "input_connected": True},
    "learned": {"learn_kernel": True, "learn_lambda": True},
    "pad": {"inducing_size": 40, "num_inducing": 20},
    "deep3": {"layers": (3, 2, 2), "input_connected": True, "latent_lengthscale_factor": 5.0,
              "learn_reward_inducing": True},
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_dgpirl_keeps_the_fits_it_had_before_the_blocks(world, name):
    """Recorded with dgpirl as it was before it was written from the blocks (40 Adam
    steps at 0.05 from the start, PaperGuide + PaperBound): the bound at the start
    to 1e-10, the first steps to 1e-8 (a fit amplifies roundoff later on)."""
    w, demos, _ = world
    ref = np.load(DATA)
    res = fit(dp.models.dgpirl, PaperGuide(dp.models.dgpirl), w.features, w.mdp, demos,
              steps=5, **ADAM, **CONFIGS[name])  # fmt: skip
    before = ref[f"{name}_losses"]
    assert_allclose(res.losses[0][0], before[0], rtol=1e-10)
    assert_allclose(res.losses[0], before[:5], rtol=1e-8)


def test_structure_is_read_from_the_blocks(world):
    w, demos, _ = world
    s = structure_of(my_dgpirl, w.features, w.mdp, demos)
    assert [layer.inducing for layer in s.layers] == ["V", "V2"]
    assert s.noisy_copies == {"D": "B", "D2": "B2"}
    assert s.reward_inducing == "f" and s.reward == "reward" and s.predicts_without_mdp
    assert structure_of(my_dgpirl) == dp.models.Structure()  # no arguments: nothing to read


def test_blocks_defaults_are_dgpirls(world):
    """The parameters a program of blocks creates are dgpirl's data-driven values,
    computed here independently: W = X at the inducing states, the authors' kernel
    defaults, lambda = 50 / var(PCA start), Z the reward inputs' PCA start there."""
    w, demos, _ = world
    X = np.asarray(w.features, np.float64)

    def one_layer(features, mdp, demos=None):
        idx = inducing_states(features, demos, num=12, seed=3)
        D = latent_layer(1, features, 2, inducing=idx)
        observe_demonstrations(reward_gp(D, inducing=idx), mdp, demos)

    starts = dp.models.starts_run(one_layer, w.features, w.mdp, demos)
    idx = np.asarray(inducing_states(w.features, demos, num=12, seed=3))
    D0 = latent_init(X, 2, 0)
    p = starts.params
    assert_array_equal(p["W"], X[idx])
    defaults = gp.default_hyperparameters(jnp.asarray(X))
    assert_allclose(p["kernel_inv_lengthscales_default"], defaults.inv_lengthscales)
    assert_allclose(p["kernel_variance_default"], defaults.variance)
    assert_allclose(p["lambda_default"], 50.0 / np.var(D0), rtol=1e-12)
    assert_array_equal(p["Z"], D0[idx])
    assert_allclose(starts.values["V"], D0[idx].T)
    assert_allclose(starts.values["D"], D0)
    assert {"W", "lambda_default", "kernel_variance_default"} <= starts.frozen
    assert "Z" not in starts.frozen  # learned, as dgpirl's


@pytest.mark.parametrize(
    "options, learned",
    [({}, True), (dict(layers=(3, 2)), False), (dict(layers=(3, 2), learn_reward_inducing=True), True),
     (dict(learn_reward_inducing=False), False)],
)  # fmt: skip
def test_dgpirl_fits_the_reward_gps_inducing_inputs_on_one_latent_layer_only(
    world, options, learned
):
    w, demos, _ = world
    starts = dp.models.starts_run(dp.models.dgpirl, w.features, w.mdp, demos, **options)
    assert ("Z" in starts.frozen) is not learned
    res = fit(dp.models.dgpirl, PaperGuide(dp.models.dgpirl), w.features, w.mdp, demos,
              steps=3, **options, **ADAM)  # fmt: skip
    moved = not np.array_equal(res.params["Z"], starts.params["Z"])
    assert moved is learned


def test_a_bad_learn_reward_inducing_is_refused(world):
    w, demos, _ = world
    with pytest.raises(ValueError, match="learn_reward_inducing"):
        dp.models.starts_run(dp.models.dgpirl, w.features, w.mdp, demos, learn_reward_inducing="no")


def test_a_raw_trace_creates_the_parameters_a_fit_creates(world):
    """dgpirl creates its parameters at its starts however it is run: a plain trace
    (prior draws of V, B, D) gives the parameters PaperGuide's fit starts from."""
    w, demos, _ = world
    tr = trace(seed(dp.models.dgpirl, 7)).get_trace(w.features, w.mdp, demos, layers=(3, 2))
    res = fit(dp.models.dgpirl, PaperGuide(dp.models.dgpirl), w.features, w.mdp, demos,
              steps=1, layers=(3, 2), **ADAM)  # fmt: skip
    for name in ("W", "layer2_kernel_inv_lengthscales_default", "layer2_lambda_default"):
        assert_array_equal(tr[name]["value"], res.params[name])


def matern_stack(features, mdp, demos=None):
    """Three layers, a different kernel in each, and a learned rationality after the
    reward: the blocks with their defaults, no Structure."""
    idx = inducing_states(features, demos, num=16)
    D = latent_layer(1, features, 2, inducing=idx, kernel=gp.ARDMatern52)
    D2 = latent_layer(2, D, 2, inducing=idx)
    D3 = latent_layer(3, D2, 2, inducing=idx, kernel=gp.ARDMatern52, lam="learned")
    r = reward_gp(D3, inducing=idx, kernel=gp.ARDMatern52)
    beta = numpyro.sample("beta", dist.LogNormal(0.0, 1.0))
    observe_demonstrations(r, mdp, demos, rationality=beta)


def test_paper_guide_fits_a_stack_with_a_site_after_the_reward(world):
    """PaperGuide runs the whole program: beta, sampled after the reward, gets a
    point mass started at its prior's median; the bound is finite and falls; the
    fit predicts on a world of another size."""
    w, demos, new = world
    guide = PaperGuide(matern_stack)
    res = fit(matern_stack, guide, w.features, w.mdp, demos, steps=40, **ADAM)
    assert res.losses[0][-1] < res.losses[0][0]
    assert "paper_beta_loc" in res.params and "paper_layer3_lambda_loc" in res.params
    terms = bound_terms(jax.random.PRNGKey(0), {k: jnp.asarray(v) for k, v in res.params.items()},
                        matern_stack, guide, w.features, w.mdp, demos)  # fmt: skip
    assert list(terms) == ["V", "B", "D", "V2", "B2", "D2", "layer3_lambda", "V3", "B3", "D3",
                           "f", "beta", "demos"]  # fmt: skip
    r = predict_reward(res, new.features)
    assert r.shape == (new.num_states,) and np.all(np.isfinite(r))
    # beta starts at its prior median, 1
    start = fit(matern_stack, PaperGuide(matern_stack), w.features, w.mdp, demos, steps=1,
                optimizer=optax.sgd(0.0), loss=PaperBound(), progress=False)  # fmt: skip
    assert_allclose(start.params["paper_beta_loc"], 1.0)


def test_a_site_with_integer_prior_parameters_gets_a_floating_start(world):
    """``dist.Normal(0, 1)`` keeps integer parameters; its point mass (and any
    scheme's start) is a float, so the fit differentiates it (it raised a
    TypeError in jax.grad: an int64 parameter)."""
    w, demos, _ = world

    def shifted(features, mdp, demos=None):
        idx = inducing_states(features, demos, num=8)
        r = reward_gp(latent_layer(1, features, 2, inducing=idx), inducing=idx)
        bias = numpyro.sample("bias", dist.Normal(0, 1))
        observe_demonstrations(r + bias, mdp, demos)

    assert dp.models.starts_run(shifted, w.features, w.mdp, demos).values["bias"].dtype == (
        jnp.float64
    )
    res = fit(shifted, PaperGuide(shifted), w.features, w.mdp, demos, steps=3, **ADAM)
    assert res.params["paper_bias_loc"].dtype == np.float64
    assert np.all(np.isfinite(res.losses[0]))


def test_a_site_paper_guide_cannot_give_a_point_mass_is_named(world):
    w, demos, _ = world

    def with_a_switch(features, mdp, demos=None):
        idx = inducing_states(features, demos, num=8)
        r = reward_gp(latent_layer(1, features, 2, inducing=idx), inducing=idx)
        k = numpyro.sample("switch", dist.Bernoulli(0.5))
        observe_demonstrations(r * (1.0 + k), mdp, demos)

    with pytest.raises(TypeError, match="discrete site 'switch'"):
        seed(PaperGuide(with_a_switch), 0)(w.features, w.mdp, demos)


def test_autoguides_start_where_paper_guide_starts(world):
    """fit gives an autoguide left at NumPyro's default strategy init_to_declared on a
    model with declared starts: AutoDelta's V, B and D start at the PCA start."""
    w, demos, _ = world
    X = np.asarray(w.features, np.float64)
    guide = AutoDelta(my_dgpirl)
    res = fit(my_dgpirl, guide, w.features, w.mdp, demos, steps=1, optimizer=optax.sgd(0.0),
              progress=False)  # fmt: skip
    assert guide.init_loc_fn is init_to_declared
    idx = np.asarray(inducing_states(w.features, demos))
    D0 = latent_init(X, 3, 0)
    assert_allclose(res.params["D_auto_loc"], D0, rtol=1e-12)
    assert_allclose(res.params["V_auto_loc"], D0[idx].T, rtol=1e-12)
    assert_allclose(res.params["D2_auto_loc"], latent_init(D0, 2, 1), rtol=1e-10)
    # the model's parameters are those PaperGuide's fit creates
    paper = fit(my_dgpirl, PaperGuide(my_dgpirl), w.features, w.mdp, demos, steps=1,
                optimizer=optax.sgd(0.0), loss=PaperBound(), progress=False)  # fmt: skip
    for name in ("Z", "layer2_W", "reward_kernel_inv_lengthscales_default"):
        assert_array_equal(res.params[name], paper.params[name])
    # AutoNormal trains from there and predicts on the training world
    normal = fit(my_dgpirl, AutoNormal(my_dgpirl), w.features, w.mdp, demos, steps=30,
                 optimizer=optax.adam(0.02), progress=False)  # fmt: skip
    assert np.all(np.isfinite(normal.losses))
    assert np.all(np.isfinite(predict_reward(normal, w.features)))


def test_init_to_declared_falls_back_for_other_sites(world):
    w, demos, _ = world
    from numpyro.infer.util import initialize_model

    info = initialize_model(jax.random.PRNGKey(0), matern_stack,
                            model_args=(w.features, w.mdp, demos),
                            init_strategy=init_to_declared)[0]  # fmt: skip
    z = info.z
    assert np.all(np.isfinite(np.asarray(z["beta"])))
    assert_allclose(z["D"], latent_init(np.asarray(w.features, np.float64), 2, 0))


def test_frozen_param_is_kept_out_of_the_optimiser(world):
    """frozen_param: the value it was created with, whatever the optimiser's momentum
    or weight decay would do."""
    w, demos, _ = world

    def linear(features, mdp, demos=None):
        scale = frozen_param("scale", lambda _key: jnp.asarray(2.0))
        wts = numpyro.sample("w", dist.Normal(0.0, 1.0).expand([features.shape[1]]).to_event(1))
        r = numpyro.deterministic("reward", scale * (jnp.asarray(features) @ wts))
        observe_demonstrations(r, mdp, demos)

    res = fit(linear, AutoDelta(linear), w.features, w.mdp, demos, steps=20,
              optimizer=optax.adamw(0.1, weight_decay=0.5), progress=False)  # fmt: skip
    assert float(res.params["scale"]) == 2.0


def test_block_arguments_are_checked(world):
    w, demos, _ = world
    idx = inducing_states(w.features, demos)
    cases = [
        (dict(sites=0, inputs=w.features, width=2, inducing=idx), "layer number k >= 1"),
        (dict(sites=1, inputs=w.features, width=0, inducing=idx), "width must be"),
        (dict(sites=1, inputs=w.features, width=2), "exactly one of inducing"),
        (dict(sites=1, inputs=w.features, width=2, inducing=idx, W=w.features[:3]),
         "exactly one of inducing"),
        (dict(sites=1, inputs=w.features, width=2, inducing=idx, lam="big"), "lam must be"),
        (dict(sites=1, inputs=w.features, width=2, inducing=idx, init="zeros"), "init must be"),
        (dict(sites=1, inputs=w.features[:, 0], width=2, inducing=idx), r"shape \(S, d\)"),
    ]  # fmt: skip
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            seed(latent_layer, 0)(**kwargs)
    with pytest.raises(ValueError, match="exactly one of inducing"):
        seed(reward_gp, 0)(w.features)
    with pytest.raises(TypeError, match="kernel must be"):
        seed(reward_gp, 0)(w.features, inducing=idx, kernel="matern")
    with pytest.raises(ValueError, match="rationality must be positive"):
        observe_demonstrations(jnp.zeros(w.num_states), w.mdp, demos, rationality=-1.0)
    with pytest.raises(ValueError, match="num must be a positive integer"):
        inducing_states(w.features, demos, num=0)


def test_explicit_inducing_inputs_start_at_their_pca_coordinates(world):
    """With W given, ṽ starts at W's coordinates on the inputs' principal axes: at the
    inducing states themselves those are the PCA start's rows there."""
    w, demos, _ = world
    X = np.asarray(w.features, np.float64)
    idx = np.arange(0, w.num_states, 3)

    def given_W(features, mdp, demos=None):
        D = latent_layer(1, features, 2, W=jnp.asarray(X[idx]))
        observe_demonstrations(reward_gp(D, Z=jnp.zeros((4, 2))), mdp, demos)

    starts = dp.models.starts_run(given_W, w.features, w.mdp, demos)
    # least squares of the PCA start on the features is exact for the first
    # components (they are linear in the standardised features)
    assert_allclose(starts.values["V"], latent_init(X, 2, 0)[idx].T, atol=1e-10)
    params = substitute(given_W, data=starts.params)
    assert trace(seed(params, 0)).get_trace(w.features, w.mdp, demos)["V"]["value"].shape == (
        2,
        len(idx),
    )


def test_inducing_inputs_computed_from_each_worlds_features_are_refused_on_transfer(world):
    """W (or Z) computed anew from another world's inputs does not match the fitted V
    (or f): a ValueError that says how to keep them, where JAX's was a shape error
    in a matrix product; kept with frozen_param, the same program transfers."""
    w, demos, other = world

    def fresh(features, mdp, demos=None):
        X = jnp.asarray(features)
        observe_demonstrations(reward_gp(latent_layer(1, X, 2, W=X[::3]), Z=X[::4, :2]),
                               mdp, demos)  # fmt: skip

    def kept(features, mdp, demos=None):
        X = jnp.asarray(features)
        W = frozen_param("my_W", lambda _key: X[::3])
        Z = frozen_param("my_Z", lambda _key: X[::4, :2])
        observe_demonstrations(reward_gp(latent_layer(1, X, 2, W=W), Z=Z), mdp, demos)

    for model in (fresh, kept):
        res = fit(model, PaperGuide(model), w.features, w.mdp, demos, steps=2, **ADAM)
        assert predict_reward(res, w.features).shape == (w.num_states,)
        if model is fresh:
            with pytest.raises(ValueError, match="site 'V' holds 12 inducing outputs, but W has 9"):
                predict_reward(res, other.features)
        else:
            r = predict_reward(res, other.features)
            assert r.shape == (other.num_states,) and bool(jnp.all(jnp.isfinite(r)))
