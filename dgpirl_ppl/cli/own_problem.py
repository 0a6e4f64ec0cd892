"""``dgpirl-ppl fit`` on a user's own problem: a gymnasium environment with its
model (``--env``) or arrays in an ``.npz`` file (``--data``; :func:`.problem._data_problem`
reads them). The built-in worlds' ``fit`` is :func:`.commands._fit`, which hands
the other two sources here.
"""

from __future__ import annotations

import argparse
import re
import time
import warnings
from pathlib import Path
from typing import Any

from .._compat import cliff_cells
from ._args import (
    ENV_DEFAULTS,
    ENV_ONLY,
    EXPERT_INFORMATION_FLOOR,
    EXPERTS,
    PROBABILISTIC,
    WORLD_DEFAULTS,
    WORLD_ONLY,
)
from .commands import _setup, _write_json
from .problem import _check_features, _data_problem, _Problem


# -- fit on a user's own problem: --env, --data --------------------------------------
def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _source(args: argparse.Namespace) -> str:
    """The fit command's problem, ``"world"``, ``"env"`` or ``"data"``: a flag of another
    source is a ``ValueError`` naming it; the source's defaults are filled in."""
    source = "env" if args.env is not None else "data" if args.data is not None else "world"
    if source == "world":
        for dest, unset in ENV_ONLY.items():
            if getattr(args, dest) != unset:
                raise ValueError(f"{_flag(dest)}: for --env ID, not the built-in worlds")
        if args.state_action:
            raise ValueError("--state-action: for --env or --data, not the built-in worlds")
        args.world = args.world or "objectworld"
        for dest, value in WORLD_DEFAULTS.items():
            if getattr(args, dest) is None:
                setattr(args, dest, value)
        return source
    for dest, unset in WORLD_ONLY.items():
        if getattr(args, dest) != unset:
            hint = ""
            if dest == "demos":
                hint = "; use --expert-demos N" if source == "env" else "; they are the file's"
            raise ValueError(f"{_flag(dest)}: for --world, not --{source}{hint}")
    if source == "data":
        for dest, unset in [*ENV_ONLY.items(), ("length", None)]:
            if getattr(args, dest) != unset:
                hint = {"features": "; the file holds the features"}.get(
                    dest, "" if dest == "env_option" else "; the file holds the demonstrations"
                )
                raise ValueError(f"{_flag(dest)}: for --env, not --data{hint}")
        return source
    for dest, value in ENV_DEFAULTS.items():
        if getattr(args, dest) is None:
            setattr(args, dest, value)
    return source


def _make_env(env_id: str, options: dict[str, Any]):
    """``gymnasium.make(env_id, **options)``, its failures as ``ValueError``s naming the flag."""
    try:
        import gymnasium as gym
    except ImportError:
        raise ValueError(
            '--env needs gymnasium, an optional dependency: pip install "dgpirl_ppl[gym]"'
        ) from None
    try:
        return gym.make(env_id, **options)
    except gym.error.Error as err:
        raise ValueError(f"--env {env_id}: {err}") from None
    except TypeError as err:
        raise ValueError(f"--env-option: {env_id} does not take {options}: {err}") from None
    except (KeyError, ValueError, IndexError) as err:  # a value the environment refuses
        raise ValueError(
            f"--env-option: {env_id} refused {options}: {type(err).__name__}: {err}"
        ) from None


#: Where ``result.json``'s EVD is measured, by the problem's dynamics.
_EVD_MODELS = {
    "env": "the environment's (TabularMDP.from_gymnasium)",
    "transitions": "key 'transitions'",
    "logged transitions": "estimated from the logged transitions (TabularMDP.from_transitions)",
}


def _as_flags(message: str) -> str:
    """A warning's advice in the command line's terms: ``--steps 600`` for ``steps=600``."""
    message = message.replace("more steps= (or restarts=)", "more --steps")
    return re.sub(r"\bsteps=(\d+)", r"--steps \1", message)


def _shown(evd: float, scale: float) -> str:
    """An EVD for the terminal: roundoff below 1e-9 of the zero reward's shown as 0."""
    return f"{0.0 if abs(evd) <= 1e-9 * max(1.0, abs(scale)) else evd:.4g}"


def _grid(env: Any, num_states: int) -> tuple[tuple[int, int] | None, list[str] | None]:
    """``(rows, cols)`` and each cell's letter where the environment's states are the cells
    of a grid (FrozenLake: its tiles; CliffWalking: S, C for the cliff, G); else ``(None, None)``."""
    import numpy as np

    base = env.unwrapped
    name = type(base).__name__
    if name == "FrozenLakeEnv":
        desc = np.asarray(base.desc)
        shape, marks = desc.shape, [c.decode() for c in desc.reshape(-1)]
    elif name == "CliffWalkingEnv":
        shape = tuple(int(v) for v in base.shape)
        cliff = np.asarray(cliff_cells(base)).reshape(-1)
        marks = ["C" if c else "" for c in cliff]
        marks[int(base.start_state_index)], marks[-1] = "S", "G"
    else:
        return None, None
    if shape[0] * shape[1] != num_states:
        return None, None
    return (int(shape[0]), int(shape[1])), marks


def _env_problem(args: argparse.Namespace) -> _Problem:
    """``--env``: the environment's model, its expert's demonstrations, the features."""
    import jax
    import numpy as np

    from ..mdp import (
        TabularMDP,
        gymnasium_features,
        gymnasium_reward,
        sample_demonstrations,
        soft_value_iteration,
        state_action_features,
        value_iteration,
    )

    options = dict(args.env_option or [])
    env = _make_env(args.env, options)
    try:
        mdp = TabularMDP.from_gymnasium(env, discount=0.99)
    except (TypeError, ValueError) as err:
        raise ValueError(f"--env {args.env}: {err}") from None
    S, A = mdp.num_states, mdp.num_actions
    r_true = gymnasium_reward(env)
    if args.features in ("auto", "onehot"):
        X, kind = gymnasium_features(env, args.features), args.features
    else:
        path = Path(args.features)
        if path.suffix != ".npy" or not path.is_file():
            raise ValueError(
                f"--features: expected auto, onehot or an existing .npy file; got {path}"
            )
        try:
            X = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise ValueError(
                f"--features {path}: not a .npy array NumPy can read ({err})"
            ) from None
        X, kind = _check_features(X, f"--features {path}", S, A), str(path)
    if args.state_action:
        if X.ndim == 3:
            raise ValueError(f"--state-action: --features {kind} are state-action already")
        X = state_action_features(X, A)
    if args.expert == "optimal":
        policy = value_iteration(mdp, r_true).policy
    else:
        policy = soft_value_iteration(mdp, 10.0 * r_true).policy
    key = jax.random.PRNGKey(args.seed)
    demos = sample_demonstrations(key, mdp, policy, num=args.expert_demos, length=args.length)
    information = _expert_information(policy, demos)
    notes = []
    if information < EXPERT_INFORMATION_FLOOR:
        other = "; --expert optimal demonstrates the reward's optimal policy"
        notes.append(
            f"the expert, the {EXPERTS[args.expert]}, is close to uniform here: its "
            f"action distribution is {information:.2g} nats from the uniform one per "
            "demonstrated state, so its demonstrations say little about the reward, and "
            "an EVD measures how a method extrapolates beyond them"
            + (other if args.expert == "soft" else "")
        )
    grid, marks = _grid(env, S)
    shown = ", ".join(f"{k}={v}" for k, v in options.items())
    label = f"{args.env}" + (f" ({shown})" if shown else "")
    spec = dict(
        source="env",
        env=args.env,
        env_options=options,
        states=S,
        actions=A,
        discount=mdp.discount,
        features=kind,
        demos=args.expert_demos,
        length=args.length,
        expert=f"{EXPERTS[args.expert]}, from mdp.start",
        expert_information=information,
    )
    return _Problem(label, spec, mdp, X, demos, r_true, grid, marks, notes)


def _expert_information(policy: Any, demos: Any) -> float:
    """The mean KL divergence (nats) of the (S, A) ``policy`` from the uniform one over
    the demonstrated states: 0 for a uniform expert, log A for a deterministic one."""
    import numpy as np

    pi = np.asarray(policy, np.float64)[np.asarray(demos.states)[np.asarray(demos.mask)]]
    logs = np.log(np.where(pi > 0, pi * pi.shape[-1], 1.0))
    return float(np.mean(np.sum(pi * logs, -1)))


#: The keys ``--data`` reads (anything else is reported and ignored).
def _reward_picture(path: Path, problem: _Problem, learned: Any, label: str) -> None:
    """The true reward's and the learned one's (max over actions of an (S, A) one) as
    images of the grid, each on its own colour scale, the cells' letters on them."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows, cols = problem.grid
    panels = {}
    if problem.reward is not None:
        panels["truth" + (" (max over actions)" if problem.reward.ndim == 2 else "")] = (
            problem.reward
        )
    panels[label + (" (max over actions)" if np.ndim(learned) == 2 else "")] = learned
    side = min(6.0, max(2.5, 0.45 * max(rows, cols)))
    width = side * cols / max(rows, cols)
    fig = Figure(figsize=(len(panels) * (width + 1.0), side * rows / max(rows, cols) + 0.6),
                 layout="constrained")  # fmt: skip
    FigureCanvasAgg(fig)
    for ax, (title, r) in zip(fig.subplots(1, len(panels), squeeze=False)[0], panels.items(),
                              strict=True):  # fmt: skip
        r = np.asarray(r, np.float64)
        grid = (r.max(-1) if r.ndim == 2 else r).reshape(rows, cols)
        im = ax.imshow(grid, cmap="gray", interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.8)
        if problem.marks is not None and rows * cols <= 400:
            for s, mark in enumerate(problem.marks):
                if mark:
                    ax.text(s % cols, s // cols, mark, ha="center", va="center", color="tab:red",
                            fontsize="small")  # fmt: skip
        ax.set_title(title, fontsize="medium")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.savefig(path, dpi=120)


def _fit_own(args: argparse.Namespace, source: str, opts: dict[str, Any]) -> int:
    """``fit --env ID`` or ``fit --data FILE.npz``: run_method on the user's problem."""
    t0 = time.perf_counter()
    _setup(args)
    import datetime

    import jax
    import numpy as np

    from .. import plotting
    from ..experiments import ConvergenceWarning, run_method
    from ..experiments.report import DISPLAY_NAMES
    from ..experiments.results import jsonable, recorded_options
    from ..mdp import expected_value_difference

    problem = _env_problem(args) if source == "env" else _data_problem(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.method in PROBABILISTIC:
        opts["progress"] = not args.quiet
    X, mdp, demos = problem.features, problem.mdp, problem.demos
    print(
        f"{args.method} on {problem.label}: {mdp.num_states} states, {mdp.num_actions} actions, "
        f"features {X.shape}; {demos.num} demonstrations of {demos.length} steps, seed {args.seed}",
        flush=True,
    )
    for note in problem.notes:
        print(f"  warning (expert): {note}", flush=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        rm = run_method(args.method, X, mdp, demos, seed=args.seed, **opts)
    fired = [{"check": "expert", "message": note} for note in problem.notes]
    for w in caught:
        if issubclass(w.category, ConvergenceWarning):
            fired.append({"check": getattr(w.message, "check", ""), "message": str(w.message)})
            print(f"  warning ({fired[-1]['check']}): {_as_flags(str(w.message))}", flush=True)
        else:  # not ours to keep: shown as they would have been
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    learned = np.asarray(rm.reward, np.float64)
    evd = zero = None
    if problem.reward is not None:
        evd = float(expected_value_difference(mdp, problem.reward, learned))
        zero = float(expected_value_difference(mdp, problem.reward, np.zeros_like(learned)))
    files = ["result.json", "reward.npy"]
    np.save(out / "reward.npy", learned)
    label = DISPLAY_NAMES.get(args.method, args.method)
    if problem.grid is not None:
        _reward_picture(out / "rewards.png", problem, learned, label)
        files.append("rewards.png")
    if rm.fit is not None:
        ax = plotting.plot_loss_trace(rm.fit)
        ax.figure.savefig(out / "loss.png", dpi=120)
        files.append("loss.png")
    row = dict(
        problem.spec,
        method=args.method,
        feature_shape=list(X.shape),
        state_action=X.ndim == 3,
        seed=args.seed,
        reward_shape=list(learned.shape),
        evd_train=evd,
        evd_zero=zero,
        evd_planner="greedy (value iteration), from mdp.start (uniform where none)",
        evd_model=_EVD_MODELS.get(problem.spec.get("dynamics"), _EVD_MODELS["env"]),
        seconds=float(rm.seconds),
        seconds_total=time.perf_counter() - t0,
        warnings=fired,
        options=recorded_options(opts),
        settings=jsonable(rm.options),
        files=files,
        x64=bool(jax.config.jax_enable_x64),
        finished=datetime.datetime.now().isoformat(timespec="seconds"),
    )
    _write_json(out / "result.json", jsonable(row))
    if evd is None:
        print(f"  no true reward (key 'reward'): no EVD; fit {row['seconds']:.1f} s")
    else:
        print(
            f"  training EVD {_shown(evd, zero)} (zero reward {_shown(zero, zero)}); "
            f"fit {row['seconds']:.1f} s, total {row['seconds_total']:.1f} s"
        )
        if problem.spec.get("dynamics") == "logged transitions":
            print(
                "  note: the EVD is measured in the model estimated from the logged transitions, "
                "where a pair the logs never tried stays put: a reward paying on such pairs scores "
                "otherwise there than in the environment (to score it in the environment's "
                "model: dgpirl_ppl.expected_value_difference(mdp, reward, np.load('reward.npy')))"
            )
    print(f"wrote {', '.join(str(out / f) for f in files)}")
    return 0


# -- sweep -----------------------------------------------------------------------------
