"""Demonstrations: validation, padding, and rollouts that follow the policy."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from numpy.testing import assert_array_equal

import dgpirl_ppl as dp

from . import reference as ref


@pytest.fixture(scope="module")
def small():
    succ, probs = ref.random_mdp(11, 6, 3, 2)
    return dp.TabularMDP(succ, probs, 0.9), ref.dense(succ, probs)


def test_container_and_padding(small):
    mdp, _ = small
    states = np.array([[0, 1, 2], [3, -1, -1]])
    actions = np.array([[1, 0, 2], [0, -1, -1]])
    demos = dp.Demonstrations(states, actions, lengths=[3, 1])
    assert demos.num == 2 and demos.length == 3 and len(demos) == 2
    assert_array_equal(demos.mask, [[True, True, True], [True, False, False]])
    arr = np.asarray(demos.as_array())
    assert_array_equal(arr[1, 1:], -1)
    back = dp.Demonstrations.from_array(arr)
    assert_array_equal(back.lengths, [3, 1])
    demos.validate(mdp)
    # Padding contributes nothing to the likelihood.
    r = np.random.default_rng(0).normal(size=6)
    full = dp.maxent_log_likelihood(mdp, r, dp.Demonstrations(states[:1], actions[:1]))
    first = dp.maxent_log_likelihood(mdp, r, dp.Demonstrations(states[1:, :1], actions[1:, :1]))
    np.testing.assert_allclose(dp.maxent_log_likelihood(mdp, r, demos), full + first, rtol=1e-12)


@pytest.mark.parametrize(
    "states, actions, lengths, exc, match",
    [
        (
            np.zeros((2, 3, 1)),
            np.zeros((2, 3, 1)),
            None,
            ValueError,
            r"states must have shape \(N, T\)",
        ),
        (np.zeros((2, 3)), np.zeros((2, 4)), None, ValueError, "actions must have the same shape"),
        (
            np.zeros((2, 3)) + 0.5,
            np.zeros((2, 3)),
            None,
            TypeError,
            "states must be an integer array",
        ),
        (
            np.zeros((2, 3), int),
            np.zeros((2, 3), int),
            [3],
            ValueError,
            r"lengths must have shape \(N,\)",
        ),
        (
            np.zeros((2, 3), int),
            np.zeros((2, 3), int),
            [4, 1],
            ValueError,
            r"lengths must lie in \[0, T\]",
        ),
        (
            -np.ones((2, 3), int),
            np.zeros((2, 3), int),
            None,
            ValueError,
            "states must be non-negative",
        ),
        (
            np.zeros((2, 3), int),
            -np.ones((2, 3), int),
            None,
            ValueError,
            "actions must be non-negative",
        ),
    ],
)
def test_container_errors(states, actions, lengths, exc, match):
    with pytest.raises(exc, match=match):
        dp.Demonstrations(states, actions, lengths)


def test_validate_against_mdp(small):
    mdp, _ = small
    with pytest.raises(ValueError, match="visit state 6, outside the MDP's 6 states"):
        dp.Demonstrations([[6]], [[0]]).validate(mdp)
    with pytest.raises(ValueError, match="take action 3, outside the MDP's 3 actions"):
        dp.Demonstrations([[0]], [[3]]).validate(mdp)
    with pytest.raises(ValueError, match="padding"):
        dp.Demonstrations.from_array(np.array([[[-1, -1], [0, 0]]]))


def test_sample_follows_policy_and_dynamics(small):
    """Empirical action and transition frequencies match pi and P (binomial 5-sigma bands)."""
    mdp, P = small
    S, A = mdp.num_states, mdp.num_actions
    rng = np.random.default_rng(1)
    pi = rng.dirichlet(np.ones(A), size=S)
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, pi, num=4000, length=6)
    s, a = np.asarray(demos.states), np.asarray(demos.actions)
    assert s.shape == (4000, 6) and s.min() >= 0 and s.max() < S and a.max() < A
    counts = np.zeros((S, A))
    np.add.at(counts, (s.ravel(), a.ravel()), 1)
    n = counts.sum(1, keepdims=True)
    sd = np.sqrt(pi * (1 - pi) / n)
    assert np.all(np.abs(counts / n - pi) <= 5 * sd + 1e-12)
    # Transitions: next states follow P(. | s, a).
    trans = np.zeros((S, A, S))
    np.add.at(trans, (s[:, :-1].ravel(), a[:, :-1].ravel(), s[:, 1:].ravel()), 1)
    m = trans.sum(-1, keepdims=True)
    ok = m[..., 0] > 50
    emp = trans / np.maximum(m, 1)
    sd = np.sqrt(np.clip(P * (1 - P), 0, None) / np.maximum(m, 1))
    assert np.all((np.abs(emp - P) <= 5 * sd + 1e-12)[ok])
    # Uniform start by default.
    first = np.bincount(s[:, 0], minlength=S) / 4000
    assert np.all(np.abs(first - 1 / S) <= 5 * np.sqrt((1 / S) * (1 - 1 / S) / 4000))


def test_sample_start_and_determinism(small):
    mdp, _ = small
    pi = np.full((6, 3), 1 / 3)
    d1 = dp.sample_demonstrations(jax.random.PRNGKey(5), mdp, pi, num=8, length=4, start=2)
    assert_array_equal(d1.states[:, 0], 2)
    d2 = dp.sample_demonstrations(jax.random.PRNGKey(5), mdp, pi, num=8, length=4, start=2)
    assert_array_equal(d1.states, d2.states)
    assert_array_equal(d1.actions, d2.actions)
    with pytest.raises(ValueError, match="num must be a positive integer"):
        dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, pi, num=0)
    with pytest.raises(ValueError, match="length must be a positive integer"):
        dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, pi, length=2.5)
    with pytest.raises(ValueError, match=r"start state must lie in \[0, 6\)"):
        dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, pi, start=9)


def test_state_action_counts(small):
    mdp, _ = small
    demos = dp.Demonstrations([[0, 1, 1], [1, 1, 5]], [[2, 0, 0], [0, 0, 1]], lengths=[3, 2])
    c = np.asarray(dp.state_action_counts(demos, 6, 3))
    assert c[1, 0] == 4 and c[0, 2] == 1 and c[5, 1] == 0 and c.sum() == 5
