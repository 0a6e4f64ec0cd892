"""Shared helpers for the benchmark scripts (not part of the package)."""

from __future__ import annotations

import datetime
import os
import platform
import time

import jax
import numpy as np


def header(dtype: str) -> str:
    """One line: date, machine (the CPU's model where Linux names it), versions,
    dtype, and the BLAS threads fits run with."""
    import numpyro

    from dgpirl_ppl.inference import get_blas_threads

    cpu = _cpu_model() or platform.processor() or platform.machine()
    return (
        f"# {datetime.datetime.now():%Y-%m-%d %H:%M} | {platform.node()} {cpu}, "
        f"{os.cpu_count()} cores, {jax.devices()[0].platform} | python {platform.python_version()}, "
        f"jax {jax.__version__}, numpyro {numpyro.__version__} | dtype {dtype} | "
        f"BLAS threads in fits {get_blas_threads() or 'as set'}"
    )


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def median_ms(fn, *args, repeats: int = 7, min_time: float = 0.3) -> float:
    """Median wall milliseconds of ``fn(*args)`` (blocked), after one warm-up call."""
    jax.block_until_ready(fn(*args))
    times = []
    start = time.perf_counter()
    while len(times) < repeats or (time.perf_counter() - start < min_time and len(times) < 50):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def alternating_ms(fns, *args, repeats: int = 15) -> list[float]:
    """Median wall milliseconds of each ``fn(*args)`` (blocked), the functions
    called in turn ``repeats`` times after one warm-up call each: a comparison
    that a machine's drift over the run affects alike."""
    for fn in fns:
        jax.block_until_ready(fn(*args))
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times, strict=True):
            t = time.perf_counter()
            jax.block_until_ready(fn(*args))
            ts.append(time.perf_counter() - t)
    return [1e3 * float(np.median(ts)) for ts in times]


def recommended_steps(method: str = "dgpirl") -> int:
    """The optimisation steps ``run_method(method)`` takes by default."""
    from dgpirl_ppl.experiments import METHODS

    return int(METHODS[method]["steps"])


def write_section(path, name: str, text: str) -> bool:
    """Replace the text between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``
    in the Markdown file ``path`` with ``text``; False (nothing written) where the
    file has no such markers. How a page's tables come from the bench that makes
    them, not typed."""
    import re
    from pathlib import Path

    path = Path(path)
    page = path.read_text()
    pattern = re.compile(
        rf"(<!-- bench:{re.escape(name)} -->\n).*?(<!-- /bench:{re.escape(name)} -->)", re.S
    )
    if not pattern.search(page):
        return False
    path.write_text(pattern.sub(lambda m: m.group(1) + text.rstrip() + "\n" + m.group(2), page))
    return True


def add_page_argument(parser, *sections: str) -> None:
    """``--page FILE`` (repeatable): the Markdown files whose ``sections`` the bench
    rewrites with its table (:func:`write_pages`)."""
    names = " and ".join(f"<!-- bench:{s} -->" for s in sections)
    parser.add_argument(
        "--page",
        action="append",
        default=[],
        metavar="FILE",
        help=f"a Markdown file whose {names} section(s) to rewrite with the table (repeatable)",
    )


def command_line(argv=None) -> str:
    """The bench's command as run, without ``--page``/``--out`` (what a page shows)."""
    import sys
    from pathlib import Path

    args = list(sys.argv[1:] if argv is None else argv)
    kept, skip = [], False
    for a in args:
        if skip:
            skip = False
            continue
        if a in ("--page", "--out"):
            skip = True
            continue
        if a.startswith(("--page=", "--out=")):
            continue
        kept.append(a)
    return " ".join(["python", f"bench/{Path(sys.argv[0]).name}", *kept])


def write_pages(pages, section: str, machine: str, lines, about: str = "", argv=None) -> None:
    """Write the table ``lines`` into ``section`` of each page in ``pages``, under
    a line with the command (:func:`command_line`) and ``machine`` (:func:`header`'s
    line without its date: pages carry no dates, the CHANGELOG does), then
    ``about`` (what the table measures) as a sentence."""
    undated = machine.lstrip("# ").split(" | ", 1)[1]
    text = f"`{command_line(argv)}` ({undated}):\n\n"
    if about:
        text += about[0].upper() + about[1:] + ":\n\n"
    text += "\n".join(lines)
    for page in pages:
        wrote = write_section(page, section, text)
        print(f"{page}: {'rewrote' if wrote else 'has no'} <!-- bench:{section} --> section")
