"""The posterior over rewards at a fit: Laplace (checked against numpy) and NUTS, through run_method."""

from __future__ import annotations

import dataclasses
import warnings

import jax
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.stats import norm

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import run_method
from dgpirl_ppl.inference import (
    LaplaceGuide,
    PaperBound,
    init_to_gaussian,
    laplace_posterior,
    nuts_posterior,
    posterior_rewards,
    predict_reward,
    sample_posterior,
)

from ..mdp import reference as ref


@pytest.fixture(scope="module")
def tiny():
    """A random 10-state, 3-action MDP, 3 features, 12 demonstrations from a linear reward."""
    succ, probs = ref.random_mdp(7, 10, 3, 3)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    X = np.random.default_rng(1).normal(size=(10, 3))
    r = X @ np.array([1.0, -0.5, 0.3])
    sol = dp.soft_value_iteration(mdp, r)
    demos = dp.sample_demonstrations(jax.random.PRNGKey(2), mdp, sol.policy, num=12, length=6)
    return X, mdp, demos, ref.dense(succ, probs)


def _numpy_log_joint(w, X, P, demos):
    """log N(w | 0, I) + sum over demonstrated steps of log pi_w(a | s), by dense numpy."""
    _, _, pi = ref.soft_vi(P, X @ w, 0.9)
    s, a = np.asarray(demos.states), np.asarray(demos.actions)
    return norm.logpdf(w).sum() + np.log(pi[s, a]).sum()


def _assert_mode_and_hessian(post, X, P, demos):
    """post's mean is the mode of the numpy log joint and its precision the negative
    Hessian there (central finite differences)."""
    mode = np.asarray(post.guide.loc)
    h, F = 1e-4, len(mode)
    eye = np.eye(F) * h

    def f(w):
        return _numpy_log_joint(w, X, P, demos)

    grad = np.array([(f(mode + e) - f(mode - e)) / (2 * h) for e in eye])
    assert np.max(np.abs(grad)) < 1e-5  # Newton refined the 40-step fit to the mode
    hess = np.array(
        [[(f(mode + a + b) - f(mode + a - b) - f(mode - a + b) + f(mode - a - b)) / (4 * h * h)
          for b in eye] for a in eye]
    )  # fmt: skip
    precision = np.linalg.inv(np.asarray(post.guide.covariance))
    assert_allclose(precision, -hess, rtol=1e-4, atol=1e-6)


def test_maxent_laplace_is_the_mode_and_hessian_of_the_log_joint(tiny):
    X, mdp, demos, P = tiny
    rm = run_method("maxent", X, mdp, demos, steps=40, posterior="auto")
    post = rm.posterior
    assert isinstance(post.guide, LaplaceGuide) and post.info["laplace"]["sites"] == ["w"]
    _assert_mode_and_hessian(post, X, P, demos)
    assert post.info["laplace"]["clipped"] == 0
    mode = np.asarray(post.guide.loc)

    draws = rm.sample(4000, seed=3)
    assert draws.shape == (4000, 10)
    # Draws of r = X w: mean X mode, covariance X Sigma X^T (sampling error ~ 1/sqrt(4000)).
    assert_allclose(draws.mean(0), X @ mode, atol=0.1)
    assert_allclose(np.cov(draws.T), X @ np.asarray(post.guide.covariance) @ X.T, atol=0.1)


def test_a_posterior_on_another_world_of_the_same_size_runs_the_first_ones_program(tiny):
    """The Laplace programs take the world as inputs: a second world of the same
    shapes compiles nothing new, and its posterior is its own (numpy's mode and
    Hessian of its log joint; the same as with no program kept)."""
    from dgpirl_ppl.inference.engine import _programs

    X, mdp, demos, P = tiny
    # Another world: its features, transitions' probabilities and demonstrations
    # (the successor lists and their predecessor index keep their shapes).
    rng = np.random.default_rng(5)
    probs = rng.dirichlet(np.ones(3), size=(10, 3))
    mdp_b = dp.TabularMDP(np.asarray(mdp.successors), probs, 0.9)
    X_b = rng.normal(size=(10, 3))
    policy = dp.soft_value_iteration(mdp_b, X_b @ np.array([-1.0, 0.5, 0.8])).policy
    demos_b = dp.sample_demonstrations(jax.random.PRNGKey(6), mdp_b, policy, num=12, length=6)
    fit_a = run_method("maxent", X, mdp, demos, steps=40).fit
    fit_b = run_method("maxent", X_b, mdp_b, demos_b, steps=40).fit
    _programs.clear()
    laplace_posterior(fit_a)
    kept = _programs.size()
    assert kept == 2  # the log joint's and the prior's
    post = laplace_posterior(fit_b)
    assert _programs.size() == kept
    _assert_mode_and_hessian(post, X_b, ref.dense(np.asarray(mdp.successors), probs), demos_b)
    _programs.clear()
    alone = laplace_posterior(fit_b)
    assert_allclose(post.guide.loc, alone.guide.loc, rtol=1e-10)
    assert_allclose(post.guide.covariance, alone.guide.covariance, rtol=1e-10)


@pytest.mark.filterwarnings("ignore:laplace_posterior. 0 damped Newton steps")  # on purpose
def test_dgpirl_laplace_log_joint_is_the_paper_bound_up_to_a_constant():
    """Collapsed at q(D) = delta(A v~), the Laplace target differs from PaperBound by a
    constant in (v~, f~): shown at the fit and at a perturbed point."""
    world = dp.worlds.objectworld(6, seed=1)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=6, length=6)
    rm = run_method("dgpirl", world.features, world.mdp, demos, steps=20)
    fit = rm.fit
    params = dict(fit.params)
    rng = np.random.default_rng(0)
    moved = dict(params)
    for name in ("paper_V_loc", "paper_f_loc"):
        moved[name] = params[name] + 0.3 * rng.normal(size=np.shape(params[name]))
    gaps = []
    for p in (params, moved):
        res = dataclasses.replace(fit, params=p)
        log_joint = laplace_posterior(res, newton_steps=0).info["laplace"]["log_joint_fitted"]
        loss = PaperBound().loss(jax.random.PRNGKey(0), p, fit.model, fit.guide, *fit.model_args,
                                 **fit.model_kwargs)  # fmt: skip
        gaps.append(float(-loss) - log_joint)
    assert abs(gaps[0] - gaps[1]) < 1e-7 * (1 + abs(gaps[0]))


@pytest.mark.parametrize("method", ["gpirl", "dgpirl"])
def test_auto_posterior_draws_on_training_and_transfer_worlds(method):
    world = dp.worlds.objectworld(6, seed=1)
    other = dp.worlds.objectworld(5, seed=2)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=6, length=6)
    rm = run_method(method, world.features, world.mdp, demos, steps=20, posterior="auto")
    info = rm.posterior.info["laplace"]
    assert info["sites"] == (["u"] if method == "gpirl" else ["V", "f"])
    assert info["log_joint_mode"] >= info["log_joint_fitted"]  # Newton never goes downhill
    guide = rm.posterior.guide
    marginals = guide.marginals()  # each site's mean and its diagonal block, in order
    assert list(marginals) == info["sites"]
    assert_allclose(np.concatenate([np.ravel(m) for m, _ in marginals.values()]), guide.loc)
    cov, sizes = np.asarray(guide.covariance), [c.shape[0] for _, c in marginals.values()]
    ends = np.cumsum(sizes)
    for (_, block), end, size in zip(marginals.values(), ends, sizes, strict=True):
        assert_allclose(block, cov[end - size : end, end - size : end])
    assert ends[-1] == cov.shape[0]
    draws = rm.sample(50, seed=0)
    assert draws.shape == (50, 36) and np.all(np.isfinite(draws))
    assert np.all(draws.std(0) > 0)
    assert_allclose(rm.sample(50, seed=0), draws)  # seeded
    transfer = rm.sample(20, seed=1, features=other.features, mdp=other.mdp)
    assert transfer.shape == (20, 25) and np.all(np.isfinite(transfer))
    # The NumPyro way: sample_posterior on the Laplace fit gives the same draws.
    direct = sample_posterior(rm.posterior, world.features, world.mdp, num_samples=50, seed=0)
    assert_allclose(np.asarray(direct["reward"]), draws)
    # predict stays the point estimate.
    assert_allclose(rm.predict(world.features), rm.reward)


def _prior_precision(fit, sites):
    """The Gaussian sites' prior precision, block-diagonal in theta's order (each
    site's rows of its MultivariateNormal, flattened row-major), from their
    scale_tril by numpy."""
    from numpyro.handlers import seed, substitute, trace

    model = substitute(fit.model, data={k: np.asarray(v) for k, v in fit.params.items()})
    tr = trace(seed(model, 0)).get_trace(*fit.model_args, **(fit.model_kwargs or {}))
    blocks = []
    for name in sites:
        fn, rows = tr[name]["fn"], int(np.prod(np.shape(tr[name]["value"])[:-1]))
        while not hasattr(fn, "scale_tril"):
            fn = fn.base_dist
        L = np.broadcast_to(np.asarray(fn.scale_tril), (rows,) + np.shape(fn.scale_tril)[-2:])
        blocks += [np.linalg.inv(Li @ Li.T) for Li in L]
    from scipy.linalg import block_diag

    return block_diag(*blocks)


def test_the_laplace_posterior_is_no_wider_than_the_prior():
    """floor="prior": P^(1/2) Sigma P^(1/2) has no eigenvalue above 1 (P the prior
    precision of V and f, built here by numpy from their factors); the saddle-free
    rule (a number as floor) exceeds it on this short fit, along the directions
    the prior rule counts as clipped, and agrees with it along the others."""
    world = dp.worlds.objectworld(6, seed=1)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=6, length=6)
    fit = run_method("dgpirl", world.features, world.mdp, demos, steps=20).fit
    bounded, free = (laplace_posterior(fit, floor=f) for f in ("prior", 1e-8))
    info = bounded.info["laplace"]
    assert info["floor"] == "prior" and free.info["laplace"]["floor"] == 1e-8
    assert_allclose(bounded.guide.loc, free.guide.loc)  # the same mode
    P = _prior_precision(fit, info["sites"])
    R = np.linalg.cholesky(P)

    def whitened(post):
        return np.linalg.eigvalsh(R.T @ np.asarray(post.guide.covariance) @ R)

    assert np.max(whitened(bounded)) <= 1 + 1e-8
    assert np.max(whitened(free)) > 1.01  # the old rule was wider than the prior
    assert 0 < info["clipped"] < info["dimension"]
    # At a proper mode (no negative curvature: the old rule took H itself) the
    # prior rule only caps the whitened variances at 1.
    assert free.info["laplace"]["clipped"] == 0
    assert_allclose(
        np.sort(whitened(bounded)), np.minimum(np.sort(whitened(free)), 1.0), rtol=1e-6, atol=1e-9
    )


def test_a_posterior_whose_newton_steps_end_off_the_mode_warns(tiny):
    X, mdp, demos, _ = tiny
    fit = run_method("maxent", X, mdp, demos, steps=1, warn=False).fit
    with pytest.warns(dp.ConvergenceWarning, match="0 damped Newton steps did not reach a mode"):
        laplace_posterior(fit, newton_steps=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", dp.ConvergenceWarning)
        post = laplace_posterior(fit)  # MaxEnt's log joint is concave: Newton reaches its mode
    assert post.info["laplace"]["max_abs_grad"] < 1e-6


def test_the_prior_bound_raises_the_eigenvalues_below_the_priors():
    """_bounded_by against numpy: with P = L L^T and L^-1 H L^-T = U diag(e) U^T, the
    covariance is L^-T U diag(1 / max(e, 1)) U^T L^-1; eigenvalues at 1 up to
    roundoff (either side) are not counted as raised."""
    from dgpirl_ppl.inference.posteriors.reward_posterior import _bounded_by

    rng = np.random.default_rng(0)
    L = np.tril(rng.normal(size=(5, 5)), -1) + np.diag(rng.uniform(0.5, 2.0, 5))
    U = np.linalg.qr(rng.normal(size=(5, 5)))[0]
    e = np.array([1 - 1e-12, 1 + 1e-12, 0.5, -0.3, 2.0])
    H = L @ U @ np.diag(e) @ U.T @ L.T
    cov, raised = _bounded_by(H, L)
    A = np.linalg.solve(L.T, U)
    assert_allclose(cov, A @ np.diag(1 / np.maximum(e, 1.0)) @ A.T, rtol=1e-8, atol=1e-10)
    assert raised == 2


def test_the_prior_bound_needs_gaussian_priors(tiny):
    """A horseshoe's half-Cauchy scales are no Gaussian on the reals: their curvature at
    the mode bounds nothing, so the saddle-free rule is used (and said); MaxEnt's
    Normal weights take the bound."""
    X, mdp, demos, _ = tiny
    plain = run_method("maxent", X, mdp, demos, steps=20, posterior="auto")
    assert plain.posterior.info["laplace"]["floor"] == "prior"
    shrunk = run_method("maxent", X, mdp, demos, steps=20, posterior="auto", prior="horseshoe")
    info = shrunk.posterior.info["laplace"]
    assert info["floor"] == dp.inference.posteriors.reward_posterior.EIGEN_FLOOR
    assert set(info["sites"]) >= {"w_tau", "w_lambda"}


def test_nuts_posterior_through_run_method():
    world = dp.worlds.objectworld(5, seed=1)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=6, length=6)
    rm = run_method(
        "maxent", world.features, world.mdp, demos, steps=20, posterior="nuts",
        posterior_options=dict(num_warmup=50, num_samples=40, num_chains=1),
    )  # fmt: skip
    assert rm.posterior.samples["w"].shape == (1, 40, world.features.shape[1])
    draws = rm.sample(30, seed=0)
    assert draws.shape == (30, 25)
    # Without replacement from the 40 draws: every row is one of NUTS's own rewards.
    own = rm.posterior.samples["reward"].reshape(40, 25)
    assert all(np.any(np.all(np.isclose(own, d), axis=1)) for d in draws)
    assert rm.sample(100, seed=0).shape == (100, 25)  # more than there are: with replacement
    other = dp.worlds.objectworld(4, seed=3)
    t = rm.sample(10, features=other.features)
    w = rm.posterior.samples["w"].reshape(40, -1)
    # MaxEnt's reward is X* w: every transfer draw is one of the w draws applied to X*.
    assert all(np.any(np.all(np.isclose(w @ other.features.T, d), axis=1)) for d in t)
    assert rm.posterior_seconds > 0 and rm.options["posterior"] == "nuts"


def test_init_to_gaussian_draws_each_site_from_its_gaussian():
    mean = np.array([[1.0, -2.0], [0.5, 3.0]])
    L = np.tril(np.random.default_rng(0).normal(size=(4, 4))) + 2 * np.eye(4)
    strategy = init_to_gaussian(loc={"a": mean, "b": mean}, scale_tril={"a": L})

    def start(name, key):
        site = {"type": "sample", "name": name, "is_observed": False, "kwargs": {"rng_key": key}}
        return strategy(site)

    keys = jax.random.split(jax.random.PRNGKey(0), 20000)
    a = np.asarray(jax.vmap(lambda k: start("a", k))(keys)).reshape(-1, 4)
    assert_allclose(a.mean(0), mean.ravel(), atol=0.06)
    assert_allclose(np.cov(a.T), L @ L.T, rtol=0.05, atol=0.1)  # row-major flattening
    assert_allclose(start("b", keys[0]), mean)  # no scale: the mean itself


def test_nuts_posterior_starts_from_the_laplace_posterior(tiny):
    X, mdp, demos, _ = tiny
    rm = run_method("maxent", X, mdp, demos, steps=40)
    covariance = laplace_posterior(rm.fit).guide.covariance
    # No warm-up: the mass matrix NUTS samples with is the one it was given.
    res = nuts_posterior(rm.fit, num_warmup=0, num_samples=2, num_chains=1, progress=False)
    inverse_mass = res.mcmc.last_state.adapt_state.inverse_mass_matrix
    assert list(inverse_mass) == [("w",)]
    assert_allclose(inverse_mass[("w",)], covariance, rtol=1e-6)
    res = nuts_posterior(
        rm.fit, num_warmup=20, num_samples=2, num_chains=1, adapt_mass_matrix=False
    )  # warm-up adapts the step size only
    assert_allclose(res.mcmc.last_state.adapt_state.inverse_mass_matrix[("w",)], covariance)
    res = nuts_posterior(rm.fit, init="uniform", num_warmup=0, num_samples=2, num_chains=1)
    assert_allclose(res.mcmc.last_state.adapt_state.inverse_mass_matrix[("w",)], np.eye(3))
    with pytest.raises(ValueError, match="init must be one of"):
        nuts_posterior(rm.fit, init="prior")


def test_posterior_errors(tiny):
    X, mdp, demos, _ = tiny
    with pytest.raises(ValueError, match="posterior must be one of"):
        run_method("maxent", X, mdp, demos, posterior="laplace")
    with pytest.raises(ValueError, match="point-estimate baseline"):
        run_method("mwal", X, mdp, demos, posterior="auto")
    with pytest.raises(TypeError, match="posterior_options must be a dict"):
        run_method("maxent", X, mdp, demos, posterior="auto", posterior_options=3)
    rm = run_method("maxent", X, mdp, demos, steps=5)
    with pytest.raises(ValueError, match="no posterior to sample"):
        rm.sample(3)
    with pytest.raises(ValueError, match="newton_steps"):
        laplace_posterior(rm.fit, newton_steps=-1)
    with pytest.raises(ValueError, match="not global latent sites"):
        laplace_posterior(rm.fit, sites=["nope"])
    for floor in ("exact", 0.0, 1.5, True):
        with pytest.raises(ValueError, match='floor must be "prior" or lie in'):
            laplace_posterior(rm.fit, floor=floor)
    with pytest.raises(TypeError, match="posterior must come from"):
        posterior_rewards(rm.fit, 3)
    post = laplace_posterior(rm.fit)
    with pytest.raises(ValueError, match="num must be a positive integer"):
        posterior_rewards(post, 0)


def test_linearised_predictive_against_the_nonlinear_one(tiny):
    """MaxEnt's reward is linear in w: both predictives give the same draws. DGP-IRL's
    linearised draws centre on the reward at the mode, which both agree on."""
    X, mdp, demos, _ = tiny
    rm = run_method("maxent", X, mdp, demos, steps=40)
    lin, sam = (laplace_posterior(rm.fit, predictive=p) for p in ("linear", "sample"))
    a = sample_posterior(lin, X, mdp, num_samples=20, seed=4)["reward"]
    b = sample_posterior(sam, X, mdp, num_samples=20, seed=4)["reward"]
    assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match="predictive must be one of"):
        laplace_posterior(rm.fit, predictive="exact")

    world = dp.worlds.objectworld(6, seed=1)
    d = world.sample_demonstrations(jax.random.PRNGKey(0), num=6, length=6)
    fit = run_method("dgpirl", world.features, world.mdp, d, steps=20).fit
    lin, mean = (laplace_posterior(fit, predictive=p) for p in ("linear", "mean"))
    mode = np.asarray(predict_reward(lin, world.features))
    assert_allclose(mode, np.asarray(predict_reward(mean, world.features)), rtol=1e-9, atol=1e-9)
    draws = posterior_rewards(lin, 2000, seed=0)
    sd = draws.std(0)
    assert np.all(np.abs(draws.mean(0) - mode) < 5 * sd / np.sqrt(2000) + 1e-9)


def test_identified_diagnostics_see_through_a_constant_shift(tiny):
    """Chains that differ by a constant added to the reward have not mixed on the
    reward, but the centred reward and the soft policy cannot tell them apart."""
    from dgpirl_ppl.inference import MCMCResult, identified_diagnostics

    _, mdp, _, _ = tiny
    rng = np.random.default_rng(0)
    r = rng.normal(size=(4, 400, 10)) + np.array([-3.0, -1.0, 1.0, 3.0])[:, None, None]
    result = MCMCResult(None, {"reward": r}, {}, 0.0, "sequential", None, (), {})
    table = identified_diagnostics(result, mdp)
    assert list(table.index) == ["reward", "centred reward", "soft policy"]
    assert table.loc["reward", "max_r_hat"] > 1.5
    assert table.loc["centred reward", "max_r_hat"] < 1.01
    assert table.loc["soft policy", "max_r_hat"] < 1.01
    assert table.loc["centred reward", "min_ess_bulk"] > 1000  # independent draws
    assert list(identified_diagnostics(result).index) == ["reward", "centred reward"]
    with pytest.raises(TypeError, match="MCMCResult"):
        identified_diagnostics({"reward": r})
