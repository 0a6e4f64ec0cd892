"""NUTS and Laplace against the exact posterior of a two-weight linear-reward MaxEnt model.

The posterior p(w | demos) of ``r = X w`` with ``w ~ N(0, I_2)`` is computed on
a 2-D grid (log prior + MaxEnt-IRL log-likelihood at every grid point, then
normalised); its mean and standard deviation are the references.
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest

import dgpirl_ppl as dp
from dgpirl_ppl.inference.posteriors.mcmc import (
    LaplaceResult,
    MCMCResult,
    laplace,
    resolve_chain_method,
    run_nuts,
)
from dgpirl_ppl.worlds import gridworld

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    import arviz as az

TRUE_W = np.array([2.0, -1.0])


def linear_model(features, mdp, demos=None, *, num_demos=None, length=None):
    """MaxEnt IRL with a linear reward r = X w, w ~ N(0, I)."""
    X = jnp.asarray(features)
    w = numpyro.sample("w", dist.Normal(0.0, 1.0).expand([X.shape[1]]).to_event(1))
    r = numpyro.deterministic("reward", X @ w)
    pairs, N, T = None, num_demos, length
    if demos is not None:
        pairs = demos.as_array() if isinstance(demos, dp.Demonstrations) else jnp.asarray(demos)
        N, T = pairs.shape[:2]
    with numpyro.plate("demonstrations", N):
        numpyro.sample("demos", dp.MaxEntIRL(mdp, r, length=T), obs=pairs)


@functools.cache
def problem():
    """A 4x4 grid (16 states), centred coordinate features, 6 demonstrations of 8 steps."""
    world = gridworld(4, determinism=0.8)
    y, x = np.divmod(np.arange(16), 4)
    features = np.stack([x, y], axis=1) / 3.0 - 0.5
    policy = dp.soft_value_iteration(world.mdp, features @ TRUE_W).policy
    demos = dp.sample_demonstrations(jax.random.PRNGKey(1), world.mdp, policy, num=6, length=8)
    return features, world.mdp, demos


def _grid_moments(log_post, lo, hi, n):
    axes = [np.linspace(lo[i], hi[i], n) for i in range(2)]
    W = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    lp = np.asarray(jax.jit(lambda W: jax.lax.map(log_post, W))(jnp.asarray(W)))
    p = np.exp(lp - lp.max())
    p /= p.sum()
    mean = p @ W
    sd = np.sqrt(p @ (W - mean) ** 2)
    edge = p.reshape(n, n)
    edge_mass = edge[[0, -1], :].sum() + edge[:, [0, -1]].sum()
    return mean, sd, edge_mass


@functools.cache
def exact_posterior():
    """(mean (2,), sd (2,)) of p(w | demos) by quadrature on a 2-D grid."""
    X, mdp, demos = problem()
    Xj = jnp.asarray(X)

    def log_post(w):
        return -0.5 * w @ w + dp.maxent_log_likelihood(mdp, Xj @ w, demos)

    mean, sd, _ = _grid_moments(log_post, [-6, -6], [6, 6], 41)
    # Refine on a fine grid over +-8 sd: the mass at its edges is negligible.
    mean, sd, edge = _grid_moments(log_post, mean - 8 * sd, mean + 8 * sd, 121)
    assert edge < 1e-7
    return mean, sd


@functools.cache
def nuts_result() -> MCMCResult:
    X, mdp, demos = problem()
    return run_nuts(
        linear_model, X, mdp, demos, num_warmup=300, num_samples=500, num_chains=2, progress=False
    )


@functools.cache
def laplace_result() -> LaplaceResult:
    X, mdp, demos = problem()
    return laplace(linear_model, X, mdp, demos, num_samples=500, progress=False)


def test_nuts_matches_the_exact_posterior():
    mean, sd = exact_posterior()
    res = nuts_result()
    assert res.chain_method == resolve_chain_method("auto", 2)
    assert res.samples["w"].shape == (2, 500, 2) and res.samples["reward"].shape == (2, 500, 16)
    assert {"diverging", "energy", "num_steps", "accept_prob"} <= set(res.extra_fields)
    assert not res.extra_fields["diverging"].any()
    post = az.convert_to_dataset({"w": res.samples["w"]})
    mcse_mean = az.mcse(post, method="mean")["w"].values
    mcse_sd = az.mcse(post, method="sd")["w"].values
    flat = res.samples["w"].reshape(-1, 2)
    # Within 4 Monte Carlo standard errors (ArviZ's ESS-based MCSE).
    assert np.all(np.abs(flat.mean(0) - mean) < 4 * mcse_mean), (flat.mean(0), mean, mcse_mean)
    assert np.all(np.abs(flat.std(0) - sd) < 4 * mcse_sd), (flat.std(0), sd, mcse_sd)
    assert np.all(az.rhat(post)["w"].values < 1.05)
    # The posterior concentrates near the true weights (the data are informative).
    assert np.all(np.abs(mean - TRUE_W) < 3 * sd)


def test_mcmc_result_reads_like_numpyro(capsys):
    res = nuts_result()
    flat, grouped = res.get_samples(), res.get_samples(group_by_chain=True)
    ref_flat = res.mcmc.get_samples()
    ref_grouped = res.mcmc.get_samples(group_by_chain=True)
    assert set(flat) == set(grouped) == set(ref_flat) >= {"w", "reward"}
    for k in flat:
        np.testing.assert_array_equal(flat[k], np.asarray(ref_flat[k]))
        np.testing.assert_array_equal(grouped[k], np.asarray(ref_grouped[k]))
    assert flat["w"].shape == (1000, 2) and grouped["reward"].shape == (2, 500, 16)
    np.testing.assert_array_equal(res["w"], flat["w"])
    with pytest.raises(KeyError, match="no site 'v'; the sites are"):
        res["v"]
    res.print_summary(prob=0.8)
    out = capsys.readouterr().out
    assert "w[0]" in out and "r_hat" in out and "10.0%" in out and "reward" not in out


def test_laplace_is_close_to_the_exact_posterior():
    mean, sd = exact_posterior()
    res = laplace_result()
    assert res.fit.converged and res.samples["reward"].shape == (500, 16)
    loc = np.asarray(res.posterior.loc)
    lap_sd = np.sqrt(np.diag(np.asarray(res.posterior.covariance_matrix)))
    # The MAP is within 0.25 posterior sd of the mean (here it is 0.18 sd off: the
    # posterior is a little skewed) and the curvature gives the sd within 10%.
    assert np.all(np.abs(loc - mean) < 0.25 * sd), (loc, mean, sd)
    assert np.all(np.abs(lap_sd / sd - 1) < 0.10), (lap_sd, sd)
    # The draws follow the Gaussian; the reward is recomputed from them.
    X = problem()[0]
    np.testing.assert_allclose(res.samples["reward"], res.samples["w"] @ X.T, atol=1e-12)
    assert np.all(np.abs(res.samples["w"].mean(0) - loc) < 4 * lap_sd / np.sqrt(500))


def test_chain_method_auto():
    devices = jax.local_device_count()
    assert resolve_chain_method("auto", 1) == "parallel"
    expected = "sequential" if jax.default_backend() == "cpu" else "vectorized"
    assert resolve_chain_method("auto", devices + 1) == expected
    assert resolve_chain_method("sequential", 4) == "sequential"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(num_chains=0), "num_chains must be an integer >= 1"),
        (dict(num_samples=0), "num_samples must be an integer >= 1"),
        (dict(num_warmup=-1), "num_warmup must be an integer >= 0"),
        (dict(target_accept=1.5), r"target_accept must lie in \(0, 1\)"),
        (dict(chain_method="threads"), "chain_method must be one of"),
    ],
)
def test_bad_input(kwargs, message):
    X, mdp, demos = problem()
    with pytest.raises(ValueError, match=message):
        run_nuts(linear_model, X, mdp, demos, progress=False, **kwargs)


def test_laplace_bad_input():
    X, mdp, demos = problem()
    with pytest.raises(ValueError, match="num_samples must be an integer >= 1"):
        laplace(linear_model, X, mdp, demos, num_samples=0)


@pytest.mark.slow
def test_nuts_on_dgpirl_noncentres_b_and_d():
    """run_nuts's default reparam makes B and D deterministic functions of unit normals."""
    import dgpirl_ppl as dp

    w = dp.worlds.gridworld(3, features=np.random.default_rng(0).normal(size=(9, 2)))
    demos = dp.sample_demonstrations(
        jax.random.PRNGKey(0), w.mdp, w.soft_solution.policy, num=3, length=3
    )
    res = dp.inference.run_nuts(
        dp.models.dgpirl, w.features, w.mdp, demos, num_warmup=15, num_samples=10, num_chains=1,
        progress=False, layers=(1,), inducing=np.arange(0, 9, 2),
    )  # fmt: skip
    assert "B_decentered" in res.samples and "D_decentered" in res.samples
    assert res.samples["reward"].shape == (1, 10, 9)
    assert np.all(np.isfinite(res.samples["reward"]))


def test_run_nuts_rejects_unknown_reparam():
    import dgpirl_ppl as dp

    w = dp.worlds.gridworld(3)
    with pytest.raises(ValueError, match="reparam must be"):
        dp.inference.run_nuts(dp.models.dgpirl, w.features, w.mdp, None, reparam="yes")
