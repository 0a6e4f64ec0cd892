"""GPIRL's toolkit mode against Levine's IRL toolkit run unmodified (``tests/data/gpirl_*.npz``).

The reference files hold ``gpirlopt``'s value and gradient at three parameter
vectors (``nll_tight``/``grad_tight``: planner thresholds 1e-10, the exact
objective) and a full ``gpirlrun``'s learned reward; see the last section of
the reference README (copied facts: ``x`` is (K+F+1, 3) in the toolkit's
layout u, log inverse widths, log RBF variance; the noise 1e-2 is fixed).
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import pytest
from numpyro.infer.util import log_density

import dgpirl_ppl as dp
from dgpirl_ppl import gp
from dgpirl_ppl.inference import predict_reward
from dgpirl_ppl.inference.engine.gpirl_scheme import fit_gpirl, minimize_lbfgs
from dgpirl_ppl.models import gpirl

DATA = pathlib.Path(__file__).resolve().parents[1] / "data"
FILES = {"cont": "gpirl_ow12_det07_cont.npz", "disc": "gpirl_ow12_det10_disc.npz"}
#: gpirlrun's greedy EVD on each file (reference README).
GPIRLRUN_EVD = {"cont": 1.47, "disc": 0.31}


def _load(key):
    d = dict(np.load(DATA / FILES[key]))
    d["mdp"] = dp.TabularMDP(d["sa_s_0based"], d["sa_p"], float(d["discount"]))
    return d


@pytest.fixture(scope="module", params=sorted(FILES))
def ref(request):
    return request.param, _load(request.param)


def _nll_fn(d, **kwargs):
    X, idx = d["features"], d["inducing_0based"]
    K, F = len(idx), X.shape[1]
    args = (X, d["mdp"], d["demos_0based"])
    kwargs = {"inducing": idx, **kwargs}

    def nll(x):
        params = {
            "Xu": jnp.asarray(X[idx]),
            "u": x[:K],
            "kernel_log_inv_lengthscales": x[K : K + F],
            "kernel_log_variance": x[K + F],
        }
        return -log_density(gpirl, args, kwargs, params)[0]

    return nll


def test_objective_and_gradient_match_gpirlopt(ref):
    _, d = ref
    value_and_grad = jax.jit(jax.value_and_grad(_nll_fn(d, planner_tol=1e-12)))
    for j in range(d["x"].shape[1]):
        value, grad = value_and_grad(jnp.asarray(d["x"][:, j]))
        np.testing.assert_allclose(float(value), d["nll_tight"][j], rtol=1e-6)
        np.testing.assert_allclose(np.asarray(grad), d["grad_tight"][:, j], rtol=1e-6, atol=1e-12)
        # The toolkit's own threshold (1e-4) moves its value by less than this.
        np.testing.assert_allclose(float(value), d["nll"][j], rtol=1e-6)


def test_toolkit_sites():
    d = _load("cont")
    X, idx = d["features"], d["inducing_0based"]
    K, F = len(idx), X.shape[1]
    kinds = {}

    @jax.jit  # one compilation instead of many eager ones
    def run():
        run = numpyro.handlers.seed(gpirl, 0)
        tr = numpyro.handlers.trace(run).get_trace(X, d["mdp"], d["demos_0based"], inducing=idx)
        kinds.update(
            {
                k: (v["type"], v.get("is_observed"), type(v["fn"]).__name__)
                for k, v in tr.items()
                if "fn" in v
            }
        )
        values = {
            k: v["value"]
            for k, v in tr.items()
            if v["type"] in ("sample", "param", "deterministic")
        }
        flat = {
            k: jnp.sum(tr[k]["fn"].log_prob(tr[k]["value"]))
            for k in ("kernel_log_inv_lengthscales", "kernel_log_variance")
        }
        factors = {
            k: tr[k]["fn"].log_factor
            for k in ("kernel_sparsity", "kernel_noise_prior", "kernel_conditioning")
        }
        return values, flat, factors, tr["u"]["fn"].scale_tril

    values, flat, factors, L = run()
    assert values["u"].shape == (K,) and values["reward"].shape == (X.shape[0],)
    assert kinds["u"] == ("sample", False, "MultivariateNormal")
    for name, shape, ref_value in [
        ("kernel_log_inv_lengthscales", (F,), 0.0),
        ("kernel_log_variance", (), np.log(5.0)),
    ]:
        assert kinds[name] == ("sample", False, "Flat")
        assert values[name].shape == shape
        np.testing.assert_allclose(values[name], ref_value)  # Flat's reference: the defaults
        assert float(flat[name]) == 0.0
    np.testing.assert_allclose(factors["kernel_sparsity"], -F * np.log(2.0))
    np.testing.assert_allclose(factors["kernel_noise_prior"], -0.5e-4)
    np.testing.assert_array_equal(values["Xu"], X[idx])
    # No jitter: the prior covariance of u is exactly the uniform-noise kernel.
    K_uu = gp.ard_se_gram(X[idx], 5.0, np.ones(F), noise_var=1e-2)
    np.testing.assert_allclose(L @ L.T, K_uu, rtol=1e-12, atol=1e-12)
    K_inv = np.linalg.inv(np.asarray(K_uu))
    np.testing.assert_allclose(factors["kernel_conditioning"], -0.5 * np.sum(K_inv**2), rtol=1e-8)


def _site_kinds(*args, **kwargs):
    """``{name: (type, distribution)}`` of gpirl's sites, traced abstractly (no compilation)."""
    kinds = {}

    def run(key):
        tr = numpyro.handlers.trace(numpyro.handlers.seed(gpirl, key)).get_trace(*args, **kwargs)
        kinds.update({k: (v["type"], type(v.get("fn")).__name__) for k, v in tr.items()})
        return 0

    jax.eval_shape(run, jax.random.PRNGKey(0))
    return kinds


def test_options_and_data_variant():
    d = _load("cont")
    X, mdp, demos = d["features"], d["mdp"], d["demos_0based"]
    idx = d["inducing_0based"]
    with pytest.raises(ValueError, match="hyperparameters must be one of"):
        gpirl(X, mdp, demos, hyperparameters="matlab")
    with pytest.raises(ValueError, match="rbf_init must be a positive"):
        gpirl(X, mdp, demos, rbf_init=0.0)
    kinds = _site_kinds(X, mdp, demos, inducing=idx, learn_kernel=False)
    assert "kernel_log_variance" not in kinds and kinds["u"][0] == "sample"
    kinds = _site_kinds(X, mdp, demos, inducing=idx, sparsity_prior=False, noise=False)
    assert "kernel_sparsity" not in kinds and "kernel_conditioning" in kinds
    # The data-driven variant keeps its sites.
    kinds = _site_kinds(X, mdp, demos, inducing=idx, hyperparameters="data")
    assert "kernel_log_variance" not in kinds and kinds["kernel_variance_default"][0] == "param"
    assert kinds["kernel_variance"] == ("sample", "LogNormal")
    assert kinds["kernel_inv_lengthscales"] == ("sample", "Independent")


def test_minimize_lbfgs_rosenbrock():
    def fun(x):
        f = 100.0 * (x[1] - x[0] ** 2) ** 2 + (1.0 - x[0]) ** 2
        g = np.array(
            [-400.0 * x[0] * (x[1] - x[0] ** 2) - 2.0 * (1.0 - x[0]), 200.0 * (x[1] - x[0] ** 2)]
        )
        return f, g

    x, f, info = minimize_lbfgs(fun, np.array([-1.2, 1.0]))
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-4)
    assert f < 1e-9 and info.exitflag in (1, 2) and info.iterations < 100
    assert info.evaluations >= info.iterations + 1
    _, _, info = minimize_lbfgs(fun, np.array([-1.2, 1.0]), max_iter=3)
    assert info.exitflag == 0 and info.iterations == 3 and len(info.trace) == 4


def _check_fit(key, d, res):
    mdp, X = d["mdp"], d["features"]
    r = np.asarray(predict_reward(res, X, mdp))
    evd = float(dp.expected_value_difference(mdp, d["r_true"][:, 0], r))
    evd_ref = float(
        dp.expected_value_difference(mdp, d["r_true"][:, 0], d["gpirlrun_reward"][:, 0])
    )
    np.testing.assert_allclose(evd_ref, GPIRLRUN_EVD[key], atol=1e-2)
    assert evd <= max(1.1 * evd_ref, evd_ref + 0.5), (evd, evd_ref)
    # The stages: starts, the restart, the finalisation run; the fitted point is the last.
    stages = [run["stage"] for run in res.info["runs"]]
    assert stages == ["start"] * 5 + ["restart", "final"]
    assert res.best_restart == 6 and res.loss == res.final_losses[-1] <= res.final_losses.min()
    assert all(run["grad_l1"] <= 10.0 for run in res.info["runs"][:6])
    # params hold the fitted point: the model's objective there is the fit's loss.
    p = {k.removesuffix("_auto_loc"): v for k, v in res.params.items()}
    nll = -float(log_density(gpirl, res.model_args, res.model_kwargs, p)[0])
    np.testing.assert_allclose(nll, res.loss, rtol=1e-10)
    # Transfer: the reward of permuted states is the permuted reward.
    r_rev = np.asarray(predict_reward(res, X[::-1], mdp))
    np.testing.assert_allclose(r_rev, r[::-1], rtol=1e-10, atol=1e-10)
    return evd


def test_fit_gpirl_discrete():
    d = _load("disc")
    res = fit_gpirl(d["features"], d["mdp"], d["demos_0based"], inducing=d["inducing_0based"])
    _check_fit("disc", d, res)


@pytest.mark.slow  # about 15-40 s on two shared cores
def test_fit_gpirl_continuous():
    # Seed-specific, as gpirlrun's own 1.47 is: from seed 0's starts the scheme
    # reaches the optimum nll 204.5713 (where L-BFGS from an approximate
    # reconstruction of gpirlrun's end point also lands; EVD 1.57); seeds 1-3
    # reach another local optimum (nll 205.916, EVD 4.13).
    d = _load("cont")
    res = fit_gpirl(d["features"], d["mdp"], d["demos_0based"], inducing=d["inducing_0based"])
    np.testing.assert_allclose(res.loss, 204.5713, atol=1e-3)
    _check_fit("cont", d, res)


def test_fit_gpirl_float32_inputs_run_in_float64(tmp_path):
    d = _load("disc")
    X = d["features"].astype(np.float32)
    res = fit_gpirl(
        X, d["mdp"], d["demos_0based"], inducing=d["inducing_0based"], initial_rewards=1, max_iter=2
    )
    assert res.params["u_auto_loc"].dtype == np.float64
    assert res.steps_run.tolist() == [2, 2, 2]
    res.save(tmp_path / "fit.npz")
    back = dp.inference.FitResult.load(tmp_path / "fit.npz")
    assert back.info["runs"][-1]["stage"] == "final" and back.info["args_saved"]
    np.testing.assert_array_equal(back.params["u_auto_loc"], res.params["u_auto_loc"])
