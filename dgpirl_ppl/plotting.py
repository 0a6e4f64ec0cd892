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

__all__ = [
    "PALETTE",
    "plot_calibration",
    "plot_loss_trace",
    "plot_reward",
    "plot_reward_uncertainty",
    "plot_rewards",
    "reward_grid",
]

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


# -- posterior uncertainty, fitting and calibration ----------------------------
def plot_reward_uncertainty(
    world: Any,
    mean: Any,
    std: Any,
    *,
    titles: tuple[str, str] = ("posterior mean", "posterior std"),
    cmap: str = "gray",
    std_cmap: str = "magma",
) -> Figure:
    """Draw a posterior reward's mean and standard deviation side by side.

    Each map has its own colour scale and colour bar (the standard deviation's
    scale starts at 0).

    Args:
        world: the world (``shape``, ``layout``, ...).
        mean: (S,) or (S, A) posterior mean reward (averaged over actions).
        std: (S,) or (S, A) posterior standard deviation, non-negative.
        titles: the two panels' titles.
        cmap: colour map of the mean (grey-scale, as :func:`plot_reward`).
        std_cmap: colour map of the standard deviation.

    Returns:
        The :class:`~matplotlib.figure.Figure`.
    """
    mean_s, std_s = _state_reward(world, mean), _state_reward(world, std)
    if np.any(std_s < 0) or not np.all(np.isfinite(std_s)):
        raise ValueError("std must be finite and non-negative")
    norms = (Normalize(*_limits([mean_s], None, None)), Normalize(*_limits([std_s], 0.0, None)))
    cmaps = (cmap, std_cmap)
    if _is_highway(world):
        fig, groups, _ = _highway_figure(world, list(titles), colorbar=False)
        for axes, r, c, n in zip(groups, (mean_s, std_s), cmaps, norms, strict=True):
            im = _draw_panels(axes, world, r, c, n, None)
            fig.colorbar(im, ax=axes, shrink=0.8)
        return fig
    side = _panel_inches(world)
    fig = Figure(figsize=(2 * side + 1.8, side + 0.3), layout="constrained")
    axes = fig.subplots(1, 2, squeeze=False)[0]
    for ax, r, c, n, title in zip(axes, (mean_s, std_s), cmaps, norms, titles, strict=True):
        im = _draw_panels([ax], world, r, c, n, title)
        fig.colorbar(im, ax=ax, shrink=0.85)
    return fig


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


# -- experiment figures: EVD curves, speeding box plot, latent scatter -----------
__all__ += ["plot_evd_curves", "plot_latent", "plot_speeding"]


def plot_evd_curves(
    curves: Mapping[str, Any],
    ax: Axes | None = None,
    *,
    title: str | None = None,
    ylabel: str = "expected value difference",
    logx: bool = True,
    colors: Mapping[str, str] | None = None,
) -> Axes:
    """Draw EVD against the number of demonstrations, with shaded ±1 std bands.

    The paper's Figures 3, 6 and 7a: one line per method, the band its
    standard deviation across restarts.

    Args:
        curves: ``{label: (demos, mean, std)}``, three (K,) arrays each
            (``std`` may be ``None``: no band).
        ax: the axes; a new figure by default.
        title: the panel's title.
        ylabel: the y-axis label.
        logx: a base-2 logarithmic x-axis (ticks at the demonstration counts).
        colors: ``{label: colour}``; by default the palette in order.

    Returns:
        The :class:`~matplotlib.axes.Axes`.
    """
    if not isinstance(curves, Mapping) or len(curves) == 0:
        raise ValueError("curves must be a non-empty mapping {label: (demos, mean, std)}")
    if ax is None:
        fig = Figure(figsize=(5.0, 3.6), layout="constrained")
        ax = fig.add_subplot()
    ticks: set[float] = set()
    for i, (label, curve) in enumerate(curves.items()):
        if len(curve) != 3:
            raise ValueError(f"curves[{label!r}] must be (demos, mean, std)")
        x = np.asarray(curve[0], dtype=float)
        mean = np.asarray(curve[1], dtype=float)
        if x.ndim != 1 or mean.shape != x.shape:
            raise ValueError(f"curves[{label!r}]: demos and mean must be (K,) arrays of one length")
        order = np.argsort(x)
        x, mean = x[order], mean[order]
        colour = (colors or {}).get(label, _colour(i))
        ax.plot(x, mean, "o-", color=colour, lw=1.5, ms=4, label=label)
        if curve[2] is not None:
            std = np.asarray(curve[2], dtype=float)[order]
            if std.shape != x.shape:
                raise ValueError(f"curves[{label!r}]: std must match demos in shape")
            std = np.where(np.isfinite(std), std, 0.0)
            ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.2, lw=0)
        ticks.update(x.tolist())
    if logx and ticks and min(ticks) > 0:
        ax.set_xscale("log", base=2)
        ax.set_xticks(sorted(ticks))
        ax.set_xticklabels([f"{t:g}" for t in sorted(ticks)])
        ax.minorticks_off()
    ax.set_xlabel("number of demonstrations")
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.legend(fontsize="small", frameon=False)
    return ax


def plot_speeding(
    values: Mapping[str, Any],
    ax: Axes | None = None,
    *,
    expert: Any = None,
    title: str | None = None,
    ylabel: str = "probability of speeding",
) -> Axes:
    """Box plot of the probability of speeding near police, one box per method.

    The paper's Figure 7b.

    Args:
        values: ``{label: (R,) probabilities}``, one per restart.
        ax: the axes; a new figure by default.
        expert: (R,) the expert's probabilities, drawn as a first grey box.
        title: the panel's title.
        ylabel: the y-axis label.

    Returns:
        The :class:`~matplotlib.axes.Axes`.
    """
    if not isinstance(values, Mapping) or len(values) == 0:
        raise ValueError("values must be a non-empty mapping {label: probabilities}")
    data = {k: np.asarray(v, dtype=float).ravel() for k, v in values.items()}
    colours = [_colour(i) for i in range(len(data))]
    if expert is not None:
        data = {"expert": np.asarray(expert, dtype=float).ravel(), **data}
        colours = ["0.6", *colours]
    for k, v in data.items():
        if v.size == 0 or np.any(~np.isfinite(v)):
            raise ValueError(f"values[{k!r}] must be a non-empty array of finite numbers")
    if ax is None:
        fig = Figure(figsize=(max(3.5, 0.9 * len(data) + 1.5), 3.6), layout="constrained")
        ax = fig.add_subplot()
    box = ax.boxplot(list(data.values()), patch_artist=True, widths=0.6)
    ax.set_xticks(np.arange(1, len(data) + 1))
    ax.set_xticklabels(list(data))
    for patch, colour in zip(box["boxes"], colours, strict=True):
        patch.set_facecolor(colour)
        patch.set_alpha(0.5)
    for med in box["medians"]:
        med.set_color("black")
    ax.set_ylabel(ylabel)
    ax.set_ylim(bottom=0)
    if title is not None:
        ax.set_title(title)
    return ax


def plot_latent(
    inputs: Any,
    latent: Any,
    reward: Any,
    *,
    input_labels: Sequence[str] = ("x1", "x2"),
    latent_labels: Sequence[str] = ("d1", "d2"),
    titles: Sequence[str] = ("input space X", "latent space D"),
    cmap: str = "coolwarm",
) -> Figure:
    """States in two input dimensions next to two latent dimensions, coloured by reward.

    The paper's Figure 5: rewards entangled in the inputs X separate into
    clusters in DGP-IRL's latent layer D.

    Args:
        inputs: (S, 2) the states' coordinates in two input dimensions.
        latent: (S, 2) their coordinates in two latent dimensions.
        reward: (S,) the true reward (the colour).
        input_labels, latent_labels: the axes' labels.
        titles: the two panels' titles.
        cmap: the colour map.

    Returns:
        The :class:`~matplotlib.figure.Figure`.
    """
    inputs = np.asarray(inputs, dtype=float)
    latent = np.asarray(latent, dtype=float)
    reward = np.asarray(reward, dtype=float)
    S = reward.shape[0] if reward.ndim == 1 else -1
    for name, arr in (("inputs", inputs), ("latent", latent)):
        if arr.shape != (S, 2):
            raise ValueError(f"{name} must have shape (S, 2) with S = {S}; got {arr.shape}")
    norm = Normalize(*_limits([reward], None, None))
    fig = Figure(figsize=(8.6, 3.8), layout="constrained")
    axes = fig.subplots(1, 2)
    panels = ((inputs, input_labels), (latent, latent_labels))
    for ax, (xy, labels), title in zip(axes, panels, titles, strict=True):
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=reward, cmap=cmap, norm=norm, s=14,
                        edgecolors="none", alpha=0.85)  # fmt: skip
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_title(title)
    fig.colorbar(sc, ax=list(axes), shrink=0.85, label="true reward")
    return fig
