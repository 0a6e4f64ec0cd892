"""The command line's argument types and shared argument groups (world, fitting, precision)."""

from __future__ import annotations

import argparse
import math

from ._cache import add_cache_flag

WORLDS = ("objectworld", "binaryworld", "highway")
PROBABILISTIC = ("maxent", "gpirl", "dgpirl")
BASELINES = ("mmp", "mwal", "learch")
GUIDES = ("paper", "autonormal", "autodelta")


# -- argument types ------------------------------------------------------------------
def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers; got {text!r}"
        ) from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers; got {text!r}")
    return values


def _layers(text: str) -> tuple[int, ...]:
    return tuple(_int_list(text))


def _methods(text: str) -> list[str]:
    names = [v.strip() for v in text.split(",") if v.strip()]
    bad = [n for n in names if n not in PROBABILISTIC + BASELINES]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {bad}; choose from {', '.join(PROBABILISTIC + BASELINES)}"
        )
    return names


def _cars(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 2 or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected two counts CIVILIAN,POLICE; got {text!r}")
    return values


def _integer(low: int):
    """An argparse type: an integer >= ``low`` (1: "a positive integer")."""
    what = "a positive integer" if low == 1 else f"an integer >= {low}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}; got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected {what}; got {text!r}")
        return value

    return parse


_positive = _integer(1)
_count = _integer(0)


def _part(text: str) -> tuple[int, int]:
    """``I/N``: part I (0-based) of N, for splitting a sweep's seeds over N hosts."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        i, n = -1, 0
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"expected I/N with 0 <= I < N; got {text!r}")
    return i, n


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number; got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number; got {text!r}")
    return value


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a probability in [0, 1]; got {text!r}"
        ) from None
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1]; got {text!r}")
    return value


def _add_precision(p: argparse.ArgumentParser) -> None:
    p.add_argument("--float32", action="store_true", help="compute in float32 (default: float64)")
    # float64 is the default now; --x64 stays accepted for old scripts.
    p.add_argument("--x64", action="store_true", help=argparse.SUPPRESS)


def _add_world(p: argparse.ArgumentParser, demos_list: bool) -> None:
    p.add_argument("--world", choices=WORLDS, default="objectworld", help="benchmark world")
    p.add_argument(
        "--size",
        type=_positive,
        default=None,
        help="grid side, or the highway's road length (default 32)",
    )
    if demos_list:
        p.add_argument(
            "--demos",
            type=_int_list,
            default=[4, 8, 16, 32, 64, 128],
            help="comma-separated demonstration counts (default 4,8,16,32,64,128)",
        )
    else:
        p.add_argument("--demos", type=_positive, default=64, help="number of demonstrations")
    p.add_argument("--length", type=_positive, default=8, help="steps per demonstration (8)")
    p.add_argument("--transfer", type=_count, default=4, help="fresh transfer worlds (4)")
    p.add_argument(
        "--determinism",
        type=_probability,
        default=None,
        help="probability of the intended move (world default 0.7)",
    )
    p.add_argument(
        "--cars",
        type=_cars,
        default=None,
        help="highway: civilian,police cars to place (default 17,3)",
    )
    p.add_argument(
        "--discrete",
        action="store_true",
        help="discrete indicator features instead of continuous distances",
    )


def _add_fitting(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=_positive, default=None, help="SVI steps (method default)")
    p.add_argument(
        "--lr", type=_positive_float, default=None, help="Adam learning rate (method default)"
    )
    p.add_argument(
        "--layers",
        type=_layers,
        default=None,
        help="DGP-IRL latent widths, e.g. 6,4 for a three-layer stack (default: the recommended setting)",
    )
    p.add_argument(
        "--guide",
        choices=GUIDES,
        default=None,
        help="variational family of maxent, gpirl, dgpirl ('paper': dgpirl only; "
        "default: paper for dgpirl, autodelta otherwise)",
    )
    p.add_argument(
        "--iterations",
        type=_positive,
        default=None,
        help="iterations of the baselines mmp, mwal, learch",
    )
    p.add_argument(
        "--warm-start",
        choices=["auto", "on", "off"],
        default=None,
        help="start each SVI step's planner from the previous step's solution (the same "
        "fit up to roundoff; default auto: from 4,096 states, where it is faster)",
    )
    _add_precision(p)
    add_cache_flag(p)


def add_batching(p: argparse.ArgumentParser) -> None:
    """``--one-at-a-time``, ``--block-size`` and ``--lanes``, for a command that runs a sweep
    (the sweep command and ``bench/reproduce.py``)."""
    p.add_argument(
        "--one-at-a-time",
        action="store_true",
        help="fit every setting on its own (default: the seeds of a method and "
        "demonstration count are fitted as one batch, in blocks spread over every device)",
    )
    p.add_argument(
        "--block-size",
        type=_positive,
        default=None,
        help="the most fits one compiled program runs (default 4 on CPU devices, 8 on "
        "accelerators): a batch of more seeds runs as several blocks, dealt out over the "
        "devices; the digits depend on it, not on the number of devices or lanes",
    )
    p.add_argument(
        "--lanes",
        type=_positive,
        default=None,
        help="blocks one device runs side by side, a thread each (default: one per core "
        "on CPU devices, shared out over them; 1 on accelerators); only the time depends on it",
    )


def check_batching(args: argparse.Namespace) -> None:
    """``--block-size`` and ``--lanes`` only for batched fits (``ValueError`` with
    ``--one-at-a-time``, which batches nothing)."""
    for flag in ("block_size", "lanes"):
        if getattr(args, flag, None) is not None and args.one_at_a_time:
            option = "--" + flag.replace("_", "-")
            what = "sizes" if flag == "block_size" else "runs"
            raise ValueError(f"{option} {what} batched fits: drop --one-at-a-time")


def batch_devices(args: argparse.Namespace) -> str:
    """The devices a sweep's batches are spread over (``fit_batch``'s ``devices``)."""
    return "global" if args.distributed else "all"


def resolve_batching(args: argparse.Namespace) -> None:
    """Fill in ``--block-size`` and ``--lanes`` from the library's defaults for the
    sweep's devices (after ``jax.distributed.initialize()``, which must come
    before the backend starts)."""
    if args.one_at_a_time:
        return
    from ..inference.batch import default_block_size, default_lanes

    if args.block_size is None:
        args.block_size = default_block_size(batch_devices(args))
    if args.lanes is None:
        args.lanes = default_lanes(batch_devices(args))


def batching(args: argparse.Namespace) -> str:
    """How a sweep fits its settings, for its first line: ``one at a time``, or
    ``batched in blocks of N over D <backend> device(s)`` (``of P process(es)``
    with ``--distributed``, whose devices are every process's), ``, L side by
    side on each`` where a device runs several (after :func:`resolve_batching`)."""
    if args.one_at_a_time:
        return "one at a time"
    import jax

    count = jax.device_count() if args.distributed else len(jax.local_devices())
    where = f"{count} {jax.default_backend()} device(s)"
    if args.distributed:
        where += f" of {jax.process_count()} process(es)"
    side = f", {args.lanes} side by side on each" if args.lanes > 1 else ""
    return f"batched in blocks of {args.block_size} over {where}{side}"


def lead_print():
    """``print`` on process 0, a no-op on the others (a run's lines once, not once a process)."""
    import jax

    return print if jax.process_index() == 0 else (lambda *_a, **_k: None)


def add_distributed(p: argparse.ArgumentParser, what: str) -> None:
    """``--distributed`` and its three companions, for a command that runs ``what``
    over several processes (the sweep command and ``bench/reproduce.py``)."""
    p.add_argument(
        "--distributed",
        action="store_true",
        help=f"one {what} over the devices of several processes or hosts: every process "
        "runs this same command; jax.distributed.initialize() joins them (from SLURM, "
        "Open MPI, or --coordinator, --num-processes and --process-id), each batch's "
        "blocks are spread over every device of every process, and process 0 writes "
        "the results",
    )
    p.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="with --distributed: process 0's address (default: the cluster's, or "
        "$JAX_COORDINATOR_ADDRESS)",
    )
    p.add_argument("--num-processes", type=_positive, help="with --distributed: how many processes")
    p.add_argument("--process-id", type=_count, help="with --distributed: this process's rank")


def check_distributed(args: argparse.Namespace) -> None:
    """``--distributed``'s companions only with it, and it with neither ``--part``
    nor ``--one-at-a-time`` (``ValueError`` naming the flag)."""
    if not args.distributed:
        for flag in ("coordinator", "num_processes", "process_id"):
            if getattr(args, flag) is not None:
                raise ValueError(f"--{flag.replace('_', '-')} is for --distributed runs")
        return
    if args.one_at_a_time:
        raise ValueError("--distributed spreads batched fits: drop --one-at-a-time")
    if getattr(args, "part", (0, 1)) != (0, 1):
        raise ValueError("--distributed runs one sweep over every process: drop --part")


def join_processes(args: argparse.Namespace) -> None:
    """``jax.distributed.initialize()`` with the flags of :func:`add_distributed`
    (after :func:`check_distributed`), when ``--distributed`` is given."""
    if args.distributed:
        import jax

        jax.distributed.initialize(coordinator_address=args.coordinator,
                                   num_processes=args.num_processes, process_id=args.process_id)  # fmt: skip
