"""Experiment figures: EVD curves, the speeding box plot, the latent-space scatter.

- :func:`plot_evd_curves`: EVD against the number of demonstrations, one line
  per method from ``{label: (demos, mean, std)}`` with three (K,) arrays each,
  and ±1 std bands (paper Figures 3, 6 and 7a).
- :func:`plot_speeding`: one box per method of the (R,) per-restart
  probabilities of speeding near police (paper Figure 7b).
- :func:`plot_latent`: (S, 2) input coordinates next to (S, 2) latent
  coordinates, coloured by the (S,) true reward (paper Figure 5).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ._base import _colour, _limits

__all__ = ["plot_evd_curves", "plot_latent", "plot_speeding"]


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
        input_labels: the input panel's x and y axis labels.
        latent_labels: the latent panel's x and y axis labels.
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
