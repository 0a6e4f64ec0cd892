"""Pictures of benchmark worlds and rewards (numpy and matplotlib only).

Figures are built with :class:`matplotlib.figure.Figure` directly, not through
``pyplot``: nothing global is kept, no display is needed, and ``fig.savefig``
renders with Agg. In a notebook, a returned figure displays itself.

Worlds are duck-typed: a world needs ``name``, ``shape`` (``(n, n)`` for the
grids, ``(length, lanes, speeds)`` for the highway) and optionally ``layout``
(object colours, cell colours, car maps) and ``params``.

Reward maps (paper Figures 2 and 4): the reward as a grey-scale heat map (white
high, black low, like the toolkit's drawings); object world's objects as dots
with the primary colour outside and the secondary colour inside; binary world's
cells as blue or red dots; the highway as one panel per speed, road position
upward and lanes across, cars drawn like objects (class outside, category
inside).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import PatchCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Circle

__all__ = ["PALETTE", "plot_reward", "plot_rewards", "reward_grid"]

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
def _state_reward(world: Any, reward: Any) -> np.ndarray:
    """(S,) float array: the reward, averaged over actions if (S, A)."""
    r = np.asarray(reward, dtype=np.float64)
    S = int(np.prod(world.shape))
    if r.ndim == 2 and r.shape[0] == S:
        r = r.mean(axis=1)
    if r.shape != (S,):
        raise ValueError(f"reward must have shape (S,) or (S, A) with S = {S}; got {r.shape}")
    return r


def reward_grid(world: Any, reward: Any) -> np.ndarray:
    """The reward laid out for drawing.

    Args:
        world: a world (``shape``).
        reward: (S,) or (S, A) array (averaged over actions).

    Returns:
        ``(n, n)`` array indexed ``[y, x]`` for the grids; ``(length, lanes,
        speeds)`` for the highway.
    """
    return _state_reward(world, reward).reshape(world.shape)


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


def _draw_panels(
    axes: Sequence[Axes], world: Any, reward: Any, cmap: str, norm: Normalize, label: str | None
):
    """Draw one reward on ``axes`` (one axes for a grid, one per speed for the highway)."""
    grid = reward_grid(world, reward)
    if not _is_highway(world):
        im = _heatmap(axes[0], grid, cmap, norm)
        _draw_grid_layout(axes[0], world)
        if label is not None:
            axes[0].set_title(label)
        return im
    speeds = world.shape[2]
    if len(axes) != speeds:
        raise ValueError(f"ax must be a sequence of {speeds} axes (one per speed) for the highway")
    for v, ax in enumerate(axes):
        im = _heatmap(ax, grid[:, :, v], cmap, norm)
        _draw_cars(ax, world)
        title = f"speed {v + 1}"
        ax.set_title(title if label is None or v else f"{label}: {title}", fontsize="small")
    return im


def _highway_figure(world: Any, labels: Sequence[str | None], colorbar: bool):
    """A figure with one sub-figure per reward, each with one panel per speed."""
    length, lanes, speeds = world.shape
    height = max(3.0, min(8.0, 0.18 * length + 1.0))
    group = speeds * max(0.6, 0.25 * lanes) + 0.3
    fig = Figure(figsize=(len(labels) * group + (0.9 if colorbar else 0.1), height))
    ratios = [group] * len(labels) + ([0.9] if colorbar else [])
    subs = fig.subfigures(1, len(ratios), width_ratios=ratios, squeeze=False)[0]
    groups = []
    for sub, label in zip(subs, labels, strict=False):
        axes = list(sub.subplots(1, speeds, squeeze=False)[0])
        sub.subplots_adjust(left=0.06, right=0.94, bottom=0.02, top=0.9, wspace=0.25)
        if label is not None:
            sub.suptitle(label)
        groups.append(axes)
    cax = None
    if colorbar:
        cax = subs[-1].add_axes((0.15, 0.1, 0.25, 0.75))
    return fig, groups, cax


# -- public plots --------------------------------------------------------------
def plot_reward(
    world: Any,
    reward: Any = None,
    ax: Axes | Sequence[Axes] | None = None,
    *,
    title: str | None = None,
    cmap: str = "gray",
    vmin: float | None = None,
    vmax: float | None = None,
    colorbar: bool = True,
) -> Axes | Figure:
    """Draw a reward on a world's map.

    Args:
        world: the world (``shape``, ``name``, ``layout``, ``params``).
        reward: (S,) or (S, A) array (averaged over actions); by default
            ``world.reward``.
        ax: the axes to draw on (a grid world), or a sequence of ``speeds``
            axes (the highway); a new figure by default.
        title: the panel's title; by default the world's name.
        cmap: the colour map (grey-scale by default, as the toolkit's).
        vmin, vmax: the colour scale; by default the reward's range.
        colorbar: whether to add a colour bar.

    Returns:
        The :class:`~matplotlib.axes.Axes` for a grid world; the
        :class:`~matplotlib.figure.Figure` (one panel per speed) for the highway.
    """
    reward = world.reward if reward is None else reward
    norm = Normalize(*_limits([_state_reward(world, reward)], vmin, vmax))
    label = getattr(world, "name", None) if title is None else title
    if _is_highway(world):
        if ax is None:
            fig, groups, cax = _highway_figure(world, [label], colorbar)
            im = _draw_panels(groups[0], world, reward, cmap, norm, None)
            if colorbar:
                fig.colorbar(im, cax=cax)
            return fig
        axes = list(np.ravel(ax)) if isinstance(ax, Sequence | np.ndarray) else [ax]
        im = _draw_panels(axes, world, reward, cmap, norm, label)
        fig = axes[0].figure
        if colorbar:
            fig.colorbar(im, ax=axes, shrink=0.8)
        return fig
    if ax is None:
        side = _panel_inches(world)
        fig = Figure(figsize=(side + (0.9 if colorbar else 0.2), side + 0.3), layout="constrained")
        ax = fig.add_subplot()
    im = _draw_panels([ax], world, reward, cmap, norm, label)
    if colorbar:
        ax.figure.colorbar(im, ax=ax, shrink=0.85)
    return ax


def plot_rewards(
    world: Any,
    rewards: Mapping[str, Any],
    *,
    ncols: int | None = None,
    cmap: str = "gray",
    vmin: float | None = None,
    vmax: float | None = None,
    colorbar: bool = True,
) -> Figure:
    """Draw several rewards side by side on one shared colour scale.

    Args:
        world: the world.
        rewards: ``{label: (S,) or (S, A) reward}``, e.g. ``{"truth": r,
            "DGP-IRL": r1, "GPIRL": r2}``, drawn in order.
        ncols: panels per row for the grid worlds (default: all in one row);
            the highway draws each reward as a group of per-speed panels in one row.
        cmap: the colour map.
        vmin, vmax: the shared colour scale; by default the range of all rewards.
        colorbar: whether to add one colour bar for the figure.

    Returns:
        The :class:`~matplotlib.figure.Figure`.
    """
    if not isinstance(rewards, Mapping) or len(rewards) == 0:
        raise ValueError("rewards must be a non-empty mapping {label: reward}")
    values = {k: _state_reward(world, r) for k, r in rewards.items()}
    norm = Normalize(*_limits(list(values.values()), vmin, vmax))
    if _is_highway(world):
        fig, groups, cax = _highway_figure(world, list(values), colorbar)
        for axes, r in zip(groups, values.values(), strict=True):
            im = _draw_panels(axes, world, r, cmap, norm, None)
        if colorbar:
            fig.colorbar(im, cax=cax)
        return fig
    count = len(values)
    ncols = count if ncols is None else max(1, min(int(ncols), count))
    nrows = -(-count // ncols)
    side = _panel_inches(world)
    fig = Figure(
        figsize=(ncols * side + (0.9 if colorbar else 0.2), nrows * side + 0.3),
        layout="constrained",
    )
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, (label, r) in zip(axes, values.items(), strict=False):
        im = _draw_panels([ax], world, r, cmap, norm, label)
    for ax in axes[count:]:
        ax.set_visible(False)
    if colorbar:
        fig.colorbar(im, ax=list(axes[:count]), shrink=0.85)
    return fig
