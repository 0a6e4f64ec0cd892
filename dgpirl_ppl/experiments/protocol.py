"""The evaluation protocol: one setting, its worlds, its row.

A *setting* is (world kind, size, method, number of demonstrations, seed).
For each one the protocol builds the training world with ``seed=seed``,
samples demonstrations with ``jax.random.PRNGKey(seed)``, fits the method
(:func:`~dgpirl_ppl.experiments.methods.run_method`), scores the learned
reward by the expected value difference (greedy planner) on the training world
and on ``transfer`` fresh worlds (seeds ``TRANSFER_SEED + 100 * seed + 1 ...``,
never a training world), where the reward model is applied to the new
features without demonstrations, and, on the highway, computes the
probability of speeding near police under the learned reward's greedy policy.
:func:`~dgpirl_ppl.experiments.sweep` (``sweeps.py``) runs it over many settings.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import inspect
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np

from ..mdp import expected_value_difference, value_iteration
from ..worlds import World, binaryworld, highway, objectworld, speeding_probability
from ..worlds import transfer_worlds as _transfer_worlds
from .methods import RewardModel, run_method
from .results import jsonable, recorded_options

__all__ = [
    "DEFAULT_SIZES",
    "TRANSFER_SEED",
    "WORLDS",
    "SettingResult",
    "make_world",
    "run_setting",
    "evaluate_setting",
]

#: World constructors by name, each ``fn(size, seed, **world_options)``; ``size``
#: is the grid side (object and binary world) or the road length (highway).
WORLDS: dict[str, Callable[..., World]] = {
    "objectworld": lambda size, seed, **kw: objectworld(size=size, seed=seed, **kw),
    "binaryworld": lambda size, seed, **kw: binaryworld(size=size, seed=seed, **kw),
    "highway": lambda size, seed, **kw: highway(length=size, seed=seed, **kw),
}
_CONSTRUCTORS = {"objectworld": objectworld, "binaryworld": binaryworld, "highway": highway}

#: The benchmarks' sizes in the paper.
DEFAULT_SIZES = {"objectworld": 32, "binaryworld": 32, "highway": 32}

#: Offset of the transfer worlds' seeds: restart ``seed`` tests on worlds
#: ``TRANSFER_SEED + 100 * seed + 1 ..``, disjoint from every training world.
TRANSFER_SEED = 10_000


def make_world(world: str, size: int | None = None, seed: int = 0, **world_options: Any) -> World:
    """Build a benchmark world by name.

    Args:
        world: a key of :data:`WORLDS`.
        size: grid side / road length (default :data:`DEFAULT_SIZES`).
        seed: the world's placement seed.
        **world_options: the constructor's other options (``determinism``,
            ``continuous``, ...).

    Returns:
        The :class:`~dgpirl_ppl.worlds.World`.
    """
    if world not in WORLDS:
        raise ValueError(f"world must be one of {sorted(WORLDS)}; got {world!r}")
    known = set(inspect.signature(_CONSTRUCTORS[world]).parameters) - {"size", "length", "seed"}
    unknown = sorted(set(world_options) - known)
    if unknown:
        raise ValueError(f"world_options: {world} takes {sorted(known)}; got {unknown}")
    size = DEFAULT_SIZES[world] if size is None else size
    return WORLDS[world](size, seed, **world_options)


# -- one setting -------------------------------------------------------------------
@dataclasses.dataclass
class SettingResult:
    """A finished setting: its row and the objects behind it.

    Attributes:
        row: the JSON-able row (see :func:`run_setting`).
        model: the fitted :class:`~dgpirl_ppl.experiments.methods.RewardModel`.
        world: the training world.
        transfer: the transfer worlds.
        demos: the demonstrations.
        transfer_rewards: the learned reward on each transfer world.
    """

    row: dict[str, Any]
    model: RewardModel
    world: World
    transfer: list[World]
    demos: Any
    transfer_rewards: list[np.ndarray]


def _transfer_for(world: str, size: int | None, seed: int, count: int, world_options) -> list:
    fn = functools.partial(make_world, world, size, **world_options)
    return _transfer_worlds(fn, TRANSFER_SEED + 100 * seed, count)


def _greedy_speeding(world: World, reward: Any) -> float:
    return speeding_probability(world, np.asarray(value_iteration(world.mdp, reward).action))


def _evaluate(
    world: World,
    transfer: Sequence[World],
    demos: Any,
    *,
    label: str,
    method: str | Callable,
    seed: int,
    spec: Mapping[str, Any],
    options: Mapping[str, Any],
) -> SettingResult:
    t0 = time.perf_counter()
    rm = run_method(method, world.features, world.mdp, demos, seed=seed, **options)
    return _score(world, transfer, demos, rm, label=label, method=method, spec=spec,
                  options=options, started=t0)  # fmt: skip


def _score(
    world: World,
    transfer: Sequence[World],
    demos: Any,
    rm: RewardModel,
    *,
    label: str,
    method: str | Callable,
    spec: Mapping[str, Any],
    options: Mapping[str, Any],
    started: float,
) -> SettingResult:
    """The row of a fitted setting: EVDs on the training and transfer worlds,
    speeding on the highway, the NaN audit, how it was fitted."""
    learned = np.asarray(rm.reward, np.float64)
    evd = float(expected_value_difference(world.mdp, world.reward, learned))
    predicted = [np.asarray(rm.predict(t.features, t.mdp), np.float64) for t in transfer]
    evd_t = [
        float(expected_value_difference(t.mdp, t.reward, r))
        for t, r in zip(transfer, predicted, strict=True)
    ]
    zero = float(expected_value_difference(world.mdp, world.reward, np.zeros_like(learned)))
    speed = speed_expert = speed_t = None
    if world.name == "highway":
        speed = _greedy_speeding(world, learned)
        speed_expert = _greedy_speeding(world, world.reward)
        speed_t = [_greedy_speeding(t, r) for t, r in zip(transfer, predicted, strict=True)]
    algorithm = method if isinstance(method, str) else getattr(method, "__name__", "model")
    rejected = getattr(rm.fit, "rejected", None)
    scores = [evd, *evd_t]
    nonfinite = int(
        np.sum(~np.isfinite(learned)) + sum(int(np.sum(~np.isfinite(r))) for r in predicted)
    )
    batch = rm.options.get("batch", {})
    row = dict(
        spec,
        method=label,
        algorithm=algorithm,
        options=recorded_options(options),
        evd_train=evd,
        evd_transfer=evd_t,
        evd_transfer_mean=float(np.mean(evd_t)) if evd_t else None,
        evd_zero=zero,
        speeding_prob=speed,
        speeding_prob_expert=speed_expert,
        speeding_prob_transfer=speed_t,
        seconds=float(rm.seconds),
        seconds_total=time.perf_counter() - started,
        # The NaN audit: rejected (non-finite) optimisation steps, and
        # non-finite reward entries or EVDs (both 0 for a healthy fit).
        rejected_steps=int(np.sum(rejected)) if rejected is not None else 0,
        nonfinite=nonfinite + int(np.sum(~np.isfinite(scores))),
        # How it was fitted: alone (1, 1) or with `batched` problems over `devices`.
        batched=int(batch.get("problems", 1)),
        devices=int(batch.get("devices", 1)),
        settings=jsonable(rm.options),
        reward=learned.tolist(),
        x64=bool(jax.config.jax_enable_x64),
        finished=datetime.datetime.now().isoformat(timespec="seconds"),
    )
    return SettingResult(row, rm, world, list(transfer), demos, predicted)


def _spec(world, size, num_demos, seed, transfer, length, world_options) -> dict[str, Any]:
    for name, value, low in (
        ("num_demos", num_demos, 1),
        ("seed", seed, 0),
        ("transfer", transfer, 0),
        ("length", length, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}; got {value!r}")
    if world not in WORLDS:
        raise ValueError(f"world must be one of {sorted(WORLDS)}; got {world!r}")
    size = DEFAULT_SIZES[world] if size is None else int(size)
    return dict(
        world=world,
        size=size,
        world_options=jsonable(dict(world_options)),
        demos=int(num_demos),
        length=int(length),
        seed=int(seed),
        transfer=int(transfer),
    )


def evaluate_setting(
    world: str,
    size: int | None,
    method: str | Callable,
    num_demos: int,
    seed: int,
    transfer: int = 4,
    length: int = 8,
    *,
    world_options: Mapping[str, Any] | None = None,
    label: str | None = None,
    **options: Any,
) -> SettingResult:
    """Run one setting and keep the fitted model and worlds (see :func:`run_setting`).

    Args:
        world: ``"objectworld"``, ``"binaryworld"`` or ``"highway"``, as for
            :func:`run_setting`.
        size: grid side / road length (``None``: the paper's 32), as for
            :func:`run_setting`.
        method: a method name of :func:`run_method` or a NumPyro model (then
            pass ``guide=``), as for :func:`run_setting`.
        num_demos: N, the number of demonstrations.
        seed: the restart: world placement, demonstration key and fit seed.
        transfer: the number of transfer worlds.
        length: T, the steps per demonstration.
        world_options: the world constructor's options, as for
            :func:`run_setting`.
        label: the row's method name (default the method's name), as for
            :func:`run_setting`.
        **options: passed to :func:`run_method`, as for :func:`run_setting`.

    Returns:
        A :class:`SettingResult`: the row :func:`run_setting` returns, with the
        fitted model, the training and transfer worlds, the demonstrations and
        the learned reward on each transfer world.
    """
    world_options = dict(world_options or {})
    spec = _spec(world, size, num_demos, seed, transfer, length, world_options)
    train = make_world(world, spec["size"], seed, **world_options)
    tests = _transfer_for(world, spec["size"], seed, transfer, world_options)
    demos = train.sample_demonstrations(jax.random.PRNGKey(seed), num=num_demos, length=length)
    label = label or (method if isinstance(method, str) else getattr(method, "__name__", "model"))
    return _evaluate(
        train, tests, demos, label=label, method=method, seed=seed, spec=spec, options=options
    )


def run_setting(
    world: str,
    size: int | None,
    method: str | Callable,
    num_demos: int,
    seed: int,
    transfer: int = 4,
    length: int = 8,
    *,
    world_options: Mapping[str, Any] | None = None,
    label: str | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Run one setting of the protocol and return its row.

    Args:
        world: ``"objectworld"``, ``"binaryworld"`` or ``"highway"``.
        size: grid side / road length (``None``: the paper's 32).
        method: a method name of :func:`run_method` or a NumPyro model (then
            pass ``guide=``).
        num_demos: N, the number of demonstrations.
        seed: the restart: world placement, demonstration key and fit seed.
        transfer: the number of transfer worlds.
        length: T, the steps per demonstration.
        world_options: the world constructor's options (``determinism``,
            ``continuous``, ...).
        label: the row's method name (default the method's name), to tell
            variants apart (``"dgpirl-6-4"``).
        **options: passed to :func:`run_method` (``steps``, ``layers``, ...).

    Returns:
        A JSON-able dict: ``world``, ``size``, ``world_options``, ``method``
        (the label), ``algorithm``, ``options``, ``demos``, ``length``,
        ``seed``, ``transfer``, ``evd_train``, ``evd_transfer`` (a list, one
        per transfer world), ``evd_transfer_mean``, ``evd_zero`` (a zero
        reward's EVD, for scale), ``speeding_prob``, ``speeding_prob_expert``
        (the true reward's greedy policy) and ``speeding_prob_transfer``
        (highway; else ``None``), ``seconds`` (fitting), ``seconds_total``,
        ``settings`` (the resolved method settings), ``reward`` (the learned
        (S,) reward as a list), ``x64``, ``finished``.
    """
    return evaluate_setting(
        world,
        size,
        method,
        num_demos,
        seed,
        transfer,
        length,
        world_options=world_options,
        label=label,
        **options,
    ).row
