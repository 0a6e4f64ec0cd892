"""Shared pieces of the plotting package: colours, reward reshaping, map primitives.

Worlds are duck-typed: a world needs ``name``, ``shape`` (``(n, n)`` for the
grids, ``(length, lanes, speeds)`` for the highway) and optionally ``layout``
(object colours, cell colours, car maps) and ``params``.

This module holds what the plotting modules share: the colour constants
(:data:`PALETTE`, :data:`CELL_COLOURS`, :data:`PANEL_INCHES`), a reward as an
(S,) array (:func:`_state_reward`, summarising an (S, A) reward over actions),
a colour scale's limits, and the primitives of a world's map -- an
``image[row, col]`` heat map with cell (col, row) centred on integer
coordinates, objects as two-tone dots (primary colour outside, secondary
inside), binary world's cells as blue or red dots, and the highway's cars.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import PatchCollection
from matplotlib.colors import Normalize
from matplotlib.patches import Circle

__all__ = ["CELL_COLOURS", "PALETTE", "PANEL_INCHES"]

#: Object and car colours: primary colours (classes) first, then secondary
#: colours (categories), as the toolkit's ``lines`` colour map is indexed.
#: With two of each: primary blue, red; secondary purple, green.
PALETTE = (
    "tab:blue",
    "tab:red",
    "tab:purple",
    "tab:green",
    "tab:orange",
    "tab:cyan",
    "tab:olive",
    "tab:brown",
    "tab:pink",
    "tab:gray",
)
#: Binary world's cell colours: 0 red, 1 blue.
CELL_COLOURS = ("tab:red", "tab:blue")
#: Inches per grid panel side in figures this module makes: at least 3.2,
#: growing with the grid (0.16 inch a cell) up to 6.
PANEL_INCHES = (3.2, 0.16, 6.0)


# -- data helpers ------------------------------------------------------------
#: How a state-action reward (S, A) is drawn on a map of states: its mean over
#: actions, its largest (the best action's), or one action's (an int).
ACTION_SUMMARIES = ("mean", "max")


def _state_reward(world: Any, reward: Any, actions: str | int = "mean") -> np.ndarray:
    """(S,) float array: the reward, summarised over actions if (S, A) (``actions``:
    ``"mean"``, ``"max"`` or an action's index)."""
    r = np.asarray(reward, dtype=np.float64)
    S = int(np.prod(world.shape))
    if isinstance(actions, bool) or not (
        actions in ACTION_SUMMARIES or isinstance(actions, int | np.integer)
    ):
        raise ValueError(
            f"actions must be one of {ACTION_SUMMARIES} or an action's index; got {actions!r}"
        )
    if r.ndim == 2 and r.shape[0] == S:
        if isinstance(actions, str):
            r = r.mean(axis=1) if actions == "mean" else r.max(axis=1)
        elif 0 <= actions < r.shape[1]:
            r = r[:, int(actions)]
        else:
            raise ValueError(f"actions: no action {actions} in a reward of {r.shape[1]} actions")
    if r.shape != (S,):
        raise ValueError(f"reward must have shape (S,) or (S, A) with S = {S}; got {r.shape}")
    return r


#: Where a grid's row 0 is drawn, by a world's ``origin`` attribute: ``"lower"``
#: (the default; the toolkit's drawings, y upward) or ``"upper"`` (as gymnasium
#: renders its maps, row 0 at the top).
ORIGINS = ("lower", "upper")


def _origin(world: Any) -> str:
    origin = getattr(world, "origin", "lower")
    if origin not in ORIGINS:
        raise ValueError(f"world.origin must be one of {ORIGINS}; got {origin!r}")
    return origin


def _panel_inches(world: Any) -> float:
    smallest, per_cell, largest = PANEL_INCHES
    return float(np.clip(per_cell * max(world.shape), smallest, largest))


def _colour(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


def _layout(world: Any) -> Mapping[str, np.ndarray]:
    return getattr(world, "layout", None) or {}


def _param(world: Any, name: str, default: int) -> int:
    params = getattr(world, "params", None) or {}
    value = params.get(name, default)
    return int(value) if value is not None else default


def _limits(values: Sequence[np.ndarray], vmin, vmax) -> tuple[float, float]:
    lo = min(float(np.min(v)) for v in values) if vmin is None else float(vmin)
    hi = max(float(np.max(v)) for v in values) if vmax is None else float(vmax)
    if hi <= lo:  # a flat reward: centre it in the colour scale
        lo, hi = lo - 0.5, hi + 0.5
    return lo, hi


# -- drawing primitives --------------------------------------------------------
def _heatmap(ax: Axes, image: np.ndarray, cmap: str, norm: Normalize):
    """Draw ``image[row, col]`` with cell (col, row) centred on integer coordinates."""
    rows, cols = image.shape
    im = ax.imshow(
        image,
        origin="lower",
        cmap=cmap,
        norm=norm,
        interpolation="nearest",
        extent=(-0.5, cols - 0.5, -0.5, rows - 0.5),
    )
    ax.set_xlim(-0.5, cols - 0.5)
    ax.set_ylim(-0.5, rows - 0.5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    return im


def _dots(ax: Axes, xs, ys, colours, radius: float) -> None:
    """Filled circles of ``radius`` (data units) at (xs, ys)."""
    if len(xs) == 0:
        return
    patches = [Circle((float(x), float(y)), radius) for x, y in zip(xs, ys, strict=True)]
    coll = PatchCollection(patches, facecolors=list(colours), edgecolors="none", zorder=3)
    ax.add_collection(coll)


def _two_tone(ax: Axes, xs, ys, outer, inner) -> None:
    """Objects as the toolkit draws them: outer ring ``outer``, centre ``inner``."""
    _dots(ax, xs, ys, outer, radius=0.40)
    _dots(ax, xs, ys, inner, radius=0.22)


def _draw_grid_layout(ax: Axes, world: Any) -> None:
    n = world.shape[1]
    layout = _layout(world)
    if "primary" in layout:
        primary, secondary = np.asarray(layout["primary"]), np.asarray(layout["secondary"])
        c1 = _param(world, "c1", int(primary.max(initial=0)))
        where = np.flatnonzero(primary > 0)
        ys, xs = np.divmod(where, n)
        outer = [_colour(c - 1) for c in primary[where]]
        inner = [_colour(c1 + c - 1) for c in secondary[where]]
        _two_tone(ax, xs, ys, outer, inner)
    elif "colors" in layout:
        colors = np.asarray(layout["colors"]).astype(int)
        ys, xs = np.divmod(np.arange(colors.size), n)
        _dots(ax, xs, ys, [CELL_COLOURS[c] for c in colors], radius=0.22)


def _draw_cars(ax: Axes, world: Any) -> None:
    layout = _layout(world)
    if "map1" not in layout:
        return
    map1, map2 = np.asarray(layout["map1"]), np.asarray(layout["map2"])
    c1 = len(_params_tuple(world, "num_cars", (1, 1)))
    road, lane = np.nonzero(map1 > 0)
    outer = [_colour(c - 1) for c in map1[road, lane]]
    inner = [_colour(c1 + c - 1) for c in map2[road, lane]]
    _two_tone(ax, lane, road, outer, inner)


def _params_tuple(world: Any, name: str, default: tuple) -> tuple:
    params = getattr(world, "params", None) or {}
    value = params.get(name, default)
    return tuple(np.atleast_1d(value))


def _is_highway(world: Any) -> bool:
    return len(world.shape) == 3
