"""fit(): every guide, restarts, early stopping, rejected steps, L-BFGS, saving and resuming."""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
import pytest
from numpy.testing import assert_allclose
from numpyro.infer import Trace_ELBO, init_to_sample, init_to_value
from numpyro.infer.autoguide import AutoDelta, AutoMultivariateNormal, AutoNormal

import dgpirl_ppl as dp
from dgpirl_ppl.inference.engine.fit import FitResult, fit
from dgpirl_ppl.inference.posteriors.posterior import sample_posterior
from dgpirl_ppl.worlds import gridworld


# -- models --------------------------------------------------------------------
def linear_model(features, mdp, demos=None, *, num_demos=None, length=None, prior_scale=1.0):
    """MaxEnt IRL with a linear reward r = X w, w ~ N(0, prior_scale^2 I)."""
    X = jnp.asarray(features)
    w = numpyro.sample("w", dist.Normal(0.0, prior_scale).expand([X.shape[1]]).to_event(1))
    r = numpyro.deterministic("reward", X @ w)
    pairs, N, T = None, num_demos, length
    if demos is not None:
        pairs = demos.as_array() if isinstance(demos, dp.Demonstrations) else jnp.asarray(demos)
        N, T = pairs.shape[:2]
    with numpyro.plate("demonstrations", N):
        numpyro.sample("demos", dp.MaxEntIRL(mdp, r, length=T), obs=pairs)


def gauss_model(y):
    """A conjugate toy (cheap to compile) for the optimiser machinery."""
    mu = numpyro.sample("mu", dist.Normal(0.0, 10.0))
    sigma = numpyro.sample("sigma", dist.LogNormal(0.0, 1.0))
    with numpyro.plate("data", y.shape[0]):
        numpyro.sample("y", dist.Normal(mu, sigma), obs=y)


def bimodal_model():
    """Two modes, at -2 (weight 0.3) and +2 (weight 0.7)."""
    x = numpyro.sample("x", dist.Normal(0.0, 3.0))
    mix = jnp.logaddexp(
        jnp.log(0.3) + dist.Normal(-2.0, 0.3).log_prob(x),
        jnp.log(0.7) + dist.Normal(2.0, 0.3).log_prob(x),
    )
    numpyro.factor("mix", mix)


def nan_model():
    x = numpyro.sample("x", dist.Normal(0.0, 1.0))
    numpyro.factor("broken", jnp.nan * x)


def point_guide():
    numpyro.sample("x", dist.Delta(numpyro.param("loc", 0.0)))


WALL = 3.0
#: The MAP of wall_model: the bowl (x - 1)^2 plus the N(0, 100^2) prior.
WALL_OPTIMUM = 2.0 / (2.0 + 1e-4)


def wall_model():
    """A bowl at 1 whose log density is NaN from x = 3 on (a deterministic loss
    under AutoDelta)."""
    x = numpyro.sample("x", dist.Normal(0.0, 100.0))
    numpyro.factor("bowl", jnp.where(x < WALL, -((x - 1.0) ** 2), jnp.nan))


def poisoned_second_update() -> optax.GradientTransformationExtraArgs:
    """Makes the second update of a fresh optimiser state NaN: a stand-in for an
    L-BFGS curvature memory that has gone bad (a NaN direction from finite grads)."""

    def init(params):
        return jnp.zeros((), jnp.int32)

    def update(updates, count, params=None, **extra):
        bad = count == 1
        updates = jax.tree.map(lambda u: jnp.where(bad, jnp.nan, u), updates)
        return updates, count + 1

    return optax.GradientTransformationExtraArgs(init, update)


class CountingELBO(Trace_ELBO):
    """Trace_ELBO that counts how often it is traced (once per compilation in fit)."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def loss(self, *args, **kwargs):
        self.calls += 1
        return super().loss(*args, **kwargs)


@functools.cache
def irl_problem(size: int = 3):
    """A size x size grid with centred coordinate features and 6 demonstrations."""
    world = gridworld(size, determinism=0.8)
    y, x = np.divmod(np.arange(size * size), size)
    features = np.stack([x, y], axis=1) / (size - 1) - 0.5
    policy = dp.soft_value_iteration(world.mdp, features @ np.array([2.0, -1.0])).policy
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), world.mdp, policy, num=6, length=8)
    return features, world.mdp, demos


Y = np.random.default_rng(0).normal(1.0, 2.0, size=20)


# -- tests ---------------------------------------------------------------------
@functools.cache
def irl_fit(guide_name: str) -> FitResult:
    """One fit per guide on the IRL problem, shared by the tests below."""
    X, mdp, demos = irl_problem()
    guide = {"delta": AutoDelta, "normal": AutoNormal, "mvn": AutoMultivariateNormal}[guide_name]
    return fit(
        linear_model,
        guide(linear_model),
        X,
        mdp,
        demos,
        steps=200,
        optimizer=optax.adam(0.05),
        restarts=2 if guide_name == "delta" else 1,
        progress=False,
    )


@pytest.mark.parametrize("guide_name", ["delta", "normal", "mvn"])
def test_fit_each_guide(guide_name):
    res = irl_fit(guide_name)
    R = len(res.final_losses)
    assert isinstance(res, FitResult)
    assert res.losses.shape == (R, 200) and res.steps_run.tolist() == [200] * R
    assert res.rejected.tolist() == [0] * R
    assert all(np.all(np.isfinite(v)) for v in res.params.values())
    # The loss fell, and the best restart's final loss is what FitResult reports.
    assert res.loss < res.losses[res.best_restart, 0]
    assert np.all(np.isfinite(res.scores)) and res.seconds > 0
    if guide_name == "delta":  # a point estimate: the MAP, where the score gradient vanishes
        X, mdp, demos = irl_problem()
        w = jnp.asarray(res.params["w_auto_loc"])
        g = jax.jit(jax.grad(lambda w: dp.maxent_log_likelihood(mdp, X @ w, demos) - 0.5 * w @ w))(
            w
        )
        assert_allclose(g, 0.0, atol=1e-2)


def test_sample_posterior_training_and_transfer_world():
    res = irl_fit("normal")
    X, mdp, _ = irl_problem()
    draws = sample_posterior(res, X, mdp, num_samples=7, seed=1)
    assert draws["reward"].shape == (7, 9) and draws["w"].shape == (7, 2)
    assert_allclose(draws["reward"], draws["w"] @ X.T, rtol=1e-10, atol=1e-12)
    # A world with more states: the reward follows its features.
    X2, mdp2, _ = irl_problem(4)
    draws = sample_posterior(res, X2, mdp2, num_samples=5, seed=1)
    assert draws["reward"].shape == (5, 16) and "demos" not in draws
    assert_allclose(draws["reward"], draws["w"] @ X2.T, rtol=1e-10, atol=1e-12)


def test_restarts_keep_the_best():
    guide = AutoDelta(bimodal_model, init_loc_fn=init_to_sample)
    res = fit(bimodal_model, guide, steps=400, restarts=4, seed=3, progress=False)
    x = res.final_losses
    assert res.losses.shape == (4, 400)
    # Different seeds reached different modes, and the best (lowest score) was kept.
    assert np.ptp(x) > 0.5
    assert res.best_restart == int(np.argmin(res.scores))
    assert res.loss == pytest.approx(res.final_losses.min())
    assert_allclose(res.params["x_auto_loc"], 2.0, atol=0.05)
    # Restart r is the same run as a single fit with seed + r.
    alone = fit(
        bimodal_model,
        AutoDelta(bimodal_model, init_loc_fn=init_to_sample),
        steps=400,
        seed=3 + res.best_restart,
        progress=False,
    )
    assert_allclose(alone.params["x_auto_loc"], res.params["x_auto_loc"], rtol=1e-12)


def test_early_stopping_stops():
    kwargs = dict(steps=5000, optimizer=optax.adam(0.1), progress=False, window=10)
    res = fit(gauss_model, AutoDelta(gauss_model), Y, tol=1e-7, **kwargs)
    n = int(res.steps_run[0])
    assert 20 <= n < 5000 and res.converged
    assert np.all(np.isfinite(res.losses[0, :n])) and np.all(np.isnan(res.losses[0, n:]))
    # The MAP of the toy (flat-ish priors): mean and sd close to the sample's.
    assert_allclose(res.params["mu_auto_loc"], Y.mean(), atol=0.05)
    # Without tol every step runs; the convergence report still applies.
    full = fit(gauss_model, AutoDelta(gauss_model), Y, **{**kwargs, "steps": 300})
    assert full.steps_run.tolist() == [300]


def test_bad_learning_rate_is_rejected_cleanly():
    with pytest.warns(RuntimeWarning, match="rejected"):
        res = fit(
            gauss_model,
            AutoDelta(gauss_model),
            Y,
            steps=60,
            optimizer=optax.adam(1e300),
            progress=False,
        )
    assert res.rejected[0] > 0 and not res.converged
    assert all(np.all(np.isfinite(v)) for v in res.params.values())
    assert np.isfinite(res.loss)
    assert np.isnan(res.losses).any()  # rejected steps show as gaps


@pytest.mark.parametrize("optimizer", ["optax", "numpyro"])
def test_a_rejected_step_is_not_replayed(optimizer):
    """Under a deterministic loss the step into the NaN region must not be repeated.

    SGD(0.8) from x = -4 jumps to x = 4, past the wall at 3. Before the step
    scale, fit went back to -4 with the same optimiser state and jumped to 4
    again for ever (20 of 40 steps rejected, x stuck at -4). Now the step is
    backtracked halfway (to 0), the scale halves and recovers, and the fit
    converges to the optimum."""
    opt = optax.sgd(0.8) if optimizer == "optax" else numpyro.optim.SGD(0.8)
    guide = AutoDelta(wall_model, init_loc_fn=init_to_value(values={"x": -4.0}))
    with pytest.warns(RuntimeWarning, match="rejected 1 of 40 steps"):
        res = fit(wall_model, guide, steps=40, optimizer=opt, progress=False)
    trace = res.losses[0]
    assert res.rejected.tolist() == [1]
    assert np.isfinite(trace[0]) and np.isnan(trace[1])  # the jump to 4 was rejected
    assert np.all(np.isfinite(trace[2:]))  # ... and never repeated
    # Progress after the rejection: the loss keeps falling, to the optimum.
    assert trace[2] < trace[0] and np.all(np.diff(trace[2:]) <= 1e-12)
    assert_allclose(res.params["x_auto_loc"], WALL_OPTIMUM, atol=1e-6)


def test_lbfgs_recovers_from_a_non_finite_update():
    """A line-search method's non-finite update restarts its memory.

    The poisoned second update stands in for a corrupted curvature memory.
    Before, fit kept the state that produced it and replayed the NaN update
    for ever after the first step; now every rejection restarts L-BFGS at the
    current point, whose first (steepest-descent, line-searched) step is fine."""
    guide = AutoDelta(wall_model, init_loc_fn=init_to_value(values={"x": -4.0}))
    tx = optax.chain(optax.lbfgs(), poisoned_second_update())
    with pytest.warns(RuntimeWarning, match="rejected"):
        res = fit(wall_model, guide, steps=40, optimizer=tx, progress=False)
    assert res.info["linesearch"]
    trace = res.losses[0]
    finite = trace[np.isfinite(trace)]
    assert 0 < res.rejected[0] < 30 and finite.size > 10
    # Not every later step is rejected, and the accepted ones keep descending.
    assert np.all(np.diff(finite) <= 1e-12) and finite[-1] < finite[0] - 20
    assert abs(res.params["x_auto_loc"] - WALL_OPTIMUM) < 1e-3 < abs(-4.0 - WALL_OPTIMUM)


def test_init_params_per_restart():
    """A list of starts, one per restart, through one compiled step function."""
    guide = AutoDelta(bimodal_model)
    starts = [{"x_auto_loc": -2.5}, {"x_auto_loc": np.float64(2.5)}, {"x_auto_loc": -1.0}]
    loss = CountingELBO()
    res = fit(bimodal_model, guide, steps=200, restarts=3, init_params=starts, loss=loss,
              progress=False)  # fmt: skip
    assert loss.calls == 1  # traced once: the three restarts share one compilation
    # Each restart started where it was told (the first losses differ) and
    # went to its nearest mode; the +2 mode is the better one.
    assert len(set(res.losses[:, 0].tolist())) == 3
    assert res.best_restart == 1 and res.info["init_params"]
    assert_allclose(res.params["x_auto_loc"], 2.0, atol=0.05)
    # A FitResult in the list resumes it; restart 1 of this fit is that run's restart 1.
    again = fit(bimodal_model, AutoDelta(bimodal_model), steps=5, restarts=2,
                init_params=(res, {"x_auto_loc": -2.5}), progress=False)  # fmt: skip
    assert_allclose(again.losses[0, 0], res.loss, rtol=1e-10)
    assert_allclose(again.losses[1, 0], res.losses[0, 0], rtol=1e-10)


def test_init_params_per_restart_errors_and_warning():
    def run(init_params, restarts):
        g = AutoDelta(bimodal_model)
        kw = dict(steps=3, progress=False)
        return fit(bimodal_model, g, restarts=restarts, init_params=init_params, **kw)

    with pytest.raises(ValueError, match=r"init_params has 2 entries but restarts=3"):
        run([{}, {}], 3)
    with pytest.raises(ValueError, match=r"restart 2's parameter 'x_auto_loc' has shape \(2,\)"):
        run([{"x_auto_loc": 1.0}, {"x_auto_loc": np.ones(2)}], 2)
    with pytest.raises(TypeError, match=r"init_params\[1\] must be a dict"):
        run([{}, 3], 2)
    # Restarts that really start at the same point still warn; distinct ones do not.
    with pytest.warns(UserWarning, match="restart 3 starts from the same values as restart 1"):
        run([{"x_auto_loc": 1.0}, {"x_auto_loc": 2.0}, {"x_auto_loc": 1.0}], 3)
    with pytest.warns(UserWarning, match="one init_params dict starts every restart"):
        run({"x_auto_loc": 1.0}, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run([{"x_auto_loc": 1.0}, {"x_auto_loc": 2.0}], 2)


@pytest.mark.filterwarnings("ignore:restart 2 starts from the same values")
def test_no_finite_point_raises():
    with pytest.raises(FloatingPointError, match="no restart reached a point with a finite loss"):
        fit(nan_model, point_guide, steps=5, restarts=2, progress=False)


def test_lbfgs_on_a_deterministic_loss():
    res = fit(
        gauss_model,
        AutoDelta(gauss_model),
        Y,
        steps=200,
        optimizer=optax.lbfgs(),
        tol=1e-12,
        window=2,
        progress=False,
    )
    assert res.info["linesearch"] and res.converged and res.steps_run[0] < 200
    adam = fit(
        gauss_model,
        AutoDelta(gauss_model),
        Y,
        steps=3000,
        optimizer=optax.adam(0.05),
        progress=False,
    )
    # L-BFGS reaches the MAP at least as well as a long Adam run.
    assert res.loss <= adam.loss + 1e-6
    assert_allclose(res.params["mu_auto_loc"], adam.params["mu_auto_loc"], atol=1e-3)


def test_numpyro_optimizer_and_progress_bar(capsys):
    res = fit(gauss_model, AutoNormal(gauss_model), Y, steps=40, optimizer=numpyro.optim.Adam(0.05))
    assert res.rejected.tolist() == [0] and np.isfinite(res.loss)
    assert "loss" in capsys.readouterr().err


def test_save_load_round_trip_and_resume(tmp_path):
    X, mdp, demos = irl_problem()
    res = fit(
        linear_model, AutoDelta(linear_model), X, mdp, demos, steps=40, restarts=2, progress=False
    )
    path = tmp_path / "fit.npz"
    res.save(path)
    back = FitResult.load(path, model=linear_model, guide=AutoDelta(linear_model))
    assert list(back.params) == list(res.params)
    for k, v in res.params.items():
        assert back.params[k].dtype == v.dtype and np.array_equal(back.params[k], v)
    for name in ("losses", "final_losses", "scores", "steps_run", "rejected", "restart_converged"):
        a, b = getattr(res, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    for name in ("best_restart", "seconds", "converged", "seed"):
        assert getattr(back, name) == getattr(res, name)
    assert back.info == {**res.info, "args_saved": True}
    # The model arguments come back: arrays, the MDP and the demonstrations.
    X2, mdp2, demos2 = back.model_args
    assert np.array_equal(X2, X) and mdp2.discount == mdp.discount
    assert np.array_equal(mdp2.probs, mdp.probs) and np.array_equal(
        demos2.as_array(), demos.as_array()
    )
    # Draws from the reloaded result equal the original's.
    a = sample_posterior(res, X, mdp, num_samples=3, seed=2)["reward"]
    b = sample_posterior(back, X, mdp, num_samples=3, seed=2)["reward"]
    assert np.array_equal(a, b)
    # Resuming starts where the saved fit stopped (AutoDelta: a deterministic loss).
    more = fit(
        linear_model,
        AutoDelta(linear_model),
        X,
        mdp,
        demos,
        steps=5,
        init_params=back,
        progress=False,
    )
    assert_allclose(more.losses[0, 0], res.loss, rtol=1e-10)


def test_unsaveable_arguments(tmp_path):
    def model(y, f=None):
        gauss_model(y)

    res = fit(model, AutoDelta(model), Y, steps=3, f=len, progress=False)
    res.save(tmp_path / "r.npz")
    back = FitResult.load(tmp_path / "r.npz")
    assert back.info["args_saved"] is False and back.model_args is None and back.model is None
    with pytest.raises(ValueError, match="no model/guide attached"):
        sample_posterior(back, None, None)


def test_bad_input():
    g = AutoDelta(gauss_model)
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        fit(gauss_model, g, Y, steps=0)
    with pytest.raises(ValueError, match="restarts must be a positive integer"):
        fit(gauss_model, g, Y, steps=3, restarts=0)
    with pytest.raises(ValueError, match="tol must be a positive number"):
        fit(gauss_model, g, Y, steps=3, tol=-1.0)
    with pytest.raises(TypeError, match="optimizer must be an optax GradientTransformation"):
        fit(gauss_model, g, Y, steps=3, optimizer="adam")
    with pytest.raises(TypeError, match="init_params must be a dict"):
        fit(gauss_model, g, Y, steps=3, init_params=3)
    with pytest.raises(TypeError, match="loss must have a loss"):
        fit(gauss_model, g, Y, steps=3, loss=object())
    with pytest.raises(TypeError, match="model must be callable"):
        fit(None, g, Y, steps=3)


@pytest.mark.slow  # about 15 s of compilation on two CPU cores
def test_with_the_paper_guide():
    """The library's own guide and bound, with L-BFGS (skipped until they exist)."""
    try:
        from dgpirl_ppl.inference.variational.bound import PaperBound
        from dgpirl_ppl.inference.variational.guides import PaperGuide
        from dgpirl_ppl.models import dgpirl
    except Exception as err:  # the modules are being written alongside
        pytest.skip(f"PaperGuide/PaperBound/models not importable: {err}")
    X, mdp, demos = irl_problem()
    guide = PaperGuide(dgpirl)
    res = fit(
        dgpirl,
        guide,
        X,
        mdp,
        demos,
        steps=30,
        optimizer=optax.lbfgs(),
        loss=PaperBound(),
        progress=False,
    )
    assert all(np.all(np.isfinite(v)) for v in res.params.values())
    assert sample_posterior(res, X, mdp, num_samples=2)["reward"].shape == (2, 9)


@pytest.mark.heavy
def test_sample_posterior_keeps_the_fitted_inducing_set_without_demos():
    """The inducing states come from the training demonstrations (frozen params):
    drawing without demos on the training world reuses them, not a fresh choice."""
    world = dp.worlds.objectworld(size=5, seed=22, placement_prob=0.1)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=8, length=8)
    model = dp.models.dgpirl
    res = fit(model, AutoNormal(model), world.features, world.mdp, demos, steps=3,
              progress=False, layers=(2,), num_inducing=12)  # fmt: skip
    K = res.params["W"].shape[0]
    assert K > 12  # every demonstrated state is an inducing state
    draws = sample_posterior(res, world.features, world.mdp, num_samples=3)
    assert draws["V"].shape == (3, 2, K) and draws["reward"].shape == (3, world.num_states)
    assert np.all(np.isfinite(draws["reward"]))
    # AutoNormal's per-state B and D are the training world's: on a world with
    # other states the guide gives V and f, the model draws B and D given them.
    other = dp.worlds.objectworld(size=6, seed=1)
    moved = sample_posterior(res, other.features, other.mdp, num_samples=2)
    assert moved["V"].shape == (2, 2, K) and moved["B"].shape == (2, other.num_states, 2)
    assert np.all(np.isfinite(moved["reward"]))


def test_restarts_from_one_start_warn():
    """PaperGuide starts from the data alone: under PaperBound restarts repeat one run."""
    from dgpirl_ppl.inference import PaperBound, PaperGuide

    X, mdp, demos = irl_problem()
    model = dp.models.dgpirl
    with pytest.warns(UserWarning, match="restart 2 starts from the same values"):
        res = fit(model, PaperGuide(model), X, mdp, demos, steps=3, restarts=2,
                  loss=PaperBound(), progress=False)  # fmt: skip
    assert res.final_losses[0] == res.final_losses[1]


def test_weight_decay_leaves_frozen_constants_unchanged():
    """Stored-but-untrained constants (W, kernel defaults, lambda) are outside the optimiser."""
    from numpyro.infer import SVI

    from dgpirl_ppl.inference import PaperBound, PaperGuide

    X, mdp, demos = irl_problem()
    model, guide = dp.models.dgpirl, PaperGuide(dp.models.dgpirl)
    svi = SVI(model, guide, optax.sgd(0.0), PaperBound())
    init = svi.get_params(svi.init(jax.random.PRNGKey(0), X, mdp, demos))
    frozen = [k for k in init if k == "W" or k.endswith("_default")]
    assert "W" in frozen and "lambda_default" in frozen and len(frozen) >= 7
    res = fit(model, guide, X, mdp, demos, steps=20, loss=PaperBound(), seed=0,
              optimizer=optax.adamw(0.05, weight_decay=0.5), progress=False)  # fmt: skip
    for k in frozen:
        np.testing.assert_array_equal(res.params[k], init[k], err_msg=k)
    # The trained parameters did move (weight decay included).
    assert not np.allclose(res.params["Z"], init["Z"])
    assert not np.allclose(res.params["paper_f_loc"], init["paper_f_loc"])


@pytest.mark.parametrize("seed", [0, 7, -3, 2**31 - 1, 2**31 + 5, -(2**31) - 1, 2**40])
def test_restart_keys_are_the_documented_split(seed):
    # fit documents restart r's keys as jax.random.split(PRNGKey(seed + r));
    # they are computed by one compiled program where the seed fits in int32,
    # eagerly beyond (a traced seed is int32 without x64).
    from dgpirl_ppl.inference.engine._steps import _restart_keys

    expected = jax.random.split(jax.random.PRNGKey(seed))
    got = _restart_keys(seed)
    np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(expected[0]))
    np.testing.assert_array_equal(np.asarray(got[1]), np.asarray(expected[1]))


@pytest.mark.parametrize("setting", [1, None])
def test_fits_run_with_one_blas_thread(monkeypatch, setting):
    # fit and fit_batch set BLAS's threads to BLAS_THREADS while they run (the
    # compiled steps included, seen here from a callback inside them) and put
    # them back afterwards; None leaves them alone.
    from threadpoolctl import threadpool_info, threadpool_limits

    from dgpirl_ppl.inference.engine import _threads

    def blas_threads():
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    jnp.linalg.cholesky(jnp.eye(2)).block_until_ready()  # jaxlib's LAPACK loaded
    if not blas_threads():
        pytest.skip("no BLAS library that threadpoolctl controls")
    monkeypatch.setattr(_threads, "BLAS_THREADS", _threads.BLAS_THREADS)  # restored after
    dp.inference.set_blas_threads(setting)
    assert dp.inference.get_blas_threads() == setting
    seen = []

    def model():
        x = numpyro.sample("x", dist.Normal(0.0, 1.0))
        jax.debug.callback(lambda _: seen.append(blas_threads()), x)

    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        fit(model, AutoDelta(model), steps=2, progress=False)
        dp.inference.fit_batch(model, AutoDelta(model), [()], steps=2, progress=False)
        assert blas_threads() == before
    assert seen and all(s == ({1} if setting == 1 else before) for s in seen)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "1"])
def test_set_blas_threads_refuses_bad_counts(bad):
    with pytest.raises(ValueError, match="threads must be a positive integer or None"):
        dp.inference.set_blas_threads(bad)


def test_fit_warnings_point_at_the_caller():
    # fit and fit_batch run inside the BLAS-threads wrapper: their warnings
    # still name the line that called them.
    def model():
        x = numpyro.sample("x", dist.Normal(0.0, 1.0))
        numpyro.factor("cliff", jnp.where(x > 3.0, jnp.nan, 0.0))

    same = [{"x_auto_loc": 0.5}, {"x_auto_loc": 0.5}]
    kw = dict(steps=4, progress=False, optimizer=optax.adam(1e6), restarts=2)
    with pytest.warns(Warning) as rec:
        fit(model, AutoDelta(model), init_params=same, **kw)
        dp.inference.fit_batch(model, AutoDelta(model), [()], init_params=[same], **kw)
    kinds = {(w.category, w.filename) for w in rec}
    assert (UserWarning, __file__) in kinds  # the restarts start at one point
    assert (RuntimeWarning, __file__) in kinds  # rejected steps
    assert {w.filename for w in rec} == {__file__}


def _eager_start(model, guide, X, mdp, demos):
    """SVI.init run as NumPyro runs it, eagerly: the reference of the compiled start."""
    from numpyro.infer import SVI

    from dgpirl_ppl.inference import PaperBound
    from dgpirl_ppl.inference.variational.bound import _AtPointValues

    svi = SVI(model, guide, numpyro.optim.SGD(1.0), PaperBound())
    with _AtPointValues():
        state = svi.init(jax.random.PRNGKey(3), X, mdp, demos)
    return svi.optim.get_params(state.optim_state)  # unconstrained, as fit's optimiser holds them


def _fit_start(model, guide, X, mdp, demos):
    from numpyro.infer import SVI

    from dgpirl_ppl.inference import PaperBound
    from dgpirl_ppl.inference.engine.restarts import _start

    svi = SVI(model, guide, numpyro.optim.SGD(1.0), PaperBound())
    params, frozen = _start(svi, jax.random.PRNGKey(3), (X, mdp, demos), None, {})
    return svi, params, frozen


def _needs_concrete_values(features, mdp, demos=None, **options):
    # A parameter initialised by host code on its key: inside jit the key is
    # split from a traced one, so float() raises ConcretizationTypeError (the
    # data-only initialisers run eagerly there and would not).
    numpyro.param("extra", lambda key: float(jax.random.uniform(key)))
    return dp.models.dgpirl(features, mdp, demos, **options)


def _traced_support(features, mdp, demos=None, **options):
    # A parameter whose support is computed from the data: traced, the support's
    # bound is a tracer that init leaves in SVI's constrain_fn.
    top = jnp.max(jnp.asarray(features)) + 1.0
    numpyro.param("extra", 0.5, constraint=dist.constraints.interval(0.0, top))
    return dp.models.dgpirl(features, mdp, demos, **options)


_needs_concrete_values.structure = dp.models.dgpirl.structure
_traced_support.structure = dp.models.dgpirl.structure


@functools.cache
def objectworld_problem():
    """Object world 32x32 with 16 demonstrations: compiled, its kernel variance's
    default would be folded at compile time and differ in the last bit."""
    w = dp.worlds.objectworld(size=32, seed=1)
    return w.features, w.mdp, w.sample_demonstrations(jax.random.PRNGKey(1), num=16, length=8)


@pytest.mark.parametrize(
    "model, problem",
    [(dp.models.dgpirl, irl_problem), (dp.models.dgpirl, objectworld_problem),
     (_needs_concrete_values, irl_problem), (_traced_support, irl_problem)],
    ids=["dgpirl", "dgpirl-objectworld32", "host-init", "traced-support"],
)  # fmt: skip
def test_start_is_numpyros_init(model, problem):
    """fit initialises a PaperGuide inside jax.jit, where XLA drops the planner; the
    parameters are the eager SVI.init's to the bit, and a model that cannot be
    traced at initialisation is initialised eagerly instead."""
    from dgpirl_ppl.inference import PaperGuide

    X, mdp, demos = problem()
    expected = _eager_start(model, PaperGuide(model), X, mdp, demos)
    svi, got, frozen = _fit_start(model, PaperGuide(model), X, mdp, demos)
    assert sorted(got) == sorted(expected)
    for k in expected:
        np.testing.assert_array_equal(got[k], expected[k], err_msg=k)
        assert got[k].dtype == jnp.result_type(expected[k]), k  # strong types: one chunk program
    assert "W" in frozen and "lambda_default" in frozen
    svi.constrain_fn(got)  # holds arrays, not tracers


# -- tail averaging --------------------------------------------------------------
def bowl_model():
    """A bowl at 1 under a wide prior: loss (x - 1)^2 - log N(x; 0, 100)."""
    x = numpyro.sample("x", dist.Normal(0.0, 100.0))
    numpyro.factor("bowl", -((x - 1.0) ** 2))


def _bowl_grad(x):
    return x / 100.0**2 + 2.0 * (x - 1.0)


def _bowl_loss(x):
    return (x - 1.0) ** 2 + 0.5 * (x / 100.0) ** 2 + np.log(100.0 * np.sqrt(2 * np.pi))


def _bowl_fit(x0, steps, lr, average_from=None):
    guide = AutoDelta(bowl_model, init_loc_fn=init_to_value(values={"x": x0}))
    return fit(bowl_model, guide, steps=steps, optimizer=optax.sgd(lr), progress=False,
               average_from=average_from)  # fmt: skip


def test_average_from_returns_the_mean_of_the_tails_iterates():
    """SGD(0.9) overshoots the bowl (x - x* changes sign each step): its iterates,
    recomputed in numpy, straddle the optimum. With average_from=k the fit
    returns the mean of the points steps k..N-1 evaluated, scores it by its own
    loss, and takes the same steps as without."""
    x0, steps, lr, k = -4.0, 30, 0.9, 10
    xs = [x0]
    for _ in range(steps):
        xs.append(xs[-1] - lr * _bowl_grad(xs[-1]))
    plain = _bowl_fit(x0, steps, lr)
    avg = _bowl_fit(x0, steps, lr, average_from=k)
    assert_allclose(plain.params["x_auto_loc"], xs[steps], rtol=1e-12)  # the recursion is fit's
    want = np.mean(xs[k:steps])
    assert_allclose(avg.params["x_auto_loc"], want, rtol=1e-12)
    assert_allclose(avg.final_losses[0], _bowl_loss(want), rtol=1e-12)
    np.testing.assert_array_equal(avg.losses, plain.losses)
    assert avg.info["average_from"] == k and plain.info["average_from"] is None


def test_average_from_leaves_out_points_whose_loss_was_not_finite():
    """The wall model's first step jumps past the wall (a NaN loss, rejected at
    the next step, which backtracks halfway): that point is not averaged. The
    numpy reference replays fit's rule (halve the scale on a rejection, double
    it back on each accepted step)."""
    x0, steps, lr = -4.0, 40, 0.8
    x, good, scale, finite = x0, None, 1.0, []
    for _ in range(steps):
        if x < WALL:
            finite.append(x)
            good, x, scale = x, x - scale * lr * _bowl_grad(x), min(2 * scale, 1.0)
        else:
            x, scale = good + 0.5 * (x - good), scale / 2
    guide = AutoDelta(wall_model, init_loc_fn=init_to_value(values={"x": x0}))
    with pytest.warns(RuntimeWarning, match="rejected 1 of 40 steps"):
        res = fit(wall_model, guide, steps=steps, optimizer=optax.sgd(lr), progress=False,
                  average_from=0)  # fmt: skip
    assert len(finite) == steps - 1
    assert_allclose(res.params["x_auto_loc"], np.mean(finite), rtol=1e-12)


@pytest.mark.parametrize("bad", [-1, 30, 1.5, True, "half"])
def test_bad_average_from_is_refused(bad):
    with pytest.raises(ValueError if isinstance(bad, int) and not isinstance(bad, bool)
                       else TypeError, match="average_from"):  # fmt: skip
        _bowl_fit(-4.0, 30, 0.9, average_from=bad)


# -- the same fit in every process ---------------------------------------------
SITES_CHILD = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import numpyro, numpyro.distributions as dist, optax
from numpyro.infer.autoguide import AutoNormal
from dgpirl_ppl.inference.engine.fit import fit
NAMES = [f"site_{i}" for i in range(8)]
def many_sites():
    for i, name in enumerate(NAMES):
        numpyro.sample(name, dist.Normal(3.0 ** i, 10.0 ** (i - 3)))
res = fit(many_sites, AutoNormal(many_sites), steps=5, optimizer=optax.adam(0.1),
          progress=False, seed=3)
print(json.dumps({"order": list(set(NAMES)), "losses": [float(x).hex() for x in res.losses.ravel()]}))
"""


def _in_process_with_hash_seed(code: str, hash_seed: str) -> dict:
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_trace_elbo_fit_gives_the_same_bits_in_processes_with_other_string_hashes():
    """NumPyro's Trace_ELBO sums its sites' terms in the order of a set of their
    names, which follows the process's string hash; fit sums them in the names'
    order, so the same script gives the same losses to the bit in every process."""
    one, two = (_in_process_with_hash_seed(SITES_CHILD, seed) for seed in ("1", "2"))
    assert one["order"] != two["order"]  # the set's order did change
    assert one["losses"] == two["losses"]


def test_site_ordered_keeps_the_objective_and_leaves_other_losses_alone():
    from dgpirl_ppl.inference.engine.restarts import site_ordered

    plain = Trace_ELBO(num_particles=3)
    ordered = site_ordered(plain)
    assert ordered is not plain and ordered.num_particles == 3
    assert site_ordered(CountingELBO()).__class__ is CountingELBO
    assert site_ordered(Trace_ELBO(sum_sites=False)).sum_sites is False
    guide = AutoNormal(gauss_model)
    y = jnp.asarray([0.5, -1.0, 2.0])
    key = jax.random.PRNGKey(0)
    svi = numpyro.infer.SVI(gauss_model, guide, numpyro.optim.Adam(0.1), plain)
    params = svi.get_params(svi.init(key, y))
    want = plain.loss(key, params, gauss_model, guide, y)
    got = ordered.loss(key, params, gauss_model, guide, y)
    assert_allclose(got, want, rtol=1e-6)
    res = fit(gauss_model, AutoNormal(gauss_model), y, steps=2, progress=False)
    assert res.info["loss"] == "Trace_ELBO"
