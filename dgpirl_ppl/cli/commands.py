"""The command line's subcommands: demo, fit, sweep, report, latent (one function each).

``fit`` runs on a built-in world (``--world``) or on a user's own problem: a
gymnasium environment with its model (``--env``) or arrays in an ``.npz`` file
(``--data``), handed to :mod:`.own_problem`.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path
from typing import Any

from ._args import (
    BASELINES,
    PROBABILISTIC,
    batch_devices,
    batching,
    check_batching,
    check_distributed,
    join_processes,
    lead_print,
    resolve_batching,
)
from ._cache import use_compilation_cache


# -- shared helpers --------------------------------------------------------------------
def _setup(args: argparse.Namespace) -> None:
    """The process's JAX settings, before its first computation: the precision,
    and for the commands that fit (``--no-cache``) the compilation cache."""
    import jax

    jax.config.update("jax_enable_x64", not getattr(args, "float32", False))
    if getattr(args, "float32", False):  # asked for: run_method's advice to switch is not news
        warnings.filterwarnings("ignore", message="run_method: fitting in float32")
    if hasattr(args, "no_cache"):
        use_compilation_cache(not args.no_cache)


def _world_options(args: argparse.Namespace) -> dict[str, Any]:
    opts: dict[str, Any] = {}
    if getattr(args, "determinism", None) is not None:
        opts["determinism"] = args.determinism
    if getattr(args, "cars", None) is not None:
        if args.world != "highway":
            raise ValueError(f"--cars: only the highway has cars, not {args.world}")
        opts["num_cars"] = tuple(args.cars)
    if getattr(args, "discrete", False):
        if args.world == "binaryworld":
            raise ValueError("--discrete: binary world has only its 9 binary features")
        opts["continuous"] = False
    return opts


def _method_options(method: str, args: argparse.Namespace, strict: bool) -> dict[str, Any]:
    """run_method options from the flags; ``strict``: a flag the method cannot take is an error."""
    opts: dict[str, Any] = {}
    if method in PROBABILISTIC:
        if args.steps is not None:
            opts["steps"] = args.steps
        if args.lr is not None:
            opts["lr"] = args.lr
        if args.guide is not None and (method == "dgpirl" or args.guide != "paper"):
            opts["guide"] = args.guide
        elif args.guide is not None and strict:
            raise ValueError(f"--guide paper: the paper's guide is for dgpirl, not {method}")
        if args.layers is not None and method == "dgpirl":
            opts["layers"] = args.layers
        elif args.layers is not None and strict:
            raise ValueError(f"--layers: only dgpirl has latent layers, not {method}")
        if args.warm_start is not None:
            opts["warm_start"] = {"auto": "auto", "on": True, "off": False}[args.warm_start]
    elif args.iterations is not None:
        opts["iterations"] = args.iterations
    if strict and method in BASELINES:
        for flag in ("steps", "lr", "guide", "layers"):
            if getattr(args, flag) is not None:
                raise ValueError(f"--{flag}: the baseline {method} takes --iterations instead")
        if args.warm_start is not None:
            raise ValueError(f"--warm-start: the baseline {method} is not fitted by SVI")
    if strict and method == "gpirl" and args.warm_start is not None:
        raise ValueError("--warm-start: gpirl runs the toolkit's L-BFGS scheme, not SVI steps")
    if strict and method in PROBABILISTIC and args.iterations is not None:
        raise ValueError(f"--iterations: {method} is fitted by SVI; use --steps")
    if method == "gpirl" and not strict:
        # GPIRL runs the toolkit's L-BFGS scheme: a sweep's SVI flags are not for it.
        opts.pop("lr", None)
        opts.pop("guide", None)
        opts.pop("warm_start", None)
    return opts


def _describe_world(world: str, size: int, opts: dict[str, Any]) -> str:
    if world == "binaryworld":
        kind = "9 binary"
    else:
        kind = "discrete" if opts.get("continuous") is False else "continuous"
    shape = f"{size}x{size} {world}" if world != "highway" else f"highway of length {size}"
    return f"{shape} ({kind} features, determinism {opts.get('determinism', 0.7)})"


def _write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=1, allow_nan=True) + "\n", encoding="utf-8")


def _save_pictures(res, out: Path, label: str) -> list[str]:
    """Truth vs learned reward on the training world and the first transfer world."""
    from .. import plotting
    from ..experiments.report import display_scaled

    files = []
    w = res.world
    fig = plotting.plot_rewards(
        w, {"truth": w.reward, label: display_scaled(res.model.reward, w.reward)}
    )
    fig.savefig(out / "rewards.png", dpi=120)
    files.append("rewards.png")
    if res.transfer:
        t = res.transfer[0]
        r = display_scaled(res.transfer_rewards[0], t.reward)
        fig = plotting.plot_rewards(t, {"truth (transfer)": t.reward, label: r})
        fig.savefig(out / "transfer.png", dpi=120)
        files.append("transfer.png")
    if res.model.fit is not None:
        ax = plotting.plot_loss_trace(res.model.fit)
        ax.figure.savefig(out / "loss.png", dpi=120)
        files.append("loss.png")
    return files


# -- demo ------------------------------------------------------------------------------
def _demo(args: argparse.Namespace) -> int:
    _setup(args)
    import numpy as np

    from .. import plotting
    from ..experiments import evaluate_setting
    from ..experiments.report import DISPLAY_NAMES, display_scaled
    from ..mdp import expected_value_difference

    t0 = time.perf_counter()
    if args.small:
        size, demos, length, transfer, steps = 5, 3, 4, 1, 5
    else:
        size, demos, length, transfer, steps = args.size, args.demos, 8, args.transfer, args.steps
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wopts = {"determinism": 0.7}
    print(f"DGP-IRL vs MaxEnt IRL on a {_describe_world('objectworld', size, wopts)},")
    print(
        f"{demos} demonstrations of length {length}, seed {args.seed}, "
        f"{transfer} transfer world(s)",
        flush=True,
    )
    results = {}
    for method in ("dgpirl", "maxent"):
        opts = {} if steps is None else {"steps": steps}
        shown = f"{steps} steps" if steps is not None else "recommended settings"
        print(f"fitting {DISPLAY_NAMES[method]} ({shown}) ...", flush=True)
        res = evaluate_setting(
            "objectworld",
            size,
            method,
            demos,
            args.seed,
            transfer,
            length,
            world_options=wopts,
            progress=not args.quiet,
            **opts,
        )
        print(f"  {DISPLAY_NAMES[method]}: {res.row['seconds']:.1f} s", flush=True)
        results[method] = res
    world, tests = results["dgpirl"].world, results["dgpirl"].transfer
    zero = np.zeros(world.num_states)
    zero_t = [float(expected_value_difference(t.mdp, t.reward, zero)) for t in tests]
    head = f"{'method':<12}{'training EVD':>14}{f'transfer EVD ({transfer})':>20}{'fit s':>8}"
    print()
    print(head)
    print("-" * len(head))
    for method, res in results.items():
        row = res.row
        tr = "–" if row["evd_transfer_mean"] is None else f"{row['evd_transfer_mean']:.2f}"
        print(f"{DISPLAY_NAMES[method]:<12}{row['evd_train']:>14.2f}{tr:>20}{row['seconds']:>8.1f}")
    ztr = f"{np.mean(zero_t):.2f}" if zero_t else "–"
    print(f"{'zero reward':<12}{results['dgpirl'].row['evd_zero']:>14.2f}{ztr:>20}{'':>8}")
    print("(expected value difference: lower is better; 0 is the expert's policy)")
    rewards = {"truth": world.reward}
    rewards.update(
        {DISPLAY_NAMES[m]: display_scaled(r.model.reward, world.reward) for m, r in results.items()}
    )
    plotting.plot_rewards(world, rewards).savefig(out / "rewards.png", dpi=120)
    files = [out / "rewards.png"]
    if tests:
        t = tests[0]
        pred = {"truth (transfer)": t.reward}
        pred.update(
            {
                DISPLAY_NAMES[m]: display_scaled(r.transfer_rewards[0], t.reward)
                for m, r in results.items()
            }
        )
        plotting.plot_rewards(t, pred).savefig(out / "transfer.png", dpi=120)
        files.append(out / "transfer.png")
    _write_json(out / "demo.json", [r.row for r in results.values()])
    files.append(out / "demo.json")
    print(
        "wrote " + ", ".join(str(f) for f in files) + " (learned rewards drawn rescaled "
        "to the truth's range: IRL fixes a reward only up to shift and scale)"
    )
    print(f"total {time.perf_counter() - t0:.1f} s")
    return 0


# -- fit -------------------------------------------------------------------------------
def _fit(args: argparse.Namespace) -> int:
    opts = _method_options(args.method, args, strict=True)
    from .own_problem import _fit_own, _source

    source = _source(args)
    if source != "world":
        return _fit_own(args, source, opts)
    wopts = _world_options(args)
    _setup(args)
    import numpy as np

    from ..experiments import evaluate_setting
    from ..experiments.report import DISPLAY_NAMES

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.method in PROBABILISTIC:
        opts["progress"] = not args.quiet
    res = evaluate_setting(
        args.world,
        args.size,
        args.method,
        args.demos,
        args.seed,
        args.transfer,
        args.length,
        world_options=wopts,
        **opts,
    )
    row = dict(res.row)
    files = ["result.json", "reward.npy"]
    np.save(out / "reward.npy", np.asarray(res.model.reward))
    if res.model.fit is not None:
        res.model.fit.save(out / "fit.npz")
        files.append("fit.npz")
    files += _save_pictures(res, out, DISPLAY_NAMES.get(args.method, args.method))
    row["files"] = files
    _write_json(out / "result.json", row)
    tr = ", ".join(f"{v:.3g}" for v in row["evd_transfer"]) or "none"
    print(
        f"{args.method} on {_describe_world(row['world'], row['size'], wopts)}, "
        f"{args.demos} demonstrations, seed {args.seed}"
    )
    print(f"  training EVD {row['evd_train']:.3g}; transfer EVD {tr}; {row['seconds']:.1f} s")
    if row.get("speeding_prob") is not None:
        print(
            f"  probability of speeding {row['speeding_prob']:.3f} "
            f"(expert {row['speeding_prob_expert']:.3f})"
        )
    print(f"wrote {', '.join(str(out / f) for f in files)}")
    return 0


# -- sweep -----------------------------------------------------------------------------
def _sweep(args: argparse.Namespace) -> int:
    wopts = _world_options(args)
    method_options = {m: _method_options(m, args, strict=False) for m in args.methods}
    part, parts = args.part
    seeds = [s for s in range(args.seeds) if s % parts == part]
    if not seeds:
        raise ValueError(f"--part {part}/{parts}: no seed of 0..{args.seeds - 1} is in it")
    check_distributed(args)
    check_batching(args)
    _setup(args)
    from ..experiments import aggregate, sweep

    join_processes(args)
    resolve_batching(args)
    say = lead_print()
    how = ("" if args.one_at_a_time else "seeds ") + batching(args)
    say(
        f"sweep: {', '.join(args.methods)} on {_describe_world(args.world, args.size or 32, wopts)}; "
        f"demos {args.demos}, seeds {_ranges(seeds)}, {args.transfer} transfer worlds, {how} "
        f"-> {args.out}",
        flush=True,
    )
    rows = sweep(
        args.out,
        args.world,
        args.methods,
        args.demos,
        seeds,
        size=args.size,
        transfer=args.transfer,
        length=args.length,
        world_options=wopts,
        method_options=method_options,
        progress=lambda line: print(line, flush=True),
        on_error="skip" if args.keep_going else "raise",
        batch=not args.one_at_a_time,
        devices=None if args.one_at_a_time else batch_devices(args),
        block_size=args.block_size,
        lanes=args.lanes,
    )
    failed = sum("error" in r for r in rows)
    say(f"{len(rows)} rows in {args.out}" + (f" ({failed} failed)" if failed else ""))
    for s in aggregate(rows):
        tr = (
            ""
            if s["evd_transfer_mean"] is None
            else (f", transfer {s['evd_transfer_mean']:.2f} ± {s['evd_transfer_std']:.2f}")
        )
        say(
            f"  {s['method']:<8} N={s['demos']:<4} EVD {s['evd_train_mean']:.2f} ± "
            f"{s['evd_train_std']:.2f}{tr}  ({s['runs']} seeds)"
        )
    return 1 if failed else 0


def _ranges(seeds: list[int]) -> str:
    """``0-7`` for a run of seeds, else the list."""
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ",".join(map(str, seeds))


# -- report / latent -------------------------------------------------------------------
def _report(args: argparse.Namespace) -> int:
    from ..experiments import report

    if not Path(args.results).exists():
        raise ValueError(f"results: no file {args.results}")
    written = report(args.results, args.out, seed=args.seed, demos=args.demos)
    print("wrote " + ", ".join(str(p) for p in written.values()))
    return 0


def _latent(args: argparse.Namespace) -> int:
    _setup(args)
    from ..experiments import latent_figure

    out = Path(args.out) if args.out else Path(args.fit) / "latent.png"
    fig = latent_figure(args.fit)
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")
    return 0
