"""The evaluation protocol: one setting, a resumable sweep, and mean ± std tables.

A *setting* is (world kind, size, method, number of demonstrations, seed).
For each one the protocol builds the training world with ``seed=seed``,
samples demonstrations with ``jax.random.PRNGKey(seed)``, fits the method
(:func:`~dgpirl_ppl.experiments.methods.run_method`), scores the learned
reward by the expected value difference (greedy planner) on the training world
and on ``transfer`` fresh worlds (seeds ``TRANSFER_SEED + 100 * seed + 1 ...``,
never a training world), where the reward model is applied to the new
features without demonstrations, and, on the highway, computes the
probability of speeding near police under the learned reward's greedy policy.

A sweep writes one JSON line per finished setting, flushed and fsynced, so an
interrupted sweep loses nothing it finished; rerunning it skips the settings
already in the file.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import inspect
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ..mdp import expected_value_difference, value_iteration
from ..worlds import World, binaryworld, highway, objectworld, speeding_probability
from ..worlds import transfer_worlds as _transfer_worlds
from .methods import RewardModel, run_method
from .results import append_row, jsonable, load_results, recorded_options, row_key

__all__ = [
    "DEFAULT_SIZES",
    "TRANSFER_SEED",
    "WORLDS",
    "SettingResult",
    "make_world",
    "run_setting",
    "evaluate_setting",
    "sweep",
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
        seconds_total=time.perf_counter() - t0,
        # The NaN audit: rejected (non-finite) optimisation steps, and
        # non-finite reward entries or EVDs (both 0 for a healthy fit).
        rejected_steps=int(np.sum(rejected)) if rejected is not None else 0,
        nonfinite=nonfinite + int(np.sum(~np.isfinite(scores))),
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
    """Run one setting and keep the fitted model and worlds (see :func:`run_setting`)."""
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


def _method_specs(methods, method_options) -> list[tuple[str, Any, dict]]:
    if isinstance(methods, str) or callable(methods):
        methods = [methods]
    specs = []
    for m in methods:
        if isinstance(m, tuple):
            if len(m) != 3 or not isinstance(m[0], str) or not isinstance(m[2], Mapping):
                raise ValueError(
                    f"methods: a tuple entry must be (label, method, options); got {m!r}"
                )
            label, method, opts = m[0], m[1], dict(m[2])
        elif isinstance(m, str) or callable(m):
            label = m if isinstance(m, str) else getattr(m, "__name__", "model")
            method, opts = m, {}
        else:
            raise ValueError(
                f"methods: expected names, models or (label, method, options); got {m!r}"
            )
        extra = (method_options or {}).get(label, (method_options or {}).get(method, {}))
        specs.append((label, method, {**dict(extra), **opts}))
    labels = [s[0] for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"methods: labels must be distinct; got {labels}")
    return specs


def sweep(
    path: str | os.PathLike,
    world: str,
    methods: Iterable[Any],
    demos: Iterable[int],
    seeds: int | Iterable[int],
    *,
    size: int | None = None,
    transfer: int = 4,
    length: int = 8,
    world_options: Mapping[str, Any] | None = None,
    method_options: Mapping[str, Mapping[str, Any]] | None = None,
    progress: bool | Callable[[str], Any] = True,
    on_error: str = "raise",
) -> list[dict[str, Any]]:
    """Run the protocol over methods x demonstration counts x seeds, resumably.

    Each finished setting is appended to ``path`` as one JSON line (flushed
    and fsynced). Settings whose :func:`row_key` is already in the file are
    skipped, so an interrupted sweep picks up where it stopped.

    Args:
        path: the JSONL results file (created if missing).
        world: the world kind (a key of :data:`WORLDS`).
        methods: method names, NumPyro models (with ``guide=`` in their
            options), or ``(label, method, options)`` tuples, e.g.
            ``("dgpirl-6-4", "dgpirl", {"layers": (6, 4)})``. Give a user
            model's guide as a class (``AutoNormal``), so that every fit
            builds a fresh one.
        demos: the demonstration counts.
        seeds: the number of restarts (seeds ``0..seeds-1``) or the seeds.
        size: grid side / road length.
        transfer: transfer worlds per restart.
        length: steps per demonstration.
        world_options: the world constructor's options.
        method_options: ``{label or method name: options}`` for :func:`run_method`.
        progress: print one line per setting (``True``), call a function with
            it, or stay quiet (``False``).
        on_error: ``"raise"`` or ``"skip"`` (report the failure, write a row
            with ``error``; a rerun retries it).

    Returns:
        The rows of the requested settings (earlier and new), in sweep order.
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip'; got {on_error!r}")
    say = (print if progress is True else progress) if progress else (lambda _m: None)
    specs = _method_specs(methods, method_options)
    demos = [int(n) for n in ([demos] if isinstance(demos, int) else demos)]
    seeds = list(range(seeds)) if isinstance(seeds, int | np.integer) else [int(s) for s in seeds]
    world_options = dict(world_options or {})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    done = {}
    if path.exists():
        done = {row_key(r): r for r in load_results(path) if "error" not in r}
    total, count, out = len(specs) * len(demos) * len(seeds), 0, []
    for seed in seeds:
        train = tests = None
        for n in demos:
            spec = _spec(world, size, n, seed, transfer, length, world_options)
            sample = None
            for label, method, opts in specs:
                count += 1
                key = row_key(dict(spec, method=label, options=recorded_options(opts)))
                head = f"[{count}/{total}] {world}{spec['size']} {label} N={n} seed={seed}"
                if key in done:
                    say(f"{head}: done already")
                    out.append(done[key])
                    continue
                if train is None:
                    train = make_world(world, spec["size"], seed, **world_options)
                    tests = _transfer_for(world, spec["size"], seed, transfer, world_options)
                if sample is None:
                    sample = train.sample_demonstrations(
                        jax.random.PRNGKey(seed), num=n, length=length
                    )
                try:
                    row = _evaluate(
                        train,
                        tests,
                        sample,
                        label=label,
                        method=method,
                        seed=seed,
                        spec=spec,
                        options=opts,
                    ).row
                except Exception as err:
                    if on_error == "raise":
                        raise
                    row = dict(spec, method=label, options=recorded_options(opts), error=repr(err))
                    append_row(path, row)
                    out.append(row)
                    say(f"{head}: FAILED {err!r}")
                    continue
                append_row(path, row)
                done[key] = row
                out.append(row)
                say(f"{head}: {_summary(row)}")
    return out


def _summary(row: Mapping[str, Any]) -> str:
    text = f"EVD {row['evd_train']:.3g}"
    if row.get("evd_transfer"):
        text += f", transfer {row['evd_transfer_mean']:.3g} ({len(row['evd_transfer'])} worlds)"
    if row.get("speeding_prob") is not None:
        text += f", speeding {row['speeding_prob']:.3f}"
    return text + f", {row['seconds']:.1f} s"
