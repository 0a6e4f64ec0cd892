"""to_inference_data: groups and dims from NUTS, Laplace, SVI, restart sets and plain samples;
summary and LOO."""

from __future__ import annotations

import dataclasses
import functools
import warnings

import jax.numpy as jnp
import numpy as np
import optax
import pytest
from numpy.testing import assert_allclose
from numpyro.infer.autoguide import AutoDiagonalNormal, AutoNormal

import dgpirl_ppl as dp
from dgpirl_ppl.inference.engine.fit import fit
from dgpirl_ppl.inference.posteriors.arviz_io import to_inference_data
from dgpirl_ppl.inference.posteriors.posterior import sample_posterior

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
    with pytest.warns(UserWarning, match="a single fit gives one chain") as record:
        idata = to_inference_data(svi_result(), num_samples=200, seed=3)
    # ours only, pointing at the caller, and saying what to do
    assert len([w for w in record if issubclass(w.category, UserWarning)]) == 1
    assert record[0].filename == __file__
    assert "seed=s" in str(record[0].message) and "num_chains" in str(record[0].message)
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
    with pytest.raises(TypeError, match="list whose item 1 is of type int"):
        to_inference_data([svi_result(), 2])
    with pytest.raises(ValueError, match="empty list of fits"):
        to_inference_data([])
    with pytest.raises(ValueError, match="model is needed"):
        to_inference_data({"w": np.zeros((1, 4, 2))})
    X, mdp, demos = problem()
    with pytest.raises(ValueError, match=r"no samples of the model's latent site\(s\) \['w'\]"):
        to_inference_data(
            {"reward": np.zeros((1, 4, S))}, model=linear_model, model_args=(X, mdp, demos)
        )


# -- restart sets: one chain per fit ----------------------------------------------------------
@functools.cache
def restart_set():
    """Three fits of the linear model from seeds 0, 1, 2 (fresh guides: their own starts)."""
    X, mdp, demos = problem()
    more = [
        fit(linear_model, AutoNormal(linear_model), X, mdp, demos, steps=300,
            optimizer=optax.adam(0.05), seed=s, progress=False)
        for s in (1, 2)
    ]  # fmt: skip
    return [svi_result(), *more]


def test_a_restart_set_gives_one_chain_per_fit():
    fits = restart_set()
    X, mdp, demos = problem()
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # not the one-chain warning
        idata = to_inference_data(tuple(fits), num_samples=100, seed=5)
    _check(idata, 3, 100, {"lp"})
    assert idata.posterior.attrs["inference"] == "svi"
    for c, f in enumerate(fits):  # chain c: fit c's own guide, seed + c
        own = sample_posterior(f, X, mdp, 100, 5 + c, demos=demos)
        for site in ("w", "reward"):
            chain = idata.posterior[site].values[c]
            assert np.array_equal(chain, np.asarray(own[site]))
            assert np.array_equal(chain.mean(0), np.asarray(own[site]).mean(0))
    # each chain's lp is its own draws' log joint
    w = idata.posterior["w"].values[2, :3]
    prior = -0.5 * (w**2).sum(-1) - np.log(2 * np.pi)
    ll = idata.log_likelihood["demos"].values[2, :3].sum(-1)
    assert_allclose(idata.sample_stats["lp"].values[2, :3], prior + ll, rtol=1e-8)
    # R-hat across the restarts is defined; they found the same posterior
    rhat = az.rhat(idata, var_names=["w", "reward"])
    assert np.all(np.isfinite(rhat["w"].values)) and np.all(np.isfinite(rhat["reward"].values))
    assert np.all(rhat["w"].values < 1.05), rhat["w"].values
    summary = az.summary(idata, var_names=["w"])
    assert np.all(np.isfinite(summary["r_hat"]))


def test_a_restart_set_that_disagrees_has_a_large_r_hat():
    fits = restart_set()
    moved = dict(fits[1].params)
    moved["w_auto_loc"] = np.asarray(moved["w_auto_loc"]) + 3.0  # another optimum
    idata = to_inference_data([fits[0], dataclasses.replace(fits[1], params=moved)], num_samples=50)
    assert idata.posterior["w"].shape == (2, 50, 2)
    assert np.all(az.rhat(idata, var_names=["w"])["w"].values > 1.5)


def other_model(features, mdp, demos=None, *, num_demos=None, length=None):
    return linear_model(features, mdp, demos, num_demos=num_demos, length=length)


def test_fits_that_are_not_restarts_are_refused():
    fits = restart_set()
    X, mdp, demos = problem()
    first, f = fits[0], fits[1]
    cases = {
        r"it fits another model \(other_model, fits\[0\]: linear_model\)": (
            dataclasses.replace(f, model=other_model)
        ),
        r"its guide's type is AutoDiagonalNormal, fits\[0\]'s AutoNormal": dataclasses.replace(
            f, guide=AutoDiagonalNormal(linear_model)
        ),
        r"its param site 'w_auto_loc' has shape \(3,\), fits\[0\]'s \(2,\)": (
            dataclasses.replace(f, params={**f.params, "w_auto_loc": np.zeros(3)})
        ),
        r"its param sites differ \(not in fits\[0\]: \['extra'\]; missing: \[\]\)": (
            dataclasses.replace(f, params={**f.params, "extra": np.zeros(3)})
        ),
        r"its model_args\[2\] \(the data\) differ": dataclasses.replace(
            f, model_args=(X, mdp, dp.Demonstrations.from_array(demos.as_array()[:3]))
        ),
        r"its model_kwargs\['length'\] differ": dataclasses.replace(f, model_kwargs={"length": 4}),
    }
    for message, other in cases.items():
        with pytest.raises(
            ValueError, match=r"fits\[2\] is not a restart of fits\[0\]: " + message
        ):
            to_inference_data([first, first, other], num_samples=10)


def test_fits_with_other_site_shapes_are_refused():
    """A real fit on one feature: its weight has another shape."""
    X, mdp, demos = problem()
    one = fit(linear_model, AutoNormal(linear_model), X[:, :1], mdp, demos, steps=20,
              optimizer=optax.adam(0.05), progress=False)  # fmt: skip
    with pytest.raises(ValueError, match=r"fits\[1\] .* 'w_auto_loc' has shape \(1,\)"):
        to_inference_data([svi_result(), one])
