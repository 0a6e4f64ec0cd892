"""A user's own reward model through run_method: every guide, every posterior, transfer.

The programs are written from the public blocks only (no Structure, no site
names of the library's internals), as a user would write them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest

import dgpirl_ppl as dp
from dgpirl_ppl import gp
from dgpirl_ppl.experiments import run_method
from dgpirl_ppl.models import inducing_states, latent_layer, observe_demonstrations, reward_gp


def matern_dgp(features, mdp, demos=None):
    """A Matérn latent layer, the reward GP input-connected, a rationality after the reward."""
    idx = inducing_states(features, demos, num=12)
    D = latent_layer(1, features, 2, inducing=idx, kernel=gp.ARDMatern52)
    r = reward_gp(jnp.concatenate([D, jnp.asarray(features)], 1), inducing=idx)
    beta = numpyro.sample("beta", dist.LogNormal(0.0, 0.5))
    observe_demonstrations(r, mdp, demos, rationality=beta)


def shrunk_linear(features, mdp, demos=None):
    """A linear reward under a (centred) Student-t prior: no layers."""
    w = numpyro.sample("w", dist.StudentT(3.0, 0.0, 1.0).expand([features.shape[1]]).to_event(1))
    r = numpyro.deterministic("reward", jnp.asarray(features) @ w)
    observe_demonstrations(r, mdp, demos)


@pytest.fixture(scope="module")
def worlds():
    w = dp.worlds.objectworld(size=5, seed=0)
    demos = w.sample_demonstrations(jax.random.PRNGKey(0), num=12, length=6)
    return w, demos, dp.worlds.objectworld(size=6, seed=1)


def test_a_deep_gp_program_gets_the_papers_family_by_default(worlds):
    w, demos, new = worlds
    rm = run_method(matern_dgp, w.features, w.mdp, demos, steps=60)
    assert rm.options["guide"] == "PaperGuide" and rm.options["lr"] == 0.05
    assert "paper_beta_loc" in rm.fit.params
    assert rm.reward.shape == (w.num_states,)
    r = rm.predict(new.features, new.mdp)
    assert r.shape == (new.num_states,) and np.all(np.isfinite(r))
    # the variational posterior, on the training world and the transfer world
    draws = rm.sample(20, seed=1, features=new.features)
    assert draws.shape == (20, new.num_states) and np.all(np.isfinite(draws))
    assert np.std(draws, axis=0).max() > 0


def test_a_program_without_layers_gets_an_autodelta(worlds):
    w, demos, new = worlds
    rm = run_method(shrunk_linear, w.features, w.mdp, demos, steps=60)
    assert rm.options["guide"] == "AutoDelta" and rm.options["lr"] == 0.02
    assert rm.predict(new.features).shape == (new.num_states,)
    with pytest.raises(ValueError, match="a point estimate has no posterior to sample"):
        rm.sample(5)


def test_autonormal_and_the_fast_posterior_on_a_users_program(worlds):
    w, demos, new = worlds
    rm = run_method(matern_dgp, w.features, w.mdp, demos, guide="autonormal", steps=60,
                    posterior="auto")  # fmt: skip
    assert rm.options["guide"] == "AutoNormal"
    for features in (None, new.features):
        draws = rm.sample(50, seed=2, features=features)
        S = w.num_states if features is None else new.num_states
        assert draws.shape == (50, S) and np.all(np.isfinite(draws))
    assert rm.posterior.info["laplace"]["sites"] == ["V", "f"]  # the layers', as dgpirl's


def test_an_autoguides_draws_on_another_world_take_its_states_from_the_model(worlds):
    """An AutoNormal fit's per-state latents (B, D) are the training world's: on another
    world, of another size or of the same size, the draws take the guide's global
    latents (V, f, beta) and the model's conditionals for the rest, so they follow
    the new world's features."""
    w, demos, new = worlds
    rm = run_method(matern_dgp, w.features, w.mdp, demos, guide="autonormal", steps=40)
    train = rm.sample(30, seed=4)
    bigger = rm.sample(30, seed=4, features=new.features)
    assert bigger.shape == (30, new.num_states) and np.all(np.isfinite(bigger))
    same_size = dp.worlds.objectworld(size=5, seed=3)
    other = rm.sample(30, seed=4, features=same_size.features)
    assert other.shape == train.shape and np.all(np.isfinite(other))
    assert not np.allclose(other, train)  # not the training world's states' values
    again = rm.sample(30, seed=4, features=w.features)  # the training world: the guide's own
    np.testing.assert_allclose(again, train)


def test_nuts_on_a_users_program(worlds):
    """posterior="nuts" from a PaperGuide fit of a user's deep-GP program: the chains
    run, and transfer draws need no internal site names."""
    w, demos, new = worlds
    rm = run_method(matern_dgp, w.features, w.mdp, demos, steps=60, posterior="nuts",
                    posterior_options=dict(num_warmup=30, num_samples=20, num_chains=2))  # fmt: skip
    draws = rm.sample(10, seed=0, features=new.features)
    assert draws.shape == (10, new.num_states) and np.all(np.isfinite(draws))
    assert rm.posterior.samples["reward"].shape == (2, 20, w.num_states)


def test_posteriors_from_a_model_and_its_data(worlds):
    """laplace_posterior and nuts_posterior take (model, features, mdp, demos) as well
    as a fit: the model is fitted first as run_method fits it."""
    w, demos, new = worlds
    post = dp.inference.laplace_posterior(shrunk_linear, w.features, w.mdp, demos)
    assert post.info["laplace"]["sites"] == ["w"] and post.info["guide"] == "AutoDelta"
    assert dp.inference.posterior_rewards(post, 7, features=new.features).shape == (7, 36)
    chains = dp.inference.nuts_posterior(
        shrunk_linear, w.features, w.mdp, demos, num_warmup=20, num_samples=10, num_chains=1,
        progress=False,
    )  # fmt: skip
    assert chains.samples["w"].shape == (1, 10, w.features.shape[1])
    with pytest.raises(TypeError, match="needs the model's data"):
        dp.inference.laplace_posterior(shrunk_linear)
    with pytest.raises(TypeError, match="a fit carries its own arguments"):
        dp.inference.laplace_posterior(post, w.features)


def test_a_latent_site_per_demonstration_fits_unpadded(worlds):
    w, demos = worlds[0], worlds[1]

    def per_demo_rationality(features, mdp, demos=None):
        wt = numpyro.sample("w", dist.Normal(jnp.zeros(features.shape[1]), 1.0).to_event(1))
        r = numpyro.deterministic("reward", jnp.asarray(features) @ wt)
        if demos is None:  # predicting the reward: no demonstrations
            return
        with numpyro.plate("demonstrations", demos.num):
            beta = numpyro.sample("beta", dist.LogNormal(0.0, 0.5))  # one per demonstration
            numpyro.factor("demos", jax.vmap(
                lambda b, d: dp.MaxEntIRL(mdp, b * r, length=demos.length).log_prob(d)
            )(beta, demos.as_array()))  # fmt: skip

    rm = run_method(per_demo_rationality, w.features, w.mdp, demos, guide="autodelta", steps=3,
                    pad_demonstrations=False, warn=False)  # fmt: skip
    assert np.shape(rm.fit.params["beta_auto_loc"]) == (demos.num,)  # 12, not the padded 128
    with pytest.raises(TypeError, match="pad_demonstrations must be True or False"):
        run_method(per_demo_rationality, w.features, w.mdp, demos, guide="autodelta",
                   pad_demonstrations=1)  # fmt: skip
