"""Results files: one JSON line per finished setting, and the identity of a row.

A row is written durably (flushed and fsynced, a cut-off last line repaired
first), so a crash loses nothing already finished; :func:`row_key` says which
rows a rerun may skip.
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
    return jsonable({k: v for k, v in options.items() if k not in _UNRECORDED})


def _canonical(value: Any) -> str:
    return json.dumps(jsonable(value), sort_keys=True, separators=(",", ":"))


def row_key(row: Mapping[str, Any]) -> tuple:
    """The identity of a row: (world, size, method, demos, seed, options key).

    The options key is the canonical JSON of the method options, world
    options, demonstration length and number of transfer worlds.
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
def load_results(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read a JSONL results file; a line cut short by a crash is skipped with a warning."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"path: no results file at {path}")
    rows = []
    with open(path, encoding="utf-8") as f:
        for i, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                warnings.warn(f"{path}:{i}: skipping an unreadable line", stacklevel=2)
                continue
            if isinstance(row, dict):
                rows.append(row)
    return rows


def append_row(path: Path, row: Mapping[str, Any]) -> None:
    """Append one row durably (flush + fsync), repairing a cut-off last line first."""
    with open(path, "a+b") as f:
        if f.tell() > 0:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")
        f.write(json.dumps(row, allow_nan=True).encode("utf-8") + b"\n")
        f.flush()
        os.fsync(f.fileno())
