"""MMP, MWAL and LEARCH on tiny grid worlds (float64, see tests/conftest.py)."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import jax
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import dgpirl_ppl as dp
from dgpirl_ppl.baselines import BASELINES, LinearRewardModel, learch, mmp, mwal
from dgpirl_ppl.baselines.common import (
    MatchedVisitation,
    VisitationMatch,
    expert_loss,
    expert_visitation,
)
from dgpirl_ppl.worlds.grid import grid_transitions

mwal_module = importlib.import_module("dgpirl_ppl.baselines.mwal")


def tiny_world(kind="blocks", determinism=0.7, seed=0, size=8):
    """An n x n grid whose reward (x5, as the benchmarks) is linear in its features.

    ``"blocks"``: one-hot features of the 2 x 2 blocks; ``"binary"``: 6 random
    binary features, each on with probability 0.3.
    """
    rng = np.random.default_rng(seed)
    succ, probs = grid_transitions(size, determinism)
    mdp = dp.TabularMDP(succ, probs, discount=0.9)
    S = size * size
    if kind == "blocks":
        y, x = np.divmod(np.arange(S), size)
        features = np.eye((size // 2) ** 2)[(y // 2) * (size // 2) + x // 2]
    else:
        features = (rng.random((S, 6)) < 0.3).astype(np.float64)
    reward = 5.0 * features @ rng.normal(size=features.shape[1])
    return mdp, features, reward


def soft_demos(mdp, reward, num=32, length=8, seed=0):
    policy = dp.soft_value_iteration(mdp, reward).policy
    return dp.sample_demonstrations(jax.random.PRNGKey(seed), mdp, policy, num=num, length=length)


@pytest.fixture(scope="module")
def small():
    mdp, features, reward = tiny_world("blocks", 0.7, seed=0, size=6)
    return mdp, features, reward, soft_demos(mdp, reward, num=16, length=6)


# ---------------------------------------------------------------------------
# learning: EVD against a zero reward


#: (method, options, largest EVD as a fraction of the zero reward's). Measured
#: on these worlds: every baseline at 0.2%-19% of it (worst: LEARCH, binary,
#: det 1.0) except MWAL at its default, the published visitation comparison,
#: at 44%-79% (float32 or float64; the published method is weak on 8-step
#: demonstrations); with matched horizons MWAL reaches the others' level.
LEARNERS = [
    ("mmp", {}, 0.25),
    ("learch", {}, 0.25),
    ("learch", {"visitation": "normalized"}, 0.25),
    ("mwal", {}, 0.9),
    ("mwal", {"visitation": "matched"}, 0.25),
]


@pytest.mark.parametrize(("name", "options", "fraction"), LEARNERS)
@pytest.mark.parametrize("kind", ["blocks", "binary"])
@pytest.mark.parametrize("determinism", [0.7, 1.0])
def test_lower_evd_than_zero_reward(name, options, fraction, kind, determinism):
    mdp, features, reward = tiny_world(kind, determinism, seed=0)
    demos = soft_demos(mdp, reward, num=32, length=8)
    model = BASELINES[name](features, mdp, demos, **options)
    evd = float(dp.expected_value_difference(mdp, reward, model.reward))
    evd_zero = float(dp.expected_value_difference(mdp, reward, np.zeros_like(reward)))
    assert evd_zero > 20.0  # 46-86 here
    assert evd <= fraction * evd_zero, (name, evd, evd_zero)


# ---------------------------------------------------------------------------
# outputs, determinism, transfer


@pytest.mark.parametrize("name", sorted(BASELINES))
@pytest.mark.parametrize("visitation", ["default", "toolkit", "normalized", "matched"])
def test_outputs(small, name, visitation):
    mdp, features, _, demos = small
    if name == "mmp" and visitation == "matched":
        pytest.skip("mmp takes no matched visitation (tested below)")
    kwargs = {} if visitation == "default" else {"visitation": visitation}
    model = BASELINES[name](features, mdp, demos, iterations=10, **kwargs)
    assert isinstance(model, LinearRewardModel)
    assert model.method == name
    assert model.weights.shape == (features.shape[1],)
    assert model.reward.shape == (mdp.num_states,)
    assert np.all(np.isfinite(model.reward)) and np.all(np.isfinite(model.weights))
    assert np.isfinite(model.bias)
    assert 1 <= model.iterations <= 10
    assert_array_equal(model.predict(features), model.reward)
    # Deterministic: the same call gives the same numbers, bit for bit.
    again = BASELINES[name](features, mdp, demos, iterations=10, seed=0, **kwargs)
    assert_array_equal(again.reward, model.reward)
    assert_array_equal(again.weights, model.weights)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_predict_transfers_to_new_features(small, name):
    mdp, features, _, demos = small
    model = BASELINES[name](features, mdp, demos, iterations=10)
    new = np.random.default_rng(3).random((50, features.shape[1]))
    z = new @ model.weights + model.bias
    expected = z if model.link == "identity" else -10.0 * np.exp(z - z.max())
    assert_allclose(model.predict(new), expected, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="features must have shape"):
        model.predict(new[:, :-1])
    with pytest.raises(ValueError, match="non-finite"):
        model.predict(np.full_like(new, np.nan))


def test_learch_reward_is_the_toolkits_normalised_cost(small):
    mdp, features, _, demos = small
    model = learch(features, mdp, demos, iterations=15)
    assert model.link == "neg_exp" and model.bias == 0.0
    # r = -exp(z - max z + log 10): the largest cost is exactly 10.
    assert_allclose(model.reward.min(), -10.0, rtol=1e-12)
    assert np.all(model.reward < 0)
    assert model.info["weights_path"].shape == (16, features.shape[1])


# ---------------------------------------------------------------------------
# the formulations


def test_mmp_toolkit_solves_the_toolkits_qp():
    """MMP with visitation='toolkit' reaches the optimum of mmprun.m's QP (SLSQP reference)."""
    optimize = pytest.importorskip("scipy.optimize")
    size, gamma = 6, 0.9  # the fixture's size: its planners are compiled already
    succ, probs = grid_transitions(size, 0.7)
    mdp = dp.TabularMDP(succ, probs, gamma)
    S, A = mdp.num_states, mdp.num_actions
    rng = np.random.default_rng(1)
    features = rng.random((S, 3))
    reward = 5.0 * features @ np.array([1.0, -1.0, 0.5])
    demos = soft_demos(mdp, reward, num=16, length=6)  # the fixture's shapes: no recompiling
    model = mmp(features, mdp, demos, visitation="toolkit", tol=1e-9, iterations=500)
    assert model.info["converged"]

    # The toolkit's program over z = (theta, V, xi): min |theta|^2/2 + xi s.t.
    # V(s) >= F(s) theta + L(s, a) + gamma E V(s'),  xi >= mean(V) - theta.F^T mu_E.
    fb = np.hstack([features, np.ones((S, 1))])
    nf = fb.shape[1]
    f_mu = fb.T @ expert_visitation(demos, S, A, gamma).sum(axis=1)
    loss = expert_loss(demos, S, A)
    rows, lower = [], []
    for s in range(S):
        for a in range(A):
            row = np.zeros(nf + S + 1)
            row[:nf] -= fb[s]
            row[nf + s] += 1.0
            np.add.at(row, nf + succ[s, a], -gamma * probs[s, a])
            rows.append(row)
            lower.append(loss[s, a])
    row = np.zeros(nf + S + 1)
    row[:nf], row[nf : nf + S], row[-1] = f_mu, -1.0 / S, 1.0
    rows.append(row)
    lower.append(0.0)
    G, h = np.asarray(rows), np.asarray(lower)
    z0 = np.concatenate([np.zeros(nf), np.full(S, 20.0), [20.0]])
    res = optimize.minimize(
        lambda z: 0.5 * z[:nf] @ z[:nf] + z[-1],
        z0,
        jac=lambda z: np.concatenate([z[:nf], np.zeros(S), [1.0]]),
        constraints=[{"type": "ineq", "fun": lambda z: G @ z - h, "jac": lambda z: G}],
        method="SLSQP",
        options=dict(maxiter=1000, ftol=1e-14),
    )
    theta = np.append(model.weights, model.bias)
    # SLSQP's constraint tolerance is ~1e-10; the certified duality gap is < 1e-9 |J|.
    assert_allclose(model.info["objective"], res.fun, rtol=1e-7)
    assert_allclose(theta, res.x[:nf], atol=1e-4)
    assert model.info["gap"] <= 1e-8 * abs(model.info["objective"])


def test_mmp_rejects_matched_visitation(small):
    mdp, features, _, demos = small
    with pytest.raises(ValueError, match="visitation must be 'normalized' or 'toolkit'"):
        mmp(features, mdp, demos, visitation="matched")


def test_mwal_toolkit_picks_the_zero_reward_round_on_short_demonstrations():
    """As published, MWAL's closest round is the first (folded weights 0): why we match horizons."""
    mdp, features, reward = tiny_world("blocks", 0.7, seed=0)
    demos = soft_demos(mdp, reward, num=32, length=8)
    toolkit = mwal(features, mdp, demos, visitation="toolkit", constant_rounds="keep")
    assert toolkit.info["round"] == 0
    assert_allclose(toolkit.reward, 0.0, atol=1e-15)
    assert mwal(features, mdp, demos).info["round"] > 0  # the default skips it
    matched = mwal(features, mdp, demos, visitation="matched")
    assert matched.info["round"] > 0
    assert matched.info["feature_gap"].shape == (50,)


def test_mwal_skips_constant_reward_rounds():
    """Round 0 (a zero reward: the plan is only "stay") can lie closest to 8-step
    demonstrations even with matched horizons; it is never the answer."""
    world = dp.worlds.objectworld(size=16, seed=0)
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=64, length=8)
    model = mwal(world.features, world.mdp, demos, visitation="matched")
    gaps = model.info["feature_gap"]
    assert int(np.argmin(gaps)) == 0  # the zero round is closest here ...
    assert model.info["round"] == 1 + int(np.argmin(gaps[1:]))  # ... and skipped
    assert np.ptp(model.reward) > 0
    zero = dp.expected_value_difference(world.mdp, world.reward, np.zeros(world.num_states))
    assert dp.expected_value_difference(world.mdp, world.reward, model.reward) < 0.5 * zero


def test_mwal_scales_features_into_unit_interval(small):
    mdp, features, _, demos = small
    x = np.hstack([features, np.linspace(-3.0, 7.0, mdp.num_states)[:, None]])
    low, scale = mwal_module.unit_scaling(x)
    assert_array_equal(low[:-1], 0.0)
    assert_array_equal(scale[:-1], 1.0)
    assert_allclose([low[-1], scale[-1]], [-3.0, 10.0])
    model = mwal(x, mdp, demos, iterations=10, scaling="unit")
    w = model.info["weights_path"][model.info["round"]]
    assert np.abs(w).sum() <= 1.0 + 1e-12  # a folded simplex point
    unit = np.hstack([(x - low) / scale, np.ones((mdp.num_states, 1))])
    assert_allclose(model.reward, unit @ w, atol=1e-12)


def test_expert_statistics_by_hand():
    succ, probs = grid_transitions(2, 1.0)
    mdp = dp.TabularMDP(succ, probs, 0.5)
    # Trajectory 0: (0, a2) -> (1, a0) -> (1, a0); trajectory 1: (0, a0), then padding.
    demos = dp.Demonstrations([[0, 1, 1], [0, -1, -1]], [[2, 0, 0], [0, -1, -1]], lengths=[3, 1])
    mu = expert_visitation(demos, 4, 5, 0.5)
    expected = np.zeros((4, 5))
    expected[0, 2], expected[1, 0], expected[0, 0] = 0.5, 0.5 * (0.5 + 0.25), 0.5
    assert_allclose(mu, expected)
    loss = expert_loss(demos, 4, 5)
    assert_allclose(loss[0], [0.5, 1.0, 0.5, 1.0, 1.0])  # a0 and a2 once each in 2 visits
    assert_allclose(loss[1], [0.0, 1.0, 1.0, 1.0, 1.0])
    assert_array_equal(loss[2:], 0.0)
    normalized = VisitationMatch(mdp, demos, "normalized")
    assert_allclose(normalized.expert.sum(), 1.0 / (1.0 - 0.5))
    assert_allclose(VisitationMatch(mdp, demos, "toolkit").start, 0.25)


def test_matched_visitation_reproduces_deterministic_demonstrations():
    succ, probs = grid_transitions(6, 1.0)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    actions = np.random.default_rng(0).integers(0, 5, size=mdp.num_states)
    policy = np.eye(5)[actions]
    demos = dp.sample_demonstrations(jax.random.PRNGKey(1), mdp, policy, num=16, length=6)
    demos = dp.Demonstrations(demos.states, demos.actions, lengths=np.arange(16) % 7)
    mu = expert_visitation(demos, mdp.num_states, 5, 0.9).sum(axis=1)
    assert_allclose(MatchedVisitation(mdp, demos)(policy), mu, atol=1e-12)


# ---------------------------------------------------------------------------
# validation


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_validation(small, name):
    mdp, features, _, demos = small
    fit = BASELINES[name]
    with pytest.raises(
        ValueError, match=r"features must have shape \(S, F\) with S = mdp.num_states = 36"
    ):
        fit(features[:-1], mdp, demos)
    with pytest.raises(ValueError, match="features must have shape"):
        fit(features[:, 0], mdp, demos)
    bad = features.copy()
    bad[3, 1] = np.inf
    with pytest.raises(ValueError, match="features contains non-finite values"):
        fit(bad, mdp, demos)
    with pytest.raises(TypeError, match="mdp must be a TabularMDP"):
        fit(features, "grid", demos)
    with pytest.raises(TypeError, match="demos must be Demonstrations"):
        fit(features, mdp, np.asarray(demos.states))
    outside = dp.Demonstrations(np.full((2, 3), 40), np.zeros((2, 3), int))
    with pytest.raises(ValueError, match="demos visit state 40, outside the MDP's 36 states"):
        fit(features, mdp, outside)
    empty = dp.Demonstrations(np.zeros((2, 3), int), np.zeros((2, 3), int), lengths=[0, 0])
    with pytest.raises(ValueError, match="demos hold no valid steps"):
        fit(features, mdp, empty)
    for iterations in (0, 2.5, True):
        with pytest.raises(ValueError, match="iterations must be a positive integer"):
            fit(features, mdp, demos, iterations=iterations)
    with pytest.raises(ValueError, match="seed must be an integer"):
        fit(features, mdp, demos, seed=1.5)
    with pytest.raises(ValueError, match="visitation must be"):
        fit(features, mdp, demos, visitation="horizon")
    with pytest.raises(ValueError, match="start must have shape"):
        fit(features, mdp, demos, visitation="toolkit", start=np.ones(3) / 3)
    with pytest.raises(ValueError, match="start must be a probability distribution"):
        fit(features, mdp, demos, visitation="toolkit", start=np.ones(36))


def test_method_specific_validation(small):
    mdp, features, _, demos = small
    with pytest.raises(ValueError, match="regularization must be positive"):
        mmp(features, mdp, demos, regularization=0.0)
    with pytest.raises(ValueError, match="tol must be non-negative"):
        mmp(features, mdp, demos, tol=-1.0)
    with pytest.raises(ValueError, match="rate must be positive"):
        learch(features, mdp, demos, rate=0.0)
    with pytest.raises(ValueError, match="l1 must be non-negative"):
        learch(features, mdp, demos, l1=-0.1)
    with pytest.raises(ValueError, match="start must be None with visitation='matched'"):
        learch(features, mdp, demos, visitation="matched", start="uniform")


def test_baselines_import_only_the_mdp_layer():
    """docs/design.md: ``baselines`` uses ``mdp`` only (plus numpy/jax/the standard library)."""
    package = Path(importlib.import_module("dgpirl_ppl.baselines").__file__).parent
    allowed = ("numpy", "jax", "dgpirl_ppl.mdp", "__future__", "dataclasses", "typing")
    for path in package.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                ok = any(name == a or name.startswith(a + ".") for a in allowed)
                assert ok, f"{path.name} imports {name}"


def test_the_learner_starts_where_the_mdp_does(small):
    """With ``start=None`` the learner's start is the MDP's own where it has one
    (a gymnasium MDP's), else uniform (the toolkit's, on the paper's worlds)."""
    mdp, _, _, demos = small
    S = mdp.num_states
    assert_allclose(VisitationMatch(mdp, demos, "toolkit").start, np.full(S, 1.0 / S))
    d0 = np.zeros(S)
    d0[[0, 5]] = 0.5
    started = dp.TabularMDP(mdp.successors, mdp.probs, mdp.discount, start=d0)
    assert_allclose(VisitationMatch(started, demos, "toolkit").start, d0)
    assert_allclose(
        VisitationMatch(started, demos, "toolkit", "uniform").start, np.full(S, 1.0 / S)
    )
