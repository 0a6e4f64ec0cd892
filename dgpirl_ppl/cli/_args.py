"""The command line's argument types and shared argument groups (world, fitting, precision)."""

from __future__ import annotations

import argparse
import ast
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


def _add_world(p: argparse.ArgumentParser, demos_list: bool, own_problems: bool = False) -> None:
    """The built-in world's flags; with ``own_problems`` (the fit command) ``--world`` is
    one of three sources of the problem, with ``--env`` and ``--data``
    (:func:`_add_own_problem`), and the flags that default by source default to None."""
    if own_problems:
        group = q = p.add_argument_group(
            "the problem",
            "one of --world (default: objectworld), --env or --data; --size, --demos, "
            "--transfer, --determinism, --cars and --discrete are for --world",
        )
        source = group.add_mutually_exclusive_group()
        source.add_argument(
            "--world", choices=WORLDS, default=None, help="benchmark world (default objectworld)"
        )
        source.add_argument(
            "--env",
            metavar="ID",
            default=None,
            help="a gymnasium environment that exposes its model (FrozenLake-v1, "
            "CliffWalking-v1, Taxi-v4, ...): its expert demonstrates (--expert-demos)",
        )
        source.add_argument(
            "--data",
            metavar="FILE.npz",
            default=None,
            help="your own problem: features, transitions (or logged states, actions, "
            "next_states), demos (or episode_states, episode_actions, episode_lengths), "
            "optional discount, start, reward, num_actions (docs/your_environment.md)",
        )
    else:
        p.add_argument("--world", choices=WORLDS, default="objectworld", help="benchmark world")
        q = p  # (fit: the flags below go under "the problem" in its help)
    q.add_argument(
        "--size",
        type=_positive,
        default=None,
        help="grid side, or the highway's road length (default 32)",
    )
    if demos_list:
        q.add_argument(
            "--demos",
            type=_int_list,
            default=[4, 8, 16, 32, 64, 128],
            help="comma-separated demonstration counts (default 4,8,16,32,64,128)",
        )
    else:
        q.add_argument(
            "--demos",
            type=_positive,
            default=None if own_problems else 64,
            help="number of demonstrations (default 64)",
        )
    q.add_argument(
        "--length",
        type=_positive,
        default=None if own_problems else 8,
        help="steps per demonstration (8; with --env 20)" if own_problems else
        "steps per demonstration (8)",
    )  # fmt: skip
    q.add_argument(
        "--transfer",
        type=_count,
        default=None if own_problems else 4,
        help="fresh transfer worlds (4)",
    )
    q.add_argument(
        "--determinism",
        type=_probability,
        default=None,
        help="probability of the intended move (world default 0.7)",
    )
    q.add_argument(
        "--cars",
        type=_cars,
        default=None,
        help="highway: civilian,police cars to place (default 17,3)",
    )
    q.add_argument(
        "--discrete",
        action="store_true",
        help="discrete indicator features instead of continuous distances",
    )


#: The fit command's flags that default by source: their defaults for ``--world``.
WORLD_DEFAULTS = {"demos": 64, "length": 8, "transfer": 4}
#: The flags for ``--world`` only (the value each has when not given).
WORLD_ONLY = {"size": None, "demos": None, "transfer": None, "determinism": None,
              "cars": None, "discrete": False}  # fmt: skip
#: The flags for ``--env`` only (the value each has when not given).
ENV_ONLY = {"env_option": None, "expert": None, "expert_demos": None, "features": None}
#: ``--env``'s defaults: the expert, its demonstrations, their length, the features.
ENV_DEFAULTS = {"expert": "soft", "expert_demos": 32, "length": 20, "features": "auto"}
#: ``--expert``'s choices: what each demonstrates.
EXPERTS = {
    "soft": "soft-optimal policy of 10 x gymnasium_reward(env)",
    "optimal": "optimal (greedy) policy of gymnasium_reward(env)",
}
#: Below this many nats per demonstrated state from the uniform policy (the mean
#: KL divergence), ``--env``'s expert is reported as close to uniform: the soft
#: expert on slippery FrozenLake is within 0.001, on the deterministic 8x8 map 0.08.
EXPERT_INFORMATION_FLOOR = 0.02


def _env_option(text: str) -> tuple[str, object]:
    """``KEY=VALUE``, the value a Python literal where it parses as one (``False``,
    ``0.5``, ``[1, 2]``; also ``true``, ``false`` and ``none`` in any case, as a
    shell user writes them), else the text (``8x8``)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(
            f"expected KEY=VALUE (e.g. is_slippery=False); got {text!r}"
        )
    words = {"true": True, "false": False, "none": None}
    if value.strip().lower() in words:
        return key, words[value.strip().lower()]
    try:
        parsed = ast.literal_eval(value.strip())
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        parsed = value
    return key, parsed


def _add_own_problem(p: argparse.ArgumentParser) -> None:
    """``--env``'s and ``--data``'s companions: the environment's options, the expert's
    demonstrations, the features (after :func:`_add_world` with ``own_problems``)."""
    group = p.add_argument_group("with --env (--state-action also with --data)")
    group.add_argument(
        "--env-option",
        type=_env_option,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="an option of gymnasium.make, a Python literal where it is one "
        "(e.g. map_name=8x8, is_slippery=False); repeatable",
    )
    group.add_argument(
        "--expert",
        choices=tuple(EXPERTS),
        default=None,
        help="who demonstrates: soft (default), the soft-optimal policy of 10 x the "
        "environment's reward (close to uniform where the reward is small and far, as on "
        "slippery FrozenLake: reported), or optimal, the reward's optimal policy",
    )
    group.add_argument(
        "--expert-demos",
        type=_positive,
        default=None,
        metavar="N",
        help="demonstrations of the expert (--expert), from the environment's start (default 32)",
    )
    group.add_argument(
        "--features",
        default=None,
        metavar="auto|onehot|FILE.npy",
        help="auto (default): tiles or one-hots with the row and column for FrozenLake, "
        "CliffWalking and Taxi, one-hot states otherwise; onehot: one-hot states; or an "
        "(S, F) or (S, A, F) array of your own",
    )
    group.add_argument(
        "--state-action",
        action="store_true",
        help="fit a state-action reward (S, A): features (S, A, F + A), the state's "
        "next to the action's one-hot",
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
    from ..inference.engine.batch import default_block_size, default_lanes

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
