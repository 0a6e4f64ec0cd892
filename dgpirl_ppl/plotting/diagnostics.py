"""Fitting and calibration diagnostics: loss traces and interval coverage.

- :func:`plot_loss_trace`: loss (negative ELBO or bound) against step, from a
  (steps,) or (restarts, steps) array, a list of per-restart traces, or a fit
  result; one line per restart, the best in colour.
- :func:`plot_calibration`: the observed coverage, (K,) or (M, K) (one row per
  method), of credible intervals against their (K,) nominal levels.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ._base import _colour

__all__ = ["plot_calibration", "plot_loss_trace"]


def _loss_rows(losses: Any) -> list[np.ndarray]:
    if hasattr(losses, "losses") and hasattr(losses, "steps_run"):  # a FitResult
        return [
            np.asarray(r[: int(n)], float)
            for r, n in zip(losses.losses, losses.steps_run, strict=True)
        ]
    if isinstance(losses, np.ndarray) or not isinstance(losses, Sequence):
        arr = np.asarray(losses, dtype=float)
        if arr.ndim not in (1, 2) or arr.size == 0:
            raise ValueError(
                f"losses must be a (steps,) or (restarts, steps) array; got {arr.shape}"
            )
        return list(np.atleast_2d(arr))
    rows = [np.asarray(r, dtype=float).ravel() for r in losses]
    if not rows or any(r.size == 0 for r in rows):
        raise ValueError("losses must hold at least one non-empty trace")
    return rows


def plot_loss_trace(
    losses: Any,
    ax: Axes | None = None,
    *,
    best: int | None = None,
    yscale: str | None = None,
    label: str = "loss",
) -> Axes:
    """Draw loss (negative ELBO or bound) traces, one line per restart.

    Rejected steps (NaN) leave gaps. The best restart is drawn on top in
    colour, with its final value marked; the others in grey.

    Args:
        losses: a (steps,) or (restarts, steps) array (NaN where a step was
            rejected or not run), a list of per-restart traces, or a fit result
            with ``losses``, ``steps_run`` and ``best_restart``.
        ax: the axes; a new figure by default.
        best: the restart to highlight; by default ``losses.best_restart``
            for a fit result, else the restart with the lowest final value.
        yscale: ``"linear"``, ``"log"`` or ``"symlog"``; by default ``"log"``
            when every value is positive and they span more than two decades,
            ``"symlog"`` when they change sign and span more than two decades,
            else ``"linear"``.
        label: the y-axis label.

    Returns:
        The :class:`~matplotlib.axes.Axes`.
    """
    rows = _loss_rows(losses)
    finals = [r[np.isfinite(r)][-1] if np.isfinite(r).any() else np.inf for r in rows]
    if best is None:
        best = getattr(losses, "best_restart", None)
        best = int(np.argmin(finals)) if best is None else int(best)
    if not 0 <= best < len(rows):
        raise ValueError(f"best must index one of the {len(rows)} restarts; got {best}")
    values = np.concatenate([r[np.isfinite(r)] for r in rows])
    if values.size == 0:
        raise ValueError("losses holds no finite value")
    if yscale is None:
        big = np.abs(values).max()
        small = np.abs(values[values != 0]).min(initial=big)
        wide = small > 0 and big / small > 100.0
        yscale = ("log" if values.min() > 0 else "symlog") if wide else "linear"
    if yscale not in ("linear", "log", "symlog"):
        raise ValueError(f"yscale must be 'linear', 'log' or 'symlog'; got {yscale!r}")
    if ax is None:
        fig = Figure(figsize=(5.5, 3.5), layout="constrained")
        ax = fig.add_subplot()
    for i, r in enumerate(rows):
        if i != best:
            ax.plot(np.arange(1, r.size + 1), r, color="0.65", lw=0.8, label=None)
    r = rows[best]
    ax.plot(np.arange(1, r.size + 1), r, color=_colour(0), lw=1.5, label=f"best (restart {best})")
    if np.isfinite(finals[best]):
        last = np.flatnonzero(np.isfinite(r))[-1]
        ax.plot([last + 1], [r[last]], "o", color=_colour(1), ms=5, zorder=4)
    ax.set_yscale(yscale)
    ax.set_xlabel("step")
    ax.set_ylabel(label)
    if len(rows) > 1:
        ax.plot([], [], color="0.65", lw=0.8, label="other restarts")
    ax.legend(loc="upper right", fontsize="small", frameon=False)
    return ax


def plot_calibration(
    nominal: Any,
    observed: Any,
    labels: Sequence[str] | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Draw the coverage of credible intervals against their nominal level.

    A calibrated posterior lies on the diagonal; below it, intervals are too
    narrow (over-confident), above it too wide.

    Args:
        nominal: (K,) nominal levels in [0, 1].
        observed: (K,) or (M, K) observed coverage in [0, 1], one row per method.
        labels: M names for the legend.
        ax: the axes; a new figure by default.

    Returns:
        The :class:`~matplotlib.axes.Axes`.
    """
    nominal = np.asarray(nominal, dtype=float)
    observed = np.atleast_2d(np.asarray(observed, dtype=float))
    if nominal.ndim != 1 or nominal.size == 0:
        raise ValueError(f"nominal must be a non-empty (K,) array; got shape {nominal.shape}")
    if observed.ndim != 2 or observed.shape[1] != nominal.size:
        raise ValueError(
            f"observed must have shape (K,) or (M, K) with K = {nominal.size}; got {observed.shape}"
        )
    for name, arr in (("nominal", nominal), ("observed", observed)):
        finite = arr[np.isfinite(arr)]
        if np.any(finite < 0) or np.any(finite > 1):
            raise ValueError(f"{name} levels must lie in [0, 1]")
    if labels is not None and len(labels) != observed.shape[0]:
        raise ValueError(f"labels must name the {observed.shape[0]} rows of observed")
    if ax is None:
        fig = Figure(figsize=(4.0, 4.0), layout="constrained")
        ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], ls="--", color="0.5", lw=1.0, label="calibrated")
    order = np.argsort(nominal)
    for i, row in enumerate(observed):
        name = None if labels is None else labels[i]
        ax.plot(nominal[order], row[order], "o-", color=_colour(i), ms=4, label=name)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("nominal level")
    ax.set_ylabel("observed coverage")
    ax.legend(loc="upper left", fontsize="small", frameon=False)
    return ax
