"""Expected value difference and friends (the toolkit's ``valuescore``)."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .checks import check_mdp, check_reward, check_start, default_start
from .planning import policy_value, soft_value_iteration, state_action_reward, value_iteration
from .tabular import TabularMDP

__all__ = ["ValueScore", "expected_value_difference", "policy_return", "value_score"]

_PLANNERS = ("standard", "soft")


class ValueScore(NamedTuple):
    """The toolkit's ``valuescore`` triple.

    Attributes:
        evd: ``optimal - learned``, the expected value difference.
        learned: the true-reward value of the policy planned on the learned reward.
        optimal: the true-reward value of the policy planned on the true reward.
    """

    evd: jax.Array
    learned: jax.Array
    optimal: jax.Array


def policy_return(mdp: TabularMDP, policy: Any, reward: Any, start: Any = None) -> jax.Array:
    """Expected discounted return ``sum_s d0(s) V^pi(s)`` from ``start``.

    Equals ``sum_s D_pi(s) sum_a pi(a|s) r(s, a)`` with ``D_pi`` the discounted
    occupancy, which is how the toolkit writes it.

    Args:
        mdp: the MDP.
        policy: (S, A) action probabilities.
        reward: (S,) or (S, A) array.
        start: (S,) start distribution (default: the MDP's ``mdp.start``,
            uniform where it is None).

    Returns:
        () float array.
    """
    reward = check_reward(mdp, reward)
    v = policy_value(mdp, policy, reward)
    return jnp.dot(check_start(mdp, default_start(mdp, start), v.dtype), v)


def _plan(mdp, reward, planner):
    if planner == "standard":
        return value_iteration(mdp, reward).policy
    return soft_value_iteration(mdp, reward).policy


def value_score(
    mdp: TabularMDP,
    true_reward: Any,
    learned_reward: Any,
    planner: str = "standard",
    start: Any = None,
) -> ValueScore:
    """The EVD with both values it is the difference of.

    Args:
        mdp: the MDP.
        true_reward: (S,) or (S, A) array.
        learned_reward: (S,) or (S, A) array.
        planner: ``"standard"`` (greedy value iteration, ties to the first
            action) or ``"soft"`` (soft value iteration's stochastic policy),
            as for :func:`expected_value_difference`.
        start: (S,) start distribution (default: ``mdp.start``, uniform where
            it is None).

    Returns:
        :class:`ValueScore` of () float arrays ``(evd, learned, optimal)``.
    """
    check_mdp(mdp)
    if planner not in _PLANNERS:
        raise ValueError(f"planner must be one of {_PLANNERS}; got {planner!r}")
    true_reward = check_reward(mdp, true_reward, "true_reward")
    learned_reward = check_reward(mdp, learned_reward, "learned_reward")
    r_true = state_action_reward(mdp, true_reward)
    start = default_start(mdp, start)
    optimal = policy_return(mdp, _plan(mdp, true_reward, planner), r_true, start)
    learned = policy_return(mdp, _plan(mdp, learned_reward, planner), r_true, start)
    return ValueScore(optimal - learned, learned, optimal)


def expected_value_difference(
    mdp: TabularMDP,
    true_reward: Any,
    learned_reward: Any,
    planner: str = "standard",
    start: Any = None,
) -> jax.Array:
    """Expected value difference, the toolkit's ``valuescore``.

    .. math::

        EVD = \\sum_s D_{\\pi^*}(s) r(s) - \\sum_s D_{\\hat\\pi}(s) r(s)

    with ``pi*`` planned on the true reward and ``pi_hat`` on the learned one,
    occupancies ``D`` from ``start`` (by default the MDP's own ``mdp.start``,
    uniform where it is None, as in the toolkit), and ``r`` the true
    reward (per state-action: ``sum_a pi(a|s) r(s, a)``).

    Args:
        mdp: the MDP.
        true_reward: (S,) or (S, A) array.
        learned_reward: (S,) or (S, A) array.
        planner: ``"standard"`` (greedy value iteration, ties to the first
            action) or ``"soft"`` (soft value iteration's stochastic policy).
        start: (S,) start distribution (default: ``mdp.start``, uniform where
            it is None).

    Returns:
        () float array, the EVD (>= 0 for the standard planner up to rounding).
    """
    return value_score(mdp, true_reward, learned_reward, planner, start).evd
