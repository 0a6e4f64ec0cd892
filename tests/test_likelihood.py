"""The MaxEnt-IRL likelihood: function, NumPyro distribution, factor."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest
from numpy.testing import assert_allclose
from numpyro.infer import Predictive
from numpyro.infer.util import log_density

import dgpirl_ppl as dp

from .mdp import reference as ref


@pytest.fixture(scope="module")
def world():
    succ, probs = ref.random_mdp(31, 10, 3, 3)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    r = jnp.asarray(np.random.default_rng(0).normal(size=10))
    sol = dp.soft_value_iteration(mdp, r)
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, sol.policy, num=7, length=5)
    return mdp, r, sol, demos


def test_log_likelihood_brute_force(world):
    mdp, r, _, demos = world
    _, _, pi = ref.soft_vi(
        ref.dense(np.asarray(mdp.successors), np.asarray(mdp.probs)), np.asarray(r), 0.9
    )
    s, a = np.asarray(demos.states), np.asarray(demos.actions)
    expected = np.log(pi[s, a]).sum()
    assert_allclose(dp.maxent_log_likelihood(mdp, r, demos, tol=1e-13), expected, rtol=1e-11)
    # The array form gives the same value; the default tolerance (1e-8) is close.
    assert_allclose(
        dp.maxent_log_likelihood(mdp, r, np.asarray(demos.as_array())), expected, rtol=1e-8
    )


def test_distribution_log_prob_and_sample(world):
    mdp, r, sol, demos = world
    d = dp.MaxEntIRL(mdp, r, length=5)
    assert d.event_shape == (5, 2) and d.batch_shape == ()
    lp = d.log_prob(demos.as_array())
    assert lp.shape == (7,)
    assert_allclose(lp.sum(), dp.maxent_log_likelihood(mdp, r, demos), rtol=1e-12)
    # Sampled trajectories: log_prob equals the likelihood of the same trajectories.
    x = d.sample(jax.random.PRNGKey(1), (3, 4))
    assert x.shape == (3, 4, 5, 2)
    assert bool(jnp.all(d.support(x)))
    flat = x.reshape(12, 5, 2)
    assert_allclose(
        d.log_prob(x).sum(), dp.maxent_log_likelihood(mdp, r, np.asarray(flat)), rtol=1e-12
    )


def test_sampled_action_frequencies_match_policy(world):
    mdp, r, sol, _ = world
    x = np.asarray(dp.MaxEntIRL(mdp, r, length=4).sample(jax.random.PRNGKey(2), (5000,)))
    counts = np.zeros((10, 3))
    np.add.at(counts, (x[..., 0].ravel(), x[..., 1].ravel()), 1)
    n = counts.sum(1, keepdims=True)
    pi = np.asarray(sol.policy)
    assert np.all(np.abs(counts / n - pi) <= 5 * np.sqrt(pi * (1 - pi) / n) + 1e-12)


def _model(mdp, T, N, demos=None):
    w = numpyro.sample("w", dist.Normal(0.0, 1.0).expand([mdp.num_states]).to_event(1))
    numpyro.deterministic("reward", w)
    with numpyro.plate("demonstrations", N):
        numpyro.sample("demos", dp.MaxEntIRL(mdp, w, length=T), obs=demos)


def test_in_a_numpyro_model(world):
    mdp, r, _, demos = world
    obs = demos.as_array()
    lp, trace = log_density(_model, (mdp, 5, 7), {"demos": obs}, {"w": r})
    prior = dist.Normal(0.0, 1.0).log_prob(r).sum()
    assert_allclose(lp, prior + dp.maxent_log_likelihood(mdp, r, demos), rtol=1e-10)
    assert trace["demos"]["fn"].log_prob(obs).shape == (7,)
    pred = Predictive(_model, num_samples=4)(jax.random.PRNGKey(0), mdp, 5, 7)
    assert pred["demos"].shape == (4, 7, 5, 2) and pred["reward"].shape == (4, 10)
    # The gradient of the joint flows through the likelihood.
    g = jax.grad(lambda w: log_density(_model, (mdp, 5, 7), {"demos": obs}, {"w": w})[0])(r)
    assert bool(jnp.all(jnp.isfinite(g)))


def test_factor_helper(world):
    mdp, r, _, demos = world

    def model():
        numpyro.sample("w", dist.Normal(0, 1).expand([10]).to_event(1))
        dp.maxent_irl_factor("demos", mdp, r, demos)

    tr = numpyro.handlers.trace(numpyro.handlers.seed(model, 0)).get_trace()
    assert_allclose(tr["demos"]["fn"].log_factor, dp.maxent_log_likelihood(mdp, r, demos))


def test_bad_input(world):
    mdp, r, _, demos = world
    with pytest.raises(ValueError, match="length must be a positive integer"):
        dp.MaxEntIRL(mdp, r, length=0)
    with pytest.raises(ValueError, match="reward must have shape"):
        dp.MaxEntIRL(mdp, r[:3], length=2)
    with pytest.raises(ValueError, match="demos visit state 12, outside the MDP's 10 states"):
        dp.maxent_log_likelihood(mdp, r, dp.Demonstrations([[12]], [[0]]))
    with pytest.raises(ValueError, match=r"value must have shape \(\.\.\., T, 2\)"):
        dp.MaxEntIRL(mdp, r, length=2).log_prob(jnp.zeros((3, 2, 3), int))
    with pytest.raises(ValueError, match="tol must be positive"):
        dp.MaxEntIRL(mdp, r, length=2, tol=0.0)
    with pytest.raises(ValueError, match="max_iter must be >= 1"):
        dp.MaxEntIRL(mdp, r, length=2, max_iter=0)


def test_distribution_solves_on_first_use(world, monkeypatch):
    """Building the distribution plans nothing (tracing a model for its parameters
    stays cheap); the first score solves once, and a solve inside ``jit`` is not
    kept on the object (no tracer outlives the trace)."""
    from dgpirl_ppl import likelihood

    mdp, r, _, demos = world
    expected = dp.maxent_log_likelihood(mdp, r, demos, tol=1e-10)
    calls = []
    solve = likelihood.soft_value_iteration

    def counting(*args, **kwargs):
        calls.append(1)
        return solve(*args, **kwargs)

    monkeypatch.setattr(likelihood, "soft_value_iteration", counting)
    d = dp.MaxEntIRL(mdp, r, length=5, tol=1e-10)
    assert calls == []
    pairs = demos.as_array()
    inside = jax.jit(lambda x: d.log_prob(x).sum())(pairs)
    assert len(calls) == 1
    assert_allclose(inside, expected, rtol=1e-12)
    assert_allclose(d.log_prob(pairs).sum(), expected, rtol=1e-12)  # eager: a concrete solve
    d.sample(jax.random.PRNGKey(0), (2,))
    assert len(calls) == 2  # the eager solve was kept for the sample
    # A pytree round trip (vmap, jit arguments) keeps the reward and the options.
    leaves, tree = jax.tree_util.tree_flatten(d)
    again = jax.tree_util.tree_unflatten(tree, leaves)
    assert again.tol == 1e-10 and again.length == 5
    assert_allclose(again.log_prob(pairs).sum(), expected, rtol=1e-12)
    batched = jax.vmap(lambda rr: dp.MaxEntIRL(mdp, rr, length=5).log_prob(pairs).sum())
    assert_allclose(batched(jnp.stack([r, 2 * r]))[0], expected, rtol=1e-7)
