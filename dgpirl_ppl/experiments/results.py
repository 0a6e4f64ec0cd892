"""Results files: one JSON line per finished setting, and the identity of a row.

A row is written durably (one write, flushed and fsynced; a last line cut
off by a crash is dropped first), so a crash loses nothing already finished
and leaves at most a torn last line, which :func:`load_results` skips;
:func:`row_key` says which rows a rerun may skip.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

__all__ = ["append_row", "jsonable", "load_results", "recorded_options", "row_key"]

# Options that change how a fit reports, not what it computes: not part of a row's key.
_UNRECORDED = ("progress",)


# -- JSON ------------------------------------------------------------------
def jsonable(value: Any) -> Any:
    """A JSON-able copy: tuples to lists, numpy to Python, objects to their names."""
    if isinstance(value, bool | int | float | str | type(None)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray | jax.Array):
        return np.asarray(value).tolist()
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, type) or callable(value) and hasattr(value, "__name__"):
        return value.__name__
    return type(value).__name__


def recorded_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """The method options a row records: JSON-able, without those that only change reporting.

    Args:
        options: the method options of a setting (``steps``, ``progress``, ...).

    Returns:
        dict: :func:`jsonable` of ``options`` without ``progress``.
    """
    return jsonable({k: v for k, v in options.items() if k not in _UNRECORDED})


def _canonical(value: Any) -> str:
    return json.dumps(jsonable(value), sort_keys=True, separators=(",", ":"))


def row_key(row: Mapping[str, Any]) -> tuple:
    """The identity of a row: (world, size, method, demos, seed, options key).

    The options key is the canonical JSON of the method options, world
    options, demonstration length and number of transfer worlds.

    Args:
        row: a result row (see :func:`run_setting`).

    Returns:
        tuple: ``(world, size, method, demos, seed, options_key)``.
    """
    extra = dict(
        options=row.get("options", {}),
        world_options=row.get("world_options", {}),
        length=row.get("length"),
        transfer=row.get("transfer"),
    )
    return (
        row["world"],
        int(row["size"]),
        row["method"],
        int(row["demos"]),
        int(row["seed"]),
        _canonical(extra),
    )


# -- results files -------------------------------------------------------------------
def _parse_row(line: bytes) -> dict[str, Any] | None:
    """The row on one line of a results file, or ``None`` if it is not a JSON object."""
    try:
        row = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return row if isinstance(row, dict) else None


def load_results(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read a JSONL results file (one JSON object per line).

    A last line that is not a complete row -- what a sweep killed mid-write
    leaves -- is skipped with a ``UserWarning`` naming the file and line; an
    unreadable line before the last is corruption and raises ``ValueError``.
    Blank lines are ignored.

    Args:
        path: the results file.

    Returns:
        The rows, a list of dicts, in file order.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"path: no results file at {path}")
    lines = [(i, line) for i, line in enumerate(path.read_bytes().split(b"\n"), 1) if line.strip()]
    rows = []
    for k, (i, line) in enumerate(lines):
        row = _parse_row(line)
        if row is not None:
            rows.append(row)
        elif k == len(lines) - 1:
            warnings.warn(
                f"{path}:{i}: skipping an unreadable line (the last line, cut off by an "
                "interrupted write; the next append_row drops it)",
                stacklevel=2,
            )
        else:
            raise ValueError(
                f"path: {path}:{i} is not a JSON row, and rows follow it: the results file "
                "is corrupt (remove or repair that line)"
            )
    return rows


def _last_line_start(f: Any, size: int, chunk: int = 1 << 16) -> int:
    """The offset just past the last newline in the open binary file ``f`` (0 if none)."""
    end = size
    while end > 0:
        start = max(0, end - chunk)
        f.seek(start)
        pos = f.read(end - start).rfind(b"\n")
        if pos >= 0:
            return start + pos + 1
        end = start
    return 0


def _line_number(f: Any, offset: int, chunk: int = 1 << 20) -> int:
    """The 1-based number of the line that starts at ``offset`` in the open binary file ``f``."""
    f.seek(0)
    count, left = 1, offset
    while left > 0:
        block = f.read(min(chunk, left))
        count += block.count(b"\n")
        left -= len(block)
    return count


def append_row(path: str | os.PathLike, row: Mapping[str, Any]) -> None:
    """Append one row durably: one complete line, one write, then flush and fsync.

    If the file does not end with a newline, its last line was cut off by a
    crash: a fragment that is not a complete row is truncated away first
    (with a ``UserWarning`` naming the file and line), a complete row only
    gets its newline back. Either way the new row starts on a fresh line and
    every line stays parseable.

    Args:
        path: the JSONL results file (created if missing).
        row: a JSON-able mapping (NaN and infinities allowed).
    """
    path = Path(path)
    data = json.dumps(row, allow_nan=True).encode("utf-8") + b"\n"  # fails before any write
    with open(path, "a+b") as f:
        size = f.seek(0, os.SEEK_END)
        if size > 0:
            f.seek(size - 1)
            if f.read(1) != b"\n":
                start = _last_line_start(f, size)
                f.seek(start)
                fragment = f.read(size - start)
                if _parse_row(fragment) is not None:
                    data = b"\n" + data  # a whole row that lost only its newline
                else:
                    if fragment.strip():
                        warnings.warn(
                            f"{path}:{_line_number(f, start)}: dropping a cut-off last line "
                            f"({size - start} bytes) before appending",
                            stacklevel=2,
                        )
                    f.truncate(start)
        f.write(data)  # append mode: the line goes to the end, in one write
        f.flush()
        os.fsync(f.fileno())
