"""A user's problem as ``dgpirl-ppl fit`` runs it (:class:`_Problem`), and reading one
from the arrays of an ``.npz`` file (``--data``: :func:`_data_problem`).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any


@dataclasses.dataclass
class _Problem:
    """A user's problem, as the fit command runs it."""

    label: str  # for the first printed line
    spec: dict[str, Any]  # what result.json records of it
    mdp: Any
    features: Any
    demos: Any
    reward: Any = None  # the true reward, (S,) or (S, A), for EVD; None: no EVD
    grid: tuple[int, int] | None = None  # (rows, cols) where the states are cells, row-major
    marks: list[str] | None = None  # each cell's letter on the pictures
    notes: list[str] = dataclasses.field(default_factory=list)  # warnings about the problem


def _check_features(X: Any, where: str, S: int, A: int):
    """``X`` as float64 (S, F) or (S, A, F) features; ``ValueError`` naming ``where``."""
    import numpy as np

    want = f"(S, F) = ({S}, F) or (S, A, F) = ({S}, {A}, F)"
    X = np.asarray(X)
    if X.dtype == object or not (np.issubdtype(X.dtype, np.number) or X.dtype == bool):
        raise ValueError(f"{where}: expected {want} numbers; got dtype {X.dtype}")
    if X.ndim not in (2, 3) or X.shape[0] != S or (X.ndim == 3 and X.shape[1] != A):
        raise ValueError(f"{where}: expected {want}; got shape {X.shape}")
    if X.shape[-1] == 0 or not np.all(np.isfinite(X)):
        raise ValueError(f"{where}: expected {want} finite numbers, at least one feature")
    return X.astype(np.float64)


DATA_KEYS = ("features", "transitions", "states", "actions", "next_states", "demos",
             "episode_states", "episode_actions", "episode_lengths", "discount", "start",
             "reward", "num_actions")  # fmt: skip
_LOGS = ("states", "actions", "next_states")
_EPISODES = ("episode_states", "episode_actions", "episode_lengths")


def _data_problem(args: argparse.Namespace) -> _Problem:
    """``--data FILE.npz``: the user's features, dynamics and demonstrations.

    Keys (``np.savez(FILE, features=..., ...)``; no pickled objects):

    * ``features``: (S, F) or (S, A, F) numbers (required);
    * the dynamics, one of: ``transitions``, (S, A, S) probabilities
      (``TabularMDP.from_dense``); or ``states``, ``actions``, ``next_states``,
      1-d ints of equal length, one entry per logged transition
      (``TabularMDP.from_transitions``, Laplace-smoothed on the observed
      successors; a pair never tried stays put);
    * the demonstrations, one of: ``demos``, (N, T, 2) ints of (state, action)
      pairs padded with -1 (``Demonstrations.from_array``); or
      ``episode_states`` and ``episode_actions``, 1-d ints, the episodes one
      after another, with ``episode_lengths`` (N,) positive ints summing to
      their length (``Demonstrations.from_episodes``);
    * optional: ``discount`` (default 0.99), ``start`` (S,) (default none:
      uniform where one is needed), ``reward`` (S,) or (S, A), the true reward
      (the EVD is reported with it), ``num_actions`` (A, where neither
      ``transitions`` nor (S, A, F) features give it; default: one past the
      largest logged or demonstrated action).
    """
    import numpy as np

    from ..mdp import Demonstrations, TabularMDP, state_action_features

    path = Path(args.data)
    where = f"--data {path}"
    if not path.is_file():
        raise ValueError(f"{where}: no such file")
    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 (zipfile, pickle and format errors alike)
        why = "" if "pickle" in str(err) else f" ({err})"
        raise ValueError(f"{where}: not an .npz archive of arrays (np.savez){why}") from None
    if not hasattr(npz, "files"):
        raise ValueError(
            f"{where}: expected an .npz archive of named arrays (np.savez), not one array"
        )
    with npz:
        keys = set(npz.files)

        def get(key: str, shape: str):
            if key not in keys:
                raise ValueError(f"{where}: no key '{key}' (expected {shape})")
            try:
                arr = np.asarray(npz[key])
            except ValueError:
                raise ValueError(
                    f"{where}: key '{key}' holds pickled Python objects, which are not read; "
                    f"expected {shape} (episodes of different lengths: flat episode_states, "
                    "episode_actions and episode_lengths)"
                ) from None
            numeric = np.issubdtype(arr.dtype, np.number) or arr.dtype == bool
            if not numeric:
                raise ValueError(
                    f"{where}: key '{key}': expected {shape} numbers; got dtype {arr.dtype}"
                )
            return arr

        def ints(key: str, shape: str, ndim: int):
            arr = get(key, shape)
            integral = np.issubdtype(arr.dtype, np.integer) or (
                np.issubdtype(arr.dtype, np.floating)
                and np.all(np.isfinite(arr))
                and np.all(arr == np.round(arr))
            )
            if arr.ndim != ndim or arr.dtype == bool or not integral:
                raise ValueError(
                    f"{where}: key '{key}': expected {shape} integers; got shape "
                    f"{arr.shape}, dtype {arr.dtype}"
                )
            return arr.astype(np.int64)

        def scalar(key: str, shape: str):
            arr = get(key, shape)
            if arr.ndim != 0 and arr.shape != (1,):
                raise ValueError(f"{where}: key '{key}': expected {shape}; got shape {arr.shape}")
            return arr.reshape(()).item()

        X = get("features", "(S, F) or (S, A, F) features")
        if X.ndim not in (2, 3) or X.shape[0] == 0:
            raise ValueError(
                f"{where}: key 'features': expected (S, F) or (S, A, F); got shape {X.shape}"
            )
        S = int(X.shape[0])
        discount = 0.99
        if "discount" in keys:
            discount = scalar("discount", "a number in [0, 1)")
            if isinstance(discount, bool | complex) or not 0 <= discount < 1:
                raise ValueError(
                    f"{where}: key 'discount': expected a number in [0, 1); got {discount!r}"
                )
            discount = float(discount)
        start = get("start", f"(S,) = ({S},)") if "start" in keys else None
        if start is not None and start.shape != (S,):
            raise ValueError(
                f"{where}: key 'start': expected (S,) = ({S},) (S: the rows of 'features'); "
                f"got shape {start.shape}"
            )

        # the demonstrations (their actions may give A)
        ep_given = [k for k in _EPISODES if k in keys]
        if "demos" in keys and ep_given:
            raise ValueError(f"{where}: give 'demos' or {', '.join(_EPISODES)}, not both")
        try:
            if "demos" in keys:
                demo_key = "demos"
                D = ints("demos", "(N, T, 2) (state, action) pairs padded with -1", 3)
                if D.shape[-1] != 2 or D.shape[0] == 0:
                    raise ValueError(f"key 'demos': expected (N, T, 2); got shape {D.shape}")
                demos = Demonstrations.from_array(D)
            elif ep_given:
                demo_key = ", ".join(_EPISODES)
                flat = "1-d, the episodes one after another"
                s_flat = ints("episode_states", f"{flat} (states)", 1)
                a_flat = ints("episode_actions", f"{flat} (actions), as long as episode_states", 1)
                lengths = ints("episode_lengths", "(N,) positive episode lengths", 1)
                if lengths.size == 0 or lengths.min() < 1 or lengths.sum() != s_flat.size:
                    raise ValueError(
                        f"key 'episode_lengths': expected (N,) positive lengths summing to "
                        f"len(episode_states) = {s_flat.size}; got {lengths.size} lengths "
                        f"summing to {int(lengths.sum())}, the least {int(lengths.min(initial=0))}"
                    )
                if a_flat.size != s_flat.size:
                    raise ValueError(
                        f"key 'episode_actions': expected as long as episode_states "
                        f"({s_flat.size}); got {a_flat.size}"
                    )
                cuts = np.cumsum(lengths)[:-1]
                demos = Demonstrations.from_episodes(np.split(s_flat, cuts), np.split(a_flat, cuts))
            else:
                raise ValueError(
                    "no demonstrations: expected key 'demos' ((N, T, 2) (state, action) "
                    "pairs padded with -1) or keys episode_states, episode_actions, "
                    "episode_lengths"
                )
        except (TypeError, ValueError) as err:
            text = str(err)
            raise ValueError(text if text.startswith(where) else f"{where}: {text}") from None
        mask = np.asarray(demos.mask)
        if not mask.any():
            raise ValueError(
                f"{where}: {demo_key} hold no valid steps: every demonstration is empty "
                "(length 0, or -1 padding throughout)"
            )
        demo_max = int(np.asarray(demos.actions)[mask].max(initial=0))

        # the dynamics
        given = [k for k in _LOGS if k in keys]
        if "transitions" in keys and given:
            raise ValueError(f"{where}: give 'transitions' or {', '.join(_LOGS)}, not both")
        num_actions, a_from = None, "the largest logged or demonstrated action"
        if "num_actions" in keys:
            num_actions = scalar("num_actions", "a positive integer")
            if isinstance(num_actions, bool) or int(num_actions) != num_actions or num_actions < 1:
                raise ValueError(
                    f"{where}: key 'num_actions': expected a positive integer; got {num_actions!r}"
                )
            num_actions, a_from = int(num_actions), "key 'num_actions'"
        if X.ndim == 3:
            if num_actions is not None and num_actions != X.shape[1]:
                raise ValueError(
                    f"{where}: key 'num_actions' is {num_actions}, but the (S, A, F) features "
                    f"have A = {X.shape[1]}"
                )
            num_actions, a_from = int(X.shape[1]), "the (S, A, F) features of 'features'"
        if num_actions is None and "reward" in keys and np.ndim(npz["reward"]) == 2:
            num_actions, a_from = int(np.shape(npz["reward"])[1]), "the (S, A) key 'reward'"
        if "transitions" in keys:
            dynamics = "transitions"
            want = f"(S, A, S) = ({S}, A, {S}) probabilities"
            P = get("transitions", want)
            if P.ndim != 3 or P.shape[0] != S or P.shape[2] != S:
                raise ValueError(
                    f"{where}: key 'transitions': expected {want}; got shape {P.shape}"
                )
            if num_actions is not None and P.shape[1] != num_actions:
                raise ValueError(
                    f"{where}: key 'transitions' has A = {P.shape[1]} actions, but A = "
                    f"{num_actions} from {a_from}"
                )
            a_from = "key 'transitions'"
            try:
                mdp = TabularMDP.from_dense(P, discount, start=start)
            except (TypeError, ValueError) as err:
                raise ValueError(f"{where}: key 'transitions' or 'start': {err}") from None
        elif given:
            dynamics = "logged transitions"
            shape = "1-d state or action indices, one per logged transition"
            logs = [ints(k, shape, 1) for k in _LOGS]
            if len({a.size for a in logs}) != 1 or logs[0].size == 0:
                raise ValueError(
                    f"{where}: keys states, actions, next_states: expected 1-d arrays of equal "
                    f"length >= 1; got lengths {[a.size for a in logs]}"
                )
            if num_actions is None:
                num_actions = 1 + max(int(logs[1].max()), demo_max)
                print(
                    f"note: {where}: A = {num_actions} actions, {a_from} plus one (give key "
                    "'num_actions' where the problem has more)"
                )
            try:
                mdp = TabularMDP.from_transitions(
                    *logs, S, num_actions, discount=discount, start=start
                )
            except (TypeError, ValueError) as err:
                raise ValueError(
                    f"{where}: keys states, actions, next_states or start: {err} (S = {S}, "
                    f"the rows of 'features'; A = {num_actions}, from {a_from})"
                ) from None
        else:
            raise ValueError(
                f"{where}: no dynamics: expected key 'transitions' ((S, A, S) = ({S}, A, {S}) "
                "probabilities) or keys states, actions, next_states (1-d ints, one entry per "
                "logged transition)"
            )
        A = mdp.num_actions
        try:
            demos.validate(mdp, name=demo_key)
        except ValueError as err:
            raise ValueError(
                f"{where}: {err} (S = {S}, the rows of 'features'; A = {A}, from {a_from})"
            ) from None
        X = _check_features(X, f"{where}: key 'features'", S, A)
        reward = None
        if "reward" in keys:
            want = f"(S,) = ({S},) or (S, A) = ({S}, {A})"
            reward = get("reward", want)
            if reward.shape not in ((S,), (S, A)) or not np.all(np.isfinite(reward)):
                raise ValueError(
                    f"{where}: key 'reward': expected {want} finite numbers; got shape {reward.shape}"
                )
            reward = reward.astype(np.float64)
        ignored = sorted(keys - set(DATA_KEYS))
    if ignored:
        print(
            f"note: {where}: ignored key(s) {', '.join(ignored)} (it reads {', '.join(DATA_KEYS)})"
        )
    if args.state_action:
        if X.ndim == 3:
            raise ValueError(f"--state-action: {where}'s features are state-action already")
        X = state_action_features(X, A)
    spec = dict(
        source="data",
        data=str(path),
        states=S,
        actions=A,
        discount=mdp.discount,
        dynamics=dynamics,
        demos=demos.num,
        length=demos.length,
        steps=int(np.asarray(demos.lengths).sum()),
    )
    return _Problem(path.name, spec, mdp, X, demos, reward)
