"""The paper's bound: an independent float64 transcription, the Monte-Carlo ELBO, optimal G."""

from __future__ import annotations

import jax
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
import pytest
from numpy.testing import assert_allclose
from numpyro.handlers import seed, substitute, trace
from numpyro.infer import SVI, Trace_ELBO, TraceMeanField_ELBO
from scipy.special import logsumexp

import dgpirl_ppl as dp
from dgpirl_ppl.inference import PaperBound, PaperGuide

from ..mdp import reference as ref

JITTER = 1e-6  # gp.JITTER_SCALE for float64, relative to the kernel variance


def _kernel(x1, x2, var, ils, noise, same):
    """The toolkit's ARD SE kernel with uniform input noise (gpirlkernel.m)."""
    d2 = (((x1[:, None, :] - x2[None, :, :]) ** 2) * ils).sum(-1)
    K = var * np.exp(-0.5 * d2) * np.exp(-0.5 * noise * ils.sum())
    if same:
        np.fill_diagonal(K, var)
    return K


def _chol(K, var):
    return np.linalg.cholesky(K + JITTER * var * np.eye(len(K)))


def _reference_bound(p, X, mdp, demos, input_connected=False):
    """L = L_M + L_G - L_KL + L_B - (n m1/2) log(2 pi / lam), from the paper's equations.

    With the model's jitter: B | V has variance Sigma_B + eps I (eps = JITTER * var),
    so L_B = -(lam/2) sum_m tr(Sigma_B + eps I + A G_m A^T).
    """
    g = lambda k: np.asarray(p[k], np.float64)  # noqa: E731
    W = g("W")
    var, ils, noise = (
        float(g("kernel_variance_default")),
        g("kernel_inv_lengthscales_default"),
        float(g("kernel_noise_default")),
    )
    rv, ril, rn = (
        float(g("reward_kernel_variance_default")),
        g("reward_kernel_inv_lengthscales_default"),
        float(g("reward_kernel_noise_default")),
    )
    return _bound_of_layer(
        X, mdp, demos, p,
        K_WW=_kernel(W, W, var, ils, noise, True), K_XW=_kernel(X, W, var, ils, noise, False),
        var=var, lam=float(g("lambda_default")),
        reward_kernel=lambda a, b, same: _kernel(a, b, rv, ril, rn, same), rv=rv,
        input_connected=input_connected,
    )  # fmt: skip


def _bound_of_layer(X, mdp, demos, p, *, K_WW, K_XW, var, lam, reward_kernel, rv,
                    input_connected=False):  # fmt: skip
    """The bound of one latent layer with any kernel: its K_WW and K_XW (no jitter),
    prior variance ``var``; the reward GP's kernel ``reward_kernel(a, b, same)``."""
    n = X.shape[0]
    g = lambda k: np.asarray(p[k], np.float64)  # noqa: E731
    L_WW = _chol(K_WW, var)
    K_WW = L_WW @ L_WW.T
    A = K_XW @ np.linalg.inv(K_WW)
    sigma_b = np.clip(var - np.einsum("sk,sk->s", A, K_XW), 0, None)
    v = g("paper_V_loc")  # (m1, K)
    m1, K = v.shape
    G = np.linalg.inv(np.linalg.inv(K_WW) + lam * A.T @ A)  # closed-form optimum
    D = A @ v.T
    kl = sum(
        0.5 * (np.trace(np.linalg.solve(K_WW, G)) + v[m] @ np.linalg.solve(K_WW, v[m]) - K
               + np.linalg.slogdet(K_WW)[1] - np.linalg.slogdet(G)[1])
        for m in range(m1)
    )  # fmt: skip
    eps = JITTER * var  # the jitter on B's conditional variance (fitc_scale)
    L_B = -0.5 * lam * sum(np.sum(sigma_b + eps) + np.trace(A @ G @ A.T) for _ in range(m1))
    const = -0.5 * n * m1 * np.log(2 * np.pi / lam)
    H = np.concatenate([D, X], 1) if input_connected else D
    Z, f = g("Z"), g("paper_f_loc")
    L_ZZ = _chol(reward_kernel(Z, Z, True), rv)
    K_ZZ = L_ZZ @ L_ZZ.T
    r = reward_kernel(H, Z, False) @ np.linalg.solve(K_ZZ, f)
    L_G = -0.5 * f @ np.linalg.solve(K_ZZ, f) - 0.5 * np.linalg.slogdet(2 * np.pi * K_ZZ)[1]
    P = ref.dense(np.asarray(mdp.successors), np.asarray(mdp.probs))
    q, vv, _ = ref.soft_vi(P, r, mdp.discount)
    logpi = q - logsumexp(q, axis=1, keepdims=True)
    s, a = np.asarray(demos.states), np.asarray(demos.actions)
    L_M = logpi[s, a].sum()
    return L_M + L_G - kl + L_B + const


@pytest.fixture(autouse=True)
def _no_persistent_cache(without_persistent_cache):
    """Every test here runs with JAX's persistent cache off (DESIGN-NOTES.md, "One
    test module of the suite without the persistent cache")."""


@pytest.fixture(scope="module")
def setting():
    w = dp.worlds.objectworld(size=6, seed=3)
    demos = w.sample_demonstrations(jax.random.PRNGKey(1), num=4, length=5)
    return w, demos


def _random_params(guide, w, demos, seed, **kw):
    svi = SVI(dp.models.dgpirl, guide, optax.adam(1e-2), loss=PaperBound())
    params = svi.get_params(svi.init(jax.random.PRNGKey(0), w.features, w.mdp, demos, **kw))
    rng = np.random.default_rng(seed)
    for k in ("paper_V_loc", "paper_f_loc", "Z"):
        params[k] = params[k] + rng.normal(size=params[k].shape)
    return params


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize(
    "kw",
    [
        {"layers": (2,)},
        {"layers": (3,), "input_connected": True},
        {"layers": (6,), "inducing": np.arange(0, 36, 3)},
    ],
)
def test_bound_matches_independent_transcription(setting, seed, kw):
    w, demos = setting
    guide = PaperGuide(dp.models.dgpirl)
    params = _random_params(guide, w, demos, seed, **kw)
    loss = PaperBound().loss(
        jax.random.PRNGKey(5), params, dp.models.dgpirl, guide, w.features, w.mdp, demos, **kw
    )
    expected = _reference_bound(
        params, np.asarray(w.features), w.mdp, demos, kw.get("input_connected", False)
    )
    assert_allclose(-loss, expected, rtol=1e-7, atol=1e-6)
    # Deterministic: another key, the same number.
    again = PaperBound().loss(
        jax.random.PRNGKey(9), params, dp.models.dgpirl, guide, w.features, w.mdp, demos, **kw
    )
    assert float(again) == float(loss)


#: A setting where the jitter dominates Var_q[B]: the inducing states are all the
#: states and the kernel is noise-free (Sigma_B ~ 0), and lambda is ~3e8 (so
#: A G A^T ~ 1/lambda is far below eps ~ 2e-6). The jitter's share of the bound,
#: (lambda/2) n m eps ~ 2.4e4, is then ~60 standard errors of a 400-draw mean.
JITTERY = {"inducing": np.arange(36), "noise": False, "lambda_factor": 5e8}


def _jitter_term(params, n, m):
    """(lambda/2) n m eps: what E_q[log p(D | B)] loses to the jitter on B | V."""
    lam, var = float(params["lambda_default"]), float(params["kernel_variance_default"])
    return 0.5 * lam * n * m * JITTER * var


@pytest.mark.parametrize("jittery", [False, True], ids=["default", "jitter-dominated"])
@pytest.mark.parametrize("elbo", [Trace_ELBO, TraceMeanField_ELBO])
def test_monte_carlo_elbo_agrees(setting, elbo, jittery):
    """SVI's stochastic ELBO with the same guide estimates the same bound (4 standard errors).

    In the jitter-dominated setting a bound that left out the jitter on B | V
    (the guide's Var_q[B] without it) would be ~60 standard errors off."""
    w, demos = setting
    guide = PaperGuide(dp.models.dgpirl)
    kw = {"layers": (2,), **(JITTERY if jittery else {})}
    params = _random_params(guide, w, demos, 0, **kw)
    exact = -float(
        PaperBound().loss(
            jax.random.PRNGKey(0), params, dp.models.dgpirl, guide, w.features, w.mdp, demos, **kw
        )
    )
    one = elbo(num_particles=1)
    keys = jax.random.split(jax.random.PRNGKey(2), 400)
    draws = -np.asarray(
        jax.lax.map(
            lambda k: one.loss(k, params, dp.models.dgpirl, guide, w.features, w.mdp, demos, **kw),
            keys,
        )
    )
    se = draws.std(ddof=1) / np.sqrt(len(draws))
    assert se > 0
    assert abs(draws.mean() - exact) < 4 * se, (draws.mean(), exact, se)
    if jittery:  # the test can see the jitter term
        assert _jitter_term(params, w.num_states, 2) > 20 * se


def test_guide_variance_of_b_is_that_of_its_draws(setting):
    """The Var_q[B] the guide reports to PaperBound is the variance of its B draws,
    jitter included: q(B | V) has the model's B | V scale, sqrt(Sigma_B + eps)."""
    w, demos = setting
    guide = PaperGuide(dp.models.dgpirl)
    kw = {"layers": (2,), **JITTERY}
    params = _random_params(guide, w, demos, 0, **kw)
    args = (w.features, w.mdp, demos)
    gtr = trace(seed(substitute(guide, data=params), 0)).get_trace(*args, **kw)
    mtr = trace(seed(substitute(dp.models.dgpirl, data=params), 0)).get_trace(*args, **kw)
    q_scale, p_scale = (np.asarray(tr["B"]["fn"].base_dist.scale) for tr in (gtr, mtr))
    assert_allclose(q_scale, p_scale, rtol=1e-12)
    eps = JITTER * float(params["kernel_variance_default"])
    assert np.all(q_scale**2 >= eps * (1 - 1e-12))  # Sigma_B ~ 0 here: the jitter is most of it
    var_b = np.asarray(gtr["B"]["fn"].base_dist.marginal_variance)
    B = np.asarray(guide.sample_posterior(jax.random.PRNGKey(3), params, *args,
                                          sample_shape=(4000,), **kw)["B"])  # fmt: skip
    # 4000 draws: each sample variance is within ~2.2% (one s.d.) of the truth;
    # without the jitter var_b would be a factor 1.9 to 3 too small here.
    ratio = B.var(0, ddof=1) / var_b
    assert np.all(np.abs(ratio - 1) < 0.12), (ratio.min(), ratio.max())
    assert abs(ratio.mean() - 1) < 0.01


def test_optimal_covariance_is_the_maximum(setting):
    w, demos = setting
    kw = {"layers": (2,)}
    opt_guide = PaperGuide(dp.models.dgpirl)
    params = _random_params(opt_guide, w, demos, 0, **kw)
    full = PaperGuide(dp.models.dgpirl, covariance="full")
    base = SVI(dp.models.dgpirl, full, optax.adam(1e-2), loss=PaperBound())
    full_params = base.get_params(base.init(jax.random.PRNGKey(0), w.features, w.mdp, demos, **kw))
    # Put the closed-form G's Cholesky factor into the free guide.
    gtr = trace(seed(substitute(opt_guide, data=params), 0)).get_trace(
        w.features, w.mdp, demos, **kw
    )
    chol = gtr["V"]["fn"].base_dist.scale_tril
    for k in params:
        full_params[k] = params[k]
    full_params["paper_V_scale_tril"] = chol

    def bound(L):
        p = dict(full_params, paper_V_scale_tril=L)
        return -PaperBound().loss(
            jax.random.PRNGKey(0), p, dp.models.dgpirl, full, w.features, w.mdp, demos, **kw
        )

    b0 = bound(chol)
    assert_allclose(
        b0,
        -PaperBound().loss(
            jax.random.PRNGKey(0),
            params,
            dp.models.dgpirl,
            opt_guide,
            w.features,
            w.mdp,
            demos,
            **kw,
        ),
        rtol=1e-10,
    )
    grad = jax.grad(bound)(chol)
    mask = np.tril(np.ones(chol.shape[-2:]))
    assert np.abs(np.asarray(grad) * mask).max() < 1e-6 * max(1.0, float(np.abs(chol).max()))
    rng = np.random.default_rng(0)
    for _ in range(3):
        pert = chol + 1e-2 * np.tril(rng.normal(size=chol.shape))
        assert bound(pert) < b0


def test_bound_terms_name_the_paper_terms(setting):
    w, demos = setting
    guide = PaperGuide(dp.models.dgpirl)
    params = _random_params(guide, w, demos, 0, layers=(2,))
    negated = PaperBound(sum_sites=False).loss(
        jax.random.PRNGKey(0), params, dp.models.dgpirl, guide,
        w.features, w.mdp, demos, layers=(2,),
    )  # fmt: skip
    terms = {name: -value for name, value in negated.items()}
    assert set(terms) == {"V", "B", "D", "f", "demos"}
    assert float(terms["B"]) == 0.0 and float(terms["V"]) < 0  # -KL
    assert_allclose(
        terms["demos"],
        dp.maxent_log_likelihood(w.mdp, _reward(params, guide, w, demos), demos),
        rtol=1e-9,
    )


def test_bound_terms_and_point_values_of_a_fit_result(setting):
    """``bound_terms(result)`` and ``point_values(result)``: the long calls, at the fit."""
    from dgpirl_ppl.inference import bound_terms, fit, point_values

    w, demos = setting
    guide = PaperGuide(dp.models.dgpirl)
    res = fit(dp.models.dgpirl, guide, w.features, w.mdp, demos, steps=3, progress=False,
              optimizer=optax.adam(0.05), loss=PaperBound(), layers=(2,))  # fmt: skip
    params = {k: jax.numpy.asarray(v) for k, v in res.params.items()}
    args = (w.features, w.mdp, demos)
    long = bound_terms(jax.random.PRNGKey(0), params, res.model, guide, *args, layers=(2,))
    short = bound_terms(res)
    assert set(short) == set(long)
    for name in long:
        assert_allclose(short[name], long[name], rtol=1e-12)
    assert_allclose(-sum(short.values()), res.final_losses[res.best_restart], rtol=1e-9)
    with pytest.raises(TypeError, match="FitResult alone"):
        bound_terms(res, params)
    long_pv = point_values(guide, params, *args, layers=(2,))
    short_pv = point_values(res)
    assert set(short_pv) == set(long_pv)
    for name in long_pv:
        assert_allclose(short_pv[name], long_pv[name], rtol=1e-12)
    other = dp.worlds.objectworld(size=5, seed=4)
    assert point_values(res, other.features, other.mdp, None)["D"].shape == (25, 2)


def test_a_guide_site_the_model_lacks_is_refused(setting):
    w, demos = setting
    paper = PaperGuide(dp.models.dgpirl)
    params = _random_params(paper, w, demos, 0, layers=(2,))

    def extra_guide(*args, **kwargs):
        out = paper(*args, **kwargs)
        numpyro.sample("not_in_model", dist.Normal(0.0, 1.0))
        return out

    with pytest.raises(ValueError, match="the guide's site 'not_in_model' is not a sample site"):
        PaperBound().loss(
            jax.random.PRNGKey(0), params, dp.models.dgpirl, extra_guide,
            w.features, w.mdp, demos, layers=(2,),
        )  # fmt: skip


def _reward(params, guide, w, demos):
    fit = type(
        "Fit",
        (),
        {
            "params": params,
            "model": dp.models.dgpirl,
            "guide": guide,
            "model_kwargs": {"layers": (2,)},
        },
    )
    return dp.inference.predict_reward(fit, w.features, w.mdp)


_LAPACK = ("triangular_solve", "cholesky", "lu", "qr", "eigh", "svd")


def _batched_lapack_calls(jaxpr) -> list:
    """(primitive, operand shapes) of every LAPACK call in ``jaxpr`` with a batch dimension."""
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name in _LAPACK and any(v.aval.ndim > 2 for v in eqn.invars):
            found.append((eqn.primitive.name, [v.aval.shape for v in eqn.invars]))
        for param in eqn.params.values():
            for sub in param if isinstance(param, (list, tuple)) else [param]:
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    found += _batched_lapack_calls(inner)
    return found


@pytest.mark.parametrize("covariance", ["optimal", "diagonal", "full"])
def test_training_step_makes_no_batched_lapack_call(setting, covariance):
    """A (m, K, K) stack of factors would make batched LAPACK calls, which deadlock
    XLA:CPU's thread pool with jaxlib 0.10 (DESIGN-NOTES.md); one wide solve is exact."""
    w, demos = setting
    guide = PaperGuide(dp.models.dgpirl, covariance=covariance)
    svi = SVI(dp.models.dgpirl, guide, optax.adam(1e-2), loss=PaperBound())
    kw = {"layers": (3, 2)}
    state = svi.init(jax.random.PRNGKey(0), w.features, w.mdp, demos, **kw)
    closed = jax.make_jaxpr(lambda s: svi.update(s, w.features, w.mdp, demos, **kw))(state)
    assert _batched_lapack_calls(closed.jaxpr) == []
    # the walk does see LAPACK calls (so an empty list is not vacuous)
    assert "triangular_solve" in str(closed.jaxpr)


def _terms(model, guide, params, w, demos, **kw):
    neg = PaperBound(sum_sites=False).loss(
        jax.random.PRNGKey(0), params, model, guide, w.features, w.mdp, demos, **kw
    )
    return {name: float(-value) for name, value in neg.items()}


def test_scale_and_mask_reach_every_term(setting):
    """numpyro.handlers.scale multiplies every term (KLs by the guide's scale, the rest by
    the model's); a mask on the model removes every term, the KLs and the L_B correction
    included."""
    w, demos = setting
    guide = PaperGuide(dp.models.dgpirl)
    params = _random_params(guide, w, demos, 0, layers=(2,))
    base = _terms(dp.models.dgpirl, guide, params, w, demos, layers=(2,))
    scaled = _terms(
        numpyro.handlers.scale(dp.models.dgpirl, 3.0),
        numpyro.handlers.scale(guide, 3.0),
        params, w, demos, layers=(2,),
    )  # fmt: skip
    assert set(scaled) == set(base)
    for name in base:
        assert_allclose(scaled[name], 3.0 * base[name], rtol=1e-12, atol=1e-12, err_msg=name)
    masked = _terms(numpyro.handlers.mask(dp.models.dgpirl, mask=False), guide, params, w, demos,
                    layers=(2,))  # fmt: skip
    assert set(masked) == set(base) and base["V"] < 0 and base["D"] != 0
    assert all(value == 0.0 for value in masked.values()), masked


def test_model_guide_mismatch_names_the_site(setting):
    w, demos = setting
    paper = PaperGuide(dp.models.dgpirl)
    params = _random_params(paper, w, demos, 0, layers=(2,))

    def without_f(*args, **kwargs):
        with numpyro.handlers.block(hide=["f"]):
            return paper(*args, **kwargs)

    with pytest.raises(ValueError, match="the guide has no site 'f' of the model"):
        _terms(dp.models.dgpirl, without_f, params, w, demos, layers=(2,))


def test_a_guide_without_closed_form_terms_is_refused(setting):
    """AutoNormal's q(f) is a diagonal Gaussian: no closed-form KL against N(0, K_ZZ), so
    PaperBound cannot be exact and says so (Trace_ELBO is the loss for such guides)."""
    from numpyro.infer.autoguide import AutoNormal

    w, demos = setting
    model = dp.models.dgpirl
    guide = AutoNormal(model)
    args = (w.features, w.mdp, demos)
    svi = SVI(model, guide, optax.adam(1e-2), loss=Trace_ELBO())
    params = svi.get_params(svi.init(jax.random.PRNGKey(0), *args, layers=(2,)))
    with pytest.raises(ValueError, match="no closed-form KL between the guide's q"):
        _terms(model, guide, params, w, demos, layers=(2,))


def _matern(a, b, var, ils):
    """Matérn-5/2, transcribed directly."""
    r = np.sqrt(5.0 * (((a[:, None, :] - b[None, :, :]) ** 2) * ils).sum(-1))
    return var * (1 + r + r**2 / 3) * np.exp(-r)


def test_a_variant_with_another_latent_kernel_keeps_the_paper_bound(setting):
    """A program built from the blocks with a Matérn-5/2 latent layer: PaperGuide reads
    A, K_WW and lambda off the model's sites, and PaperBound is the paper's bound for
    that kernel (the transcription above, with the Matérn matrices)."""
    from ..models.test_structure import matern_variant

    w, demos = setting
    guide = PaperGuide(matern_variant)
    svi = SVI(matern_variant, guide, optax.adam(1e-2), loss=PaperBound())
    params = svi.get_params(svi.init(jax.random.PRNGKey(0), w.features, w.mdp, demos))
    rng = np.random.default_rng(0)
    for k in ("paper_V_loc", "paper_f_loc", "Z"):
        params[k] = params[k] + rng.normal(size=params[k].shape)
    loss = PaperBound().loss(
        jax.random.PRNGKey(5), params, matern_variant, guide, w.features, w.mdp, demos
    )
    X = np.asarray(w.features, np.float64)
    W, ils = X[::2], np.ones(X.shape[1])
    expected = _bound_of_layer(
        X, w.mdp, demos, params,
        K_WW=_matern(W, W, 1.0, ils), K_XW=_matern(X, W, 1.0, ils), var=1.0, lam=50.0,
        reward_kernel=lambda a, b, same: _kernel(a, b, 1.0, np.ones(2), 0.0, same), rv=1.0,
    )  # fmt: skip
    assert_allclose(-loss, expected, rtol=1e-7, atol=1e-6)
