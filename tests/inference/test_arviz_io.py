"""to_inference_data: groups and dims from NUTS, Laplace, SVI and plain samples; summary and LOO."""

from __future__ import annotations

import functools
import warnings

import jax.numpy as jnp
import numpy as np
import optax
import pytest
from numpy.testing import assert_allclose
from numpyro.infer.autoguide import AutoNormal

import dgpirl_ppl as dp
from dgpirl_ppl.inference.arviz_io import to_inference_data
from dgpirl_ppl.inference.fit import fit

from .test_mcmc import laplace_result, linear_model, nuts_result, problem

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    import arviz as az

S, N, T = 16, 6, 8


@functools.cache
def svi_result():
    X, mdp, demos = problem()
    guide = AutoNormal(linear_model)
    return fit(
        linear_model, guide, X, mdp, demos, steps=300, optimizer=optax.adam(0.05), progress=False
    )


def _check(idata, chains: int, draws: int, stats: set[str]):
    X, mdp, demos = problem()
    pairs = np.asarray(demos.as_array())
    assert idata.posterior["reward"].dims == ("chain", "draw", "state")
    assert idata.posterior["reward"].shape == (chains, draws, S)
    assert idata.log_likelihood["demos"].dims == ("chain", "draw", "demonstration")
    assert idata.log_likelihood["demos"].shape == (chains, draws, N)
    assert stats <= set(idata.sample_stats.data_vars)
    obs = idata.observed_data["demos"]
    assert obs.dims == ("demonstration", "step", "pair") and np.array_equal(obs.values, pairs)
    assert list(obs["pair"].values) == ["state", "action"]
    assert np.array_equal(idata.constant_data["demos"].values, pairs)
    assert idata.constant_data["features"].dims == ("state", "feature")
    assert np.array_equal(idata.constant_data["features"].values, X)
    with warnings.catch_warnings():  # one-chain draws: r_hat is undefined
        warnings.simplefilter("ignore", RuntimeWarning)
        summary = az.summary(idata, var_names=["reward"])
    assert summary.shape[0] == S and np.all(np.isfinite(summary["mean"]))
    with warnings.catch_warnings():  # six demonstrations: a Pareto k may exceed 0.67
        warnings.simplefilter("ignore", UserWarning)
        loo = az.loo(idata)
    assert np.isfinite(loo.elpd_loo) and loo.n_data_points == N
    # The per-demonstration log-likelihoods are the MaxEnt-IRL likelihood.
    r = jnp.asarray(idata.posterior["reward"].values[0, 0])
    total = idata.log_likelihood["demos"].values[0, 0].sum()
    assert_allclose(total, dp.maxent_log_likelihood(mdp, r, demos), rtol=1e-8)
    return summary


@pytest.mark.heavy
def test_from_nuts():
    idata = to_inference_data(nuts_result())
    stats = {"diverging", "energy", "n_steps", "tree_depth", "acceptance_rate", "step_size", "lp"}
    summary = _check(idata, 2, 500, stats)
    assert np.all(summary["r_hat"] < 1.05)
    assert idata.sample_stats["diverging"].dtype == bool
    assert idata.posterior.attrs["inference"] == "nuts"
    depth, steps = idata.sample_stats["tree_depth"].values, idata.sample_stats["n_steps"].values
    assert np.all((2 ** (depth - 1) <= steps) & (steps <= 2**depth - 1))


def test_from_laplace():
    idata = to_inference_data(laplace_result())
    _check(idata, 1, 500, {"lp"})
    assert idata.posterior.attrs["inference"] == "laplace"


def test_from_fit_result():
    idata = to_inference_data(svi_result(), num_samples=200, seed=3)
    _check(idata, 1, 200, {"lp"})
    # lp is the log joint: log prior + the log-likelihood of all demonstrations.
    w = idata.posterior["w"].values[0, :3]
    prior = -0.5 * (w**2).sum(-1) - np.log(2 * np.pi)
    ll = idata.log_likelihood["demos"].values[0, :3].sum(-1)
    assert_allclose(idata.sample_stats["lp"].values[0, :3], prior + ll, rtol=1e-8)


def test_from_a_dict_of_samples():
    res = nuts_result()
    X, mdp, demos = problem()
    flat = {k: v[:, :50].reshape(-1, *v.shape[2:]) for k, v in res.samples.items()}
    idata = to_inference_data(
        flat,
        model=linear_model,
        model_args=(X, mdp, demos),
        group_by_chain=False,
        dims={"w": ["feature"]},
    )
    assert idata.posterior["reward"].shape == (1, 100, S)
    assert idata.posterior["w"].dims == ("chain", "draw", "feature")
    assert idata.log_likelihood["demos"].shape == (1, 100, N)
    # Samples of the latents only: the reward is recomputed from them.
    w = res.samples["w"][:, :50]
    idata = to_inference_data({"w": w}, model=linear_model, model_args=(X, mdp, demos))
    assert_allclose(idata.posterior["reward"].values, res.samples["reward"][:, :50], rtol=1e-12)


def test_bad_input():
    with pytest.raises(TypeError, match="result must be an MCMCResult"):
        to_inference_data([1, 2, 3])
    with pytest.raises(ValueError, match="model is needed"):
        to_inference_data({"w": np.zeros((1, 4, 2))})
    X, mdp, demos = problem()
    with pytest.raises(ValueError, match=r"no samples of the model's latent site\(s\) \['w'\]"):
        to_inference_data(
            {"reward": np.zeros((1, 4, S))}, model=linear_model, model_args=(X, mdp, demos)
        )
