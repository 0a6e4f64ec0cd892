"""Eager input checks shared by the planners, the demonstrations and the likelihood.

Each raises ``ValueError``/``TypeError`` naming the argument, before any
compilation; traced values (inside ``jit``) skip the value checks.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .solvers import default_tol
from .tabular import TabularMDP


def is_tracer(x: Any) -> bool:
    """Whether ``x`` is a JAX tracer (a value inside ``jit``, ``grad``, ...), not a concrete one."""
    return isinstance(x, jax.core.Tracer)


def check_mdp(mdp: Any) -> None:
    """Raise ``TypeError`` unless ``mdp`` is a :class:`TabularMDP`."""
    if not isinstance(mdp, TabularMDP):
        raise TypeError(f"mdp must be a TabularMDP; got {type(mdp).__name__}")


def real_values(x: Any, name: str) -> np.ndarray | None:
    """``x`` as a NumPy array of real numbers (bool, integer or float), or ``None``
    where it is traced.

    An object array of numbers becomes float64. Raises ``ValueError`` naming
    ``name`` for nested sequences of different lengths, strings, other objects
    and complex numbers (whose imaginary part a cast would drop silently), and
    for NaN or infinite entries.
    """
    if is_tracer(x):
        return None
    try:
        arr = np.asarray(x)
    except ValueError:  # a ragged nesting
        raise ValueError(
            f"{name} must be a rectangular array of numbers; got nested sequences of "
            "different lengths"
        ) from None
    if arr.dtype == object:
        try:
            arr = arr.astype(np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a real array; got dtype object") from None
    kind = arr.dtype.kind
    if kind not in "biuf":
        raise ValueError(f"{name} must be a real array; got dtype {arr.dtype}")
    if kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _float_array(x: Any, name: str) -> jax.Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        if jnp.issubdtype(x.dtype, jnp.complexfloating):
            raise TypeError(f"{name} must be real; got dtype {x.dtype}")
        x = x.astype(jnp.result_type(float))
    return x


def check_reward(mdp: TabularMDP, reward: Any, name: str = "reward") -> jax.Array:
    """``reward`` as a float (S,) or (S, A) array, checked finite (errors name ``name``)."""
    reward = _float_array(reward, name)
    S, A = mdp.num_states, mdp.num_actions
    if reward.shape not in ((S,), (S, A)):
        raise ValueError(
            f"{name} must have shape (S,) = ({S},) or (S, A) = ({S}, {A}); got {reward.shape}"
        )
    # numpy, not jnp: no program compiled for the check, and a concrete reward
    # met inside a trace (a distribution solved on first use) is checked too.
    if not is_tracer(reward) and not np.all(np.isfinite(np.asarray(reward))):
        raise ValueError(f"{name} contains non-finite values")
    return reward


def check_policy(mdp: TabularMDP, policy: Any) -> jax.Array:
    """(S, A) action probabilities, checked, from (S, A) probabilities or (S,) integer actions."""
    policy = jnp.asarray(policy)
    S, A = mdp.num_states, mdp.num_actions
    if policy.shape == (S,) and jnp.issubdtype(policy.dtype, jnp.integer):
        if not is_tracer(policy) and (int(policy.min()) < 0 or int(policy.max()) >= A):
            raise ValueError(f"policy actions must lie in [0, {A})")
        return jax.nn.one_hot(policy, A, dtype=mdp.probs.dtype)
    if policy.shape != (S, A):
        raise ValueError(
            f"policy must be (S, A) = ({S}, {A}) probabilities or (S,) integer actions; "
            f"got shape {policy.shape}"
        )
    policy = _float_array(policy, "policy")
    if not is_tracer(policy):
        p = np.asarray(policy, dtype=np.float64)
        if not np.all(np.isfinite(p)) or p.min() < 0:
            raise ValueError("policy must hold finite, non-negative probabilities")
        if np.abs(p.sum(-1) - 1).max() > 1e-5:
            raise ValueError("policy rows must sum to 1 (within 1e-5)")
    return policy


def default_start(mdp: TabularMDP, start: Any) -> Any:
    """``start``, or where it is None the MDP's own ``mdp.start`` (itself None where the
    MDP has none: :func:`check_start` then makes it uniform)."""
    return getattr(mdp, "start", None) if start is None else start


def check_start(mdp: TabularMDP, start: Any, dtype) -> jax.Array:
    """(S,) start distribution in ``dtype``, checked (uniform where ``start`` is None)."""
    S = mdp.num_states
    if start is None:
        return jnp.full((S,), 1.0 / S, dtype)
    start = _float_array(start, "start").astype(dtype)
    if start.shape != (S,):
        raise ValueError(f"start must have shape (S,) = ({S},); got {start.shape}")
    if not is_tracer(start):
        p = np.asarray(start, dtype=np.float64)
        if not np.all(np.isfinite(p)) or p.min() < 0 or abs(p.sum() - 1) > 1e-5:
            raise ValueError("start must be a probability distribution over states")
    return start


def solver_options(tol: Any, max_iter: Any, dtype, discount: float) -> tuple[float, int]:
    """A planner's ``(tol, max_iter)``: the defaults filled in (:func:`default_tol` of
    ``dtype``; twice the iterations plain value iteration at ``discount`` needs
    to reach 1e-14 relative), both checked.

    Twice: the Anderson-accelerated solves (soft value iteration, policy
    values, occupancies) spend one evaluation on every mixed candidate their
    safeguard rejects, and on a deterministic cycle of 8 to 12 states at
    discount 0.99 they reject about every other one (5,035 to 5,126 evaluations
    to a policy value where plain iteration takes 2,750), so the plain count
    (3,308) stopped them short.
    """
    tol = default_tol(dtype) if tol is None else float(tol)
    if not tol > 0:
        raise ValueError(f"tol must be positive; got {tol}")
    if max_iter is None:
        max_iter = 2 * int(np.ceil(np.log(1e-14) / np.log(max(discount, 1e-3)))) + 100
    if int(max_iter) < 1:
        raise ValueError(f"max_iter must be >= 1; got {max_iter}")
    return tol, int(max_iter)
