"""The :class:`World` record shared by every benchmark, and small validators."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from dgpirl_ppl.mdp.tabular import TabularMDP

__all__ = ["World", "transfer_worlds"]


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """A benchmark world: an MDP, state features and the true reward.

    Attributes:
        name: the benchmark's name (``"objectworld"``, ``"binaryworld"``,
            ``"highway"``, ``"gridworld"``).
        mdp: the :class:`~dgpirl_ppl.mdp.tabular.TabularMDP` (S states, 5 actions).
        features: (S, F) float64 array, the features the benchmark hands to IRL.
        reward: (S,) float64 array, the true reward (every benchmark here has a
            state-only reward; the toolkit's (S, 5) ``r`` repeats it over actions).
        shape: the layout for drawing: ``(n, n)`` for the grids (state
            ``s = y * n + x``), ``(length, lanes, speeds)`` for the highway.
        params: the arguments the world was built from (a plain dict).
        layout: what a picture needs besides the reward, as (S,) or map arrays:
            ``primary``/``secondary`` colours (object world), ``colors`` (binary
            world), ``map1``/``map2`` car classes/categories (highway).
        alt_features: (S, F') float64 array, the other feature set where the
            benchmark has two (discrete indicators when ``features`` are the
            continuous distances and vice versa, the toolkit's
            ``altsplittable``), else ``None``.

    The arrays are read-only. The true reward's soft policy is computed once,
    on first use, and kept (:attr:`soft_solution`).
    """

    name: str
    mdp: TabularMDP
    features: np.ndarray
    reward: np.ndarray
    shape: tuple[int, ...]
    params: dict[str, Any]
    layout: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    alt_features: np.ndarray | None = None

    def __post_init__(self):
        features = _frozen(np.asarray(self.features, dtype=np.float64))
        reward = _frozen(np.asarray(self.reward, dtype=np.float64))
        S = self.mdp.num_states
        if features.ndim != 2 or features.shape[0] != S:
            raise ValueError(f"features must have shape (S={S}, F); got {features.shape}")
        if reward.shape not in ((S,), (S, self.mdp.num_actions)):
            raise ValueError(
                f"reward must have shape (S,) or (S, A) = ({S}, {self.mdp.num_actions}); "
                f"got {reward.shape}"
            )
        object.__setattr__(self, "features", features)
        object.__setattr__(self, "reward", reward)
        object.__setattr__(self, "shape", tuple(int(d) for d in self.shape))
        object.__setattr__(self, "params", dict(self.params))
        object.__setattr__(
            self, "layout", {k: _frozen(np.array(v)) for k, v in self.layout.items()}
        )
        if self.alt_features is not None:
            alt = _frozen(np.asarray(self.alt_features, dtype=np.float64))
            object.__setattr__(self, "alt_features", alt)

    @property
    def num_states(self) -> int:
        """S, the number of states."""
        return self.mdp.num_states

    @property
    def reward_sa(self) -> np.ndarray:
        """The true reward per state-action pair, (S, A) float64 (the toolkit's ``r``)."""
        if self.reward.ndim == 2:
            return self.reward
        return np.repeat(self.reward[:, None], self.mdp.num_actions, axis=1)

    @property
    def num_features(self) -> int:
        """F, the number of feature columns."""
        return int(self.features.shape[1])

    @functools.cached_property
    def soft_solution(self):
        """The MaxEnt soft value iteration of the true reward (computed once)."""
        from dgpirl_ppl.mdp import soft_value_iteration

        return soft_value_iteration(self.mdp, self.reward)

    def sample_demonstrations(self, key, num: int = 64, length: int = 8):
        """Demonstrations of the true reward's MaxEnt soft policy.

        As the toolkit's ``sampleexamples``: each trajectory starts in a
        uniformly random state and follows the soft policy pi(a|s) = exp(Q - V)
        of :attr:`reward` through the noisy dynamics of :attr:`mdp`.

        Args:
            key: a ``jax.random`` key.
            num: N, the number of trajectories.
            length: T, the steps per trajectory.

        Returns:
            :class:`~dgpirl_ppl.mdp.Demonstrations` with ``states`` and
            ``actions`` of shape (N, T).
        """
        from dgpirl_ppl.mdp import sample_demonstrations

        return sample_demonstrations(
            key, self.mdp, self.soft_solution.policy, num=num, length=length
        )

    def __repr__(self) -> str:
        return (
            f"World(name={self.name!r}, shape={self.shape}, num_states={self.num_states}, "
            f"num_features={self.num_features})"
        )


def transfer_worlds(world_fn: Callable[..., World], base_seed: int, count: int) -> list[World]:
    """Fresh worlds for the transfer test.

    World ``i`` (``i = 0 .. count-1``) is ``world_fn(seed=base_seed + 1 + i)``,
    so the training world built with ``seed=base_seed`` is never among them.

    Args:
        world_fn: a world constructor taking ``seed=`` (e.g.
            ``functools.partial(objectworld, size=16)``).
        base_seed: the training world's seed.
        count: the number of transfer worlds (>= 0).

    Returns:
        A list of ``count`` worlds.
    """
    base_seed = check_int("base_seed", base_seed, minimum=None)
    count = check_int("count", count, minimum=0)
    return [world_fn(seed=base_seed + 1 + i) for i in range(count)]


def check_int(name: str, value: Any, minimum: int | None = 0) -> int:
    """Return ``value`` as an int, or raise ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if not (isinstance(value, (float, np.floating)) and float(value).is_integer()):
            raise ValueError(f"{name} must be an integer; got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}; got {value}")
    return value


def check_labels(name: str, value: Any, top: int, shape: tuple[int, ...]) -> np.ndarray:
    """Validate an integer label array with values in ``0..top``; return it as int64."""
    arr = np.asarray(value)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}; got {arr.shape}")
    if arr.dtype == bool:
        arr = arr.astype(np.int64)
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name} must be an integer array; got dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
        raise ValueError(f"{name} must hold integers")
    bad = (arr < 0) | (arr > top)
    if np.any(bad):
        raise ValueError(
            f"{name} holds unknown colour/class {arr[bad].ravel()[0]!r}; expected 0..{top}"
        )
    return arr.astype(np.int64)


def check_discount(discount: Any) -> float:
    """Return the discount as a float in [0, 1), else raise ``ValueError``."""
    discount = float(discount)
    if not np.isfinite(discount) or not 0.0 <= discount < 1.0:
        raise ValueError(f"discount must lie in [0, 1); got {discount}")
    return discount


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True)
    arr.setflags(write=False)
    return arr
