"""State-action features: a state's next to an action's, and what a model learns from them."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from dgpirl_ppl.mdp import state_action_features


def test_the_states_features_next_to_the_actions_one_hot():
    X = np.arange(6.0).reshape(3, 2)
    out = state_action_features(X, 4)
    assert out.shape == (3, 4, 6) and out.dtype == np.float64
    for s in range(3):
        for a in range(4):
            assert_array_equal(out[s, a], np.concatenate([X[s], np.eye(4)[a]]))


def test_action_features_of_ones_own():
    X, G = np.eye(2), np.array([[1.0, -1.0], [0.5, 2.0], [0.0, 0.0]])
    out = state_action_features(X, 3, actions=G)
    assert out.shape == (2, 3, 4)
    assert_array_equal(out[1, 0], [0.0, 1.0, 1.0, -1.0])
    assert_array_equal(out[0, 2], [1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("features", "num_actions", "actions", "match"),
    [
        (np.ones(3), 2, None, "features must have shape"),
        (np.full((2, 2), np.nan), 2, None, "features must be finite"),
        (np.ones((2, 2)), 0, None, "num_actions must be a positive integer"),
        (np.ones((2, 2)), True, None, "num_actions must be a positive integer"),
        (np.ones((2, 2)), 2.0, None, "num_actions must be a positive integer"),
        (np.ones((2, 2)), 3, np.eye(2), r"actions must have shape \(A, G\) = \(3, G\)"),
        (np.ones((2, 2)), 2, np.full((2, 1), np.inf), "actions must be finite"),
    ],
)
def test_bad_input_is_named(features, num_actions, actions, match):
    with pytest.raises(ValueError, match=match):
        state_action_features(features, num_actions, actions=actions)
