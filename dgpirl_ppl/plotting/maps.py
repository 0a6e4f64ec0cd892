"""Reward maps and posterior uncertainty maps on a world (paper Figures 2 and 4).

The reward is drawn as a grey-scale heat map (white high, black low, like the
toolkit's drawings); object world's objects as dots with the primary colour
outside and the secondary colour inside; binary world's cells as blue or red
dots; the highway as one panel per speed, road position upward and lanes
across, cars drawn like objects (class outside, category inside).

- :func:`reward_grid`: an (S,) or (S, A) reward laid out as ``(n, n)``
  (indexed ``[y, x]``) or ``(length, lanes, speeds)``.
- :func:`plot_reward`: one reward on a world's map.
- :func:`plot_rewards`: several rewards side by side on one colour scale.
- :func:`plot_reward_uncertainty`: a posterior's (S,) mean and standard
  deviation side by side, each on its own scale.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ._base import (
    _draw_cars,
    _draw_grid_layout,
    _heatmap,
    _is_highway,
    _limits,
    _origin,
    _panel_inches,
    _state_reward,
)

__all__ = ["plot_reward", "plot_reward_uncertainty", "plot_rewards", "reward_grid"]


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


def _draw_panels(
    axes: Sequence[Axes], world: Any, reward: Any, cmap: str, norm: Normalize, label: str | None
):
    """Draw one reward on ``axes`` (one axes for a grid, one per speed for the highway)."""
    grid = reward_grid(world, reward)
    if not _is_highway(world):
        im = _heatmap(axes[0], grid, cmap, norm)
        _draw_grid_layout(axes[0], world)
        if _origin(world) == "upper":
            axes[0].invert_yaxis()  # row 0 at the top, the layout's dots with it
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
    actions: str | int = "mean",
) -> Axes | Figure:
    """Draw a reward on a world's map.

    Args:
        world: the world (``shape``, ``name``, ``layout``, ``params``,
            ``origin``). Any object with a ``shape`` (rows, columns) will do
            for a grid of your own, e.g. ``types.SimpleNamespace(shape=(8, 8),
            origin="upper")`` for a gymnasium map. ``origin`` (default
            ``"lower"``, the toolkit's drawings): ``"upper"`` draws row 0 at
            the top, as gymnasium renders its maps.
        reward: (S,) or (S, A) array; by default ``world.reward``.
        ax: the axes to draw on (a grid world), or a sequence of ``speeds``
            axes (the highway); a new figure by default.
        title: the panel's title; by default the world's name.
        cmap: the colour map (grey-scale by default, as the toolkit's).
        vmin: the colour scale's lower end; by default the reward's minimum.
        vmax: the colour scale's upper end; by default the reward's maximum.
        colorbar: whether to add a colour bar.
        actions: how an (S, A) reward is drawn on the states: ``"mean"``
            over actions (the default), ``"max"`` (the best action's, e.g.
            where one action of a state risks a cliff and another does not),
            or an action's index.

    Returns:
        The :class:`~matplotlib.axes.Axes` for a grid world; the
        :class:`~matplotlib.figure.Figure` (one panel per speed) for the highway.
    """
    reward = _state_reward(world, world.reward if reward is None else reward, actions)
    norm = Normalize(*_limits([reward], vmin, vmax))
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
    actions: str | int = "mean",
) -> Figure:
    """Draw several rewards side by side on one shared colour scale.

    Args:
        world: the world, as for :func:`plot_reward` (its ``origin`` too).
        rewards: ``{label: (S,) or (S, A) reward}``, e.g. ``{"truth": r,
            "DGP-IRL": r1, "GPIRL": r2}``, drawn in order.
        ncols: panels per row for the grid worlds (default: all in one row);
            the highway draws each reward as a group of per-speed panels in one row.
        cmap: the colour map.
        vmin: the shared colour scale's lower end; by default the least value
            of all rewards.
        vmax: the shared colour scale's upper end; by default the greatest
            value of all rewards.
        colorbar: whether to add one colour bar for the figure.
        actions: how an (S, A) reward is drawn, as for :func:`plot_reward`.

    Returns:
        The :class:`~matplotlib.figure.Figure`.
    """
    if not isinstance(rewards, Mapping) or len(rewards) == 0:
        raise ValueError("rewards must be a non-empty mapping {label: reward}")
    values = {k: _state_reward(world, r, actions) for k, r in rewards.items()}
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
