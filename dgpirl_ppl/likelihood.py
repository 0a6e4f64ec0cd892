"""The MaxEnt-IRL likelihood: a function, a NumPyro distribution and a factor helper.

Under MaxEnt IRL (Ziebart et al. 2008, in the soft form used by GPIRL and
DGP-IRL, paper eq. 3) a demonstrated step (s, a) has probability
``pi(a|s) = exp(Q(s, a) - V(s))`` with Q, V from soft value iteration on the
reward, so the log-likelihood of demonstrations M is

.. math::

    \\log p(M | r) = \\sum_{h, t} Q(s_{h,t}, a_{h,t}) - V(s_{h,t}).

Its gradient in a per-state reward is ``counts - (I - gamma P_pi^T)^-1 init``
(docs/design.md); JAX obtains it through the implicit fixed-point gradient of
:func:`~dgpirl_ppl.mdp.soft_value_iteration`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpyro
from numpyro.distributions import Distribution, constraints

from .mdp import Demonstrations, TabularMDP, soft_value_iteration
from .mdp.checks import check_mdp, check_reward, check_start, default_start, solver_options
from .mdp.demos import rollout

__all__ = ["MaxEntIRL", "maxent_irl_factor", "maxent_log_likelihood", "as_demonstrations"]


def as_demonstrations(demos: Any, mdp: TabularMDP, name: str = "demos") -> Demonstrations:
    """Accept :class:`Demonstrations` or an (N, T, 2) array; check it against ``mdp``.

    Args:
        demos: :class:`Demonstrations`, or an (N, T, 2) integer array of
            (state, action) pairs with -1 marking padding.
        mdp: the MDP the states and actions must lie in.
        name: the argument's name in error messages.
    """
    if isinstance(demos, Demonstrations):
        return demos.validate(mdp, name)
    if isinstance(demos, jax.core.Tracer):
        # Traced (N, T, 2) pairs inside jit: index checks are impossible here.
        if demos.ndim != 3 or demos.shape[-1] != 2:
            raise ValueError(f"{name} must have shape (N, T, 2); got {demos.shape}")
        obj = object.__new__(Demonstrations)
        valid = demos[..., 0] >= 0
        obj.states = jnp.where(valid, demos[..., 0], 0).astype(jnp.int32)
        obj.actions = jnp.where(valid, demos[..., 1], 0).astype(jnp.int32)
        obj.lengths = valid.sum(-1).astype(jnp.int32)
        return obj
    return Demonstrations.from_array(demos).validate(mdp, name)


def _trajectory_log_prob(log_policy: jax.Array, pairs: jax.Array) -> jax.Array:
    """Sum of log pi(a|s) over the valid (state >= 0) steps of (..., T, 2) pairs."""
    s, a = pairs[..., 0], pairs[..., 1]
    valid = s >= 0
    lp = log_policy[jnp.where(valid, s, 0), jnp.where(valid, a, 0)]
    return jnp.sum(jnp.where(valid, lp, 0.0), axis=-1)


def maxent_log_likelihood(
    mdp: TabularMDP,
    reward: Any,
    demos: Any,
    *,
    tol: float | None = None,
    max_iter: int | None = None,
) -> jax.Array:
    """Total MaxEnt-IRL log-likelihood, ``sum over demonstrated steps of Q(s,a) - V(s)``.

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) array; differentiable (any order).
        demos: :class:`Demonstrations`, or an (N, T, 2) array of (state, action)
            pairs with -1 marking padding.
        tol: the soft value iteration's absolute tolerance, passed to
            :func:`soft_value_iteration` (``None``: its default).
        max_iter: the soft value iteration's iteration cap, passed to
            :func:`soft_value_iteration` (``None``: its default).

    Returns:
        () array of the reward's dtype.
    """
    check_mdp(mdp)
    reward = check_reward(mdp, reward)
    demos = as_demonstrations(demos, mdp)
    sol = soft_value_iteration(mdp, reward, tol=tol, max_iter=max_iter)
    return jnp.sum(_trajectory_log_prob(sol.log_policy, demos.as_array()))


class _Trajectories(constraints.Constraint):
    """(T, 2) integer (state, action) pairs; state -1 marks trailing padding."""

    is_discrete = True
    event_dim = 2

    def __init__(self, num_states: int, num_actions: int):
        self.num_states = num_states
        self.num_actions = num_actions
        super().__init__()

    def __call__(self, x):
        s, a = x[..., 0], x[..., 1]
        pad = s == -1
        ok = ((s >= 0) & (s < self.num_states) & (a >= 0) & (a < self.num_actions)) | pad
        return jnp.all(ok, axis=-1)

    def feasible_like(self, prototype):
        return jnp.zeros_like(prototype)

    def tree_flatten(self):
        return (), ((), {"num_states": self.num_states, "num_actions": self.num_actions})


class MaxEntIRL(Distribution):
    """Distribution of one demonstration (a trajectory) under a reward's soft policy.

    The event is a (T, 2) integer array of (state, action) pairs (state -1 marks
    trailing padding, which contributes nothing). ``log_prob`` is the
    trajectory's ``sum_t Q(s_t, a_t) - V(s_t)`` -- the MaxEnt-IRL likelihood,
    which conditions on the visited states (dynamics terms do not depend on
    the reward). ``sample`` rolls the soft policy through the MDP's stochastic
    transitions from ``start``. The soft solve happens when the distribution
    is first scored or sampled (building it costs nothing, so tracing a model
    to find its parameters plans nothing), once however many trajectories are
    scored; place it in a plate over demonstrations to get per-demonstration
    log-likelihoods::

        with numpyro.plate("demonstrations", N):
            numpyro.sample("demos", MaxEntIRL(mdp, reward, length=T), obs=pairs)

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) reward (no batch dimensions).
        length: T, the trajectory length for sampling and the event shape.
        start: (S,) start distribution for sampling (default the MDP's ``mdp.start``,
            uniform where it has none).
        tol: the soft value iteration's absolute tolerance, passed to
            :func:`soft_value_iteration` (``None``: its default).
        max_iter: the soft value iteration's iteration cap, passed to
            :func:`soft_value_iteration` (``None``: its default).
        validate_args: NumPyro's argument validation flag.
    """

    pytree_data_fields = ("reward", "start", "mdp")
    pytree_aux_fields = ("length", "tol", "max_iter")

    def __init__(
        self,
        mdp: TabularMDP,
        reward: Any,
        length: int,
        *,
        start: Any = None,
        tol: float | None = None,
        max_iter: int | None = None,
        validate_args: bool | None = None,
    ):
        check_mdp(mdp)
        if isinstance(length, bool) or int(length) != length or length < 1:
            raise ValueError(f"length must be a positive integer; got {length}")
        reward = check_reward(mdp, reward)
        # The planner's defaults and checks, now: a bad option fails when built.
        self.tol, self.max_iter = solver_options(tol, max_iter, reward.dtype, mdp.discount)
        self.mdp = mdp
        self.reward = reward
        self.length = int(length)
        self.start = check_start(mdp, default_start(mdp, start), reward.dtype)
        super().__init__(batch_shape=(), event_shape=(self.length, 2), validate_args=validate_args)

    def _solve(self):
        """The reward's soft solution, solved on first use (kept when it is concrete:
        one solved inside a trace stays there, so no tracer outlives it)."""
        sol = self.__dict__.get("_solution")  # absent after a pytree round trip
        if sol is not None:
            return sol
        sol = soft_value_iteration(self.mdp, self.reward, tol=self.tol, max_iter=self.max_iter)
        if not isinstance(sol.log_policy, jax.core.Tracer):
            self._solution = sol
        return sol

    @property
    def log_policy(self) -> jax.Array:
        """(S, A) the soft policy's log action probabilities."""
        return self._solve().log_policy

    @property
    def policy(self) -> jax.Array:
        """(S, A) the soft policy's action probabilities."""
        return self._solve().policy

    @constraints.dependent_property(is_discrete=True, event_dim=2)
    def support(self):
        """(T, 2) integer (state, action) pairs of the MDP, state -1 marking padding."""
        return _Trajectories(self.mdp.num_states, self.mdp.num_actions)

    def log_prob(self, value):
        """``sum_t Q(s_t, a_t) - V(s_t)`` of (..., T, 2) trajectories: (...) array."""
        value = jnp.asarray(value)
        if value.shape[-1:] != (2,) or value.ndim < 2:
            raise ValueError(f"value must have shape (..., T, 2); got {value.shape}")
        return _trajectory_log_prob(self.log_policy, value.astype(jnp.int32))

    def sample(self, key, sample_shape=()):
        """Roll the soft policy out from ``start``: ``sample_shape + (T, 2)`` pairs."""
        n = 1
        for d in sample_shape:
            n *= int(d)
        states, actions = rollout(key, self.mdp, self.policy, self.start, max(n, 1), self.length)
        pairs = jnp.stack([states, actions], axis=-1)
        return pairs.reshape(tuple(sample_shape) + (self.length, 2))


def maxent_irl_factor(
    name: str,
    mdp: TabularMDP,
    reward: Any,
    demos: Any,
    **solver_options: Any,
) -> jax.Array:
    """Add the MaxEnt-IRL log-likelihood of ``demos`` to a NumPyro model as a factor.

    A thin wrapper over ``numpyro.factor(name, maxent_log_likelihood(...))``;
    use :class:`MaxEntIRL` in a plate instead when per-demonstration
    log-likelihoods (LOO) or simulation (``Predictive``) are wanted.

    Args:
        name: the factor's site name.
        mdp: the MDP.
        reward: (S,) or (S, A) array, as for :func:`maxent_log_likelihood`.
        demos: :class:`Demonstrations`, or an (N, T, 2) array of (state,
            action) pairs with -1 marking padding.
        **solver_options: as for :func:`maxent_log_likelihood` (``tol``,
            ``max_iter``).

    Returns:
        The log-likelihood that was added.
    """
    ll = maxent_log_likelihood(mdp, reward, demos, **solver_options)
    numpyro.factor(name, ll)
    return ll
