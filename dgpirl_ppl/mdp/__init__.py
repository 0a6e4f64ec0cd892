"""Tabular MDPs and planning. Knows nothing of GPs or NumPyro."""

from __future__ import annotations

from .demos import (
    Demonstrations,
    demonstration_bucket,
    sample_demonstrations,
    state_action_counts,
)
from .features import state_action_features
from .gymnasium import gymnasium_features, gymnasium_reward
from .metrics import ValueScore, expected_value_difference, policy_return, value_score
from .planning import (
    ConvergenceWarning,
    Solution,
    occupancy,
    policy_value,
    soft_value_iteration,
    value_iteration,
    warm_starts,
)
from .tabular import TabularMDP

__all__ = [
    "ConvergenceWarning",
    "Demonstrations",
    "ValueScore",
    "demonstration_bucket",
    "expected_value_difference",
    "gymnasium_features",
    "gymnasium_reward",
    "policy_return",
    "sample_demonstrations",
    "state_action_counts",
    "state_action_features",
    "value_score",
    "Solution",
    "TabularMDP",
    "occupancy",
    "policy_value",
    "soft_value_iteration",
    "value_iteration",
    "warm_starts",
]
