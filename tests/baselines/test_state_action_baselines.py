"""MMP, MWAL and LEARCH on state-action features (S, A, F): a state-action reward (S, A).

Their feature expectations become expectations over state-action
visitations: the expert's ``mu_E(s, a)``, the learner's ``D(s) pi(a|s)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

import dgpirl_ppl as dp
from dgpirl_ppl.baselines import BASELINES
from dgpirl_ppl.baselines.common import (
    VISITATIONS,
    VisitationMatch,
    expert_visitation,
    feature_expectations,
)
from tests.models.test_state_action import A, S, best_state_reward_evd, tiny_world


@pytest.fixture(scope="module")
def world():
    return tiny_world()


@pytest.fixture(scope="module")
def objectworld():
    w = dp.worlds.objectworld(size=5, seed=0)
    demos = w.sample_demonstrations(jax.random.PRNGKey(0), num=8, length=8)
    return w.mdp, np.asarray(w.features, np.float64), demos


def test_state_action_feature_expectations_are_the_brute_force_ones(world):
    mdp, _, demos, _, _ = world
    X = np.random.default_rng(0).normal(size=(S, A, 3))
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    want = np.zeros(3)
    for i, t in np.ndindex(states.shape):
        want += mdp.discount**t * X[states[i, t], actions[i, t]] / demos.num
    mu = expert_visitation(demos, S, A, mdp.discount)
    assert_allclose(feature_expectations(X, mu), want, rtol=1e-12)
    # state features: the state visitation's, as before
    assert_allclose(feature_expectations(X[:, 0], mu.sum(1)), X[:, 0].T @ mu.sum(1))


@pytest.mark.parametrize("visitation", VISITATIONS)
def test_the_learners_state_action_visitation_is_d_times_pi(world, visitation):
    mdp, _, demos, _, _ = world
    policy = np.random.default_rng(1).dirichlet(np.ones(A), size=S)
    state = VisitationMatch(mdp, demos, visitation)
    pairs = VisitationMatch(mdp, demos, visitation, state_action=True)
    d = state.of_policy(policy)
    assert_allclose(pairs.of_policy(policy), d[:, None] * policy, rtol=1e-12)
    assert_allclose(pairs.expert.sum(1), state.expert, rtol=1e-12)
    # brute force: D(s) pi(a|s) from the dense (I - gamma P_pi^T)^-1 d0
    if visitation != "matched":
        P = np.asarray(mdp.to_dense())
        P_pi = np.einsum("sa,sat->st", policy, P)
        D = np.linalg.solve(np.eye(S) - mdp.discount * P_pi.T, state.start)
        assert_allclose(pairs.of_policy(policy), D[:, None] * policy, rtol=1e-10)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_state_features_repeated_per_action_learn_the_state_reward(objectworld, name):
    mdp, X, demos = objectworld
    state = BASELINES[name](X, mdp, demos)
    pairs = BASELINES[name](np.repeat(X[:, None], mdp.num_actions, 1), mdp, demos)
    assert pairs.reward.shape == (mdp.num_states, mdp.num_actions)
    assert pairs.num_actions == mdp.num_actions and state.num_actions is None
    assert_allclose(pairs.weights, state.weights, rtol=1e-6, atol=1e-10)
    assert_allclose(pairs.reward, np.repeat(state.reward[:, None], mdp.num_actions, 1),
                    rtol=1e-6, atol=1e-10)  # fmt: skip


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_a_state_action_baseline_recovers_the_preference(world, name):
    mdp, r_true, demos, X_s, X_sa = world
    zero = float(dp.mdp.expected_value_difference(mdp, r_true, np.zeros(S)))
    bound = best_state_reward_evd(mdp, r_true)
    state = BASELINES[name](X_s, mdp, demos)
    pairs = BASELINES[name](X_sa, mdp, demos)
    evd_state = float(dp.mdp.expected_value_difference(mdp, r_true, state.reward))
    evd_pairs = float(dp.mdp.expected_value_difference(mdp, r_true, pairs.reward))
    assert bound <= evd_state + 1e-9 < zero
    assert evd_pairs < 0.1 * bound, (evd_pairs, bound)
    greedy = dp.mdp.value_iteration(mdp, jnp.asarray(pairs.reward)).policy
    assert np.argmax(greedy[0]) == np.argmax(r_true[0]) == 1


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_a_state_action_baseline_predicts_state_action_features_only(world, name):
    mdp, _, demos, X_s, X_sa = world
    pairs = BASELINES[name](X_sa, mdp, demos, iterations=3)
    new = X_sa[[3, 1]]
    assert pairs.predict(new).shape == (2, A)
    if pairs.link == "identity":  # LEARCH normalises the costs per world
        assert_allclose(pairs.predict(new), pairs.reward[[3, 1]])
    msg = r"features must have shape \(S', A, F\) = \(S', 2, 8\)"
    for bad in (X_sa[:2, 0], np.zeros((2, 3, 8)), np.zeros((2, 2, 7))):
        with pytest.raises(ValueError, match=msg):
            pairs.predict(bad)
    state = BASELINES[name](X_s, mdp, demos, iterations=3)
    with pytest.raises(ValueError, match=r"features must have shape \(S', F\) with F = 4"):
        state.predict(np.repeat(X_s[:, None], A, 1))
    with pytest.raises(ValueError, match=r"\(S, A, F\) with A = mdp.num_actions = 2"):
        BASELINES[name](np.zeros((S, 3, 8)), mdp, demos)
