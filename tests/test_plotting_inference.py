"""Posterior pictures: mean/std maps, loss traces and calibration curves (PNG files of the right size)."""

from __future__ import annotations

import functools
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure

from dgpirl_ppl import plotting
from dgpirl_ppl.worlds import gridworld, highway, objectworld

DPI = 50

WORLDS = {
    "objectworld": functools.partial(objectworld, size=8, placement_prob=0.15, seed=1),
    "highway": functools.partial(highway, length=10, lanes=3, speeds=4, num_cars=(4, 2), seed=1),
    "gridworld": functools.partial(gridworld, 4),
}


def _save_and_check(fig: Figure, path: Path) -> None:
    fig.savefig(path, dpi=DPI)
    image = mpimg.imread(path)
    width, height = fig.get_size_inches() * DPI
    assert image.shape[:2] == (round(height), round(width))
    assert image[..., :3].std() > 0.05  # something was drawn


@pytest.mark.parametrize("name", list(WORLDS))
def test_reward_uncertainty_png(name, tmp_path):
    world = WORLDS[name]()
    rng = np.random.default_rng(0)
    S = world.mdp.num_states
    fig = plotting.plot_reward_uncertainty(
        world, world.reward + rng.normal(size=S), rng.gamma(2.0, size=S)
    )
    assert isinstance(fig, Figure)
    panels = [ax for ax in fig.get_axes() if ax.images]
    assert len(panels) == (2 * world.shape[2] if name == "highway" else 2)
    if name != "highway":
        assert [ax.get_title() for ax in panels] == ["posterior mean", "posterior std"]
        assert panels[1].images[0].norm.vmin == 0.0  # the std scale starts at zero
    _save_and_check(fig, tmp_path / f"{name}.png")


def test_reward_uncertainty_bad_std():
    world = gridworld(3)
    with pytest.raises(ValueError, match="std must be finite and non-negative"):
        plotting.plot_reward_uncertainty(world, np.zeros(9), -np.ones(9))
    with pytest.raises(ValueError, match="reward must have shape"):
        plotting.plot_reward_uncertainty(world, np.zeros(9), np.ones(4))


def test_loss_trace_png(tmp_path):
    steps = np.arange(1, 201)
    losses = np.stack([1e4 / steps + 5, 1e3 / steps + 2, 2e4 / steps + 9])
    losses[0, 50:60] = np.nan  # rejected steps leave a gap
    losses[2, 150:] = np.nan  # stopped early
    ax = plotting.plot_loss_trace(losses)
    assert ax.get_yscale() == "log"  # positive, spanning more than two decades
    labels = [line.get_label() for line in ax.get_lines()]
    assert "best (restart 1)" in labels and "other restarts" in labels
    _save_and_check(ax.figure, tmp_path / "trace.png")


def test_loss_trace_scales_and_fit_result_like():
    class Result:  # duck-typed FitResult
        losses = np.array([[3.0, 2.0, np.nan], [4.0, 3.5, 3.0]])
        steps_run = np.array([2, 3])
        best_restart = 0

    ax = plotting.plot_loss_trace(Result())
    assert ax.get_yscale() == "linear"
    best = [line for line in ax.get_lines() if line.get_label() == "best (restart 0)"][0]
    assert best.get_xdata().size == 2
    ax = plotting.plot_loss_trace(np.linspace(-1000, -1, 50))
    assert ax.get_yscale() == "symlog"
    with pytest.raises(ValueError, match="best must index one of the 2 restarts"):
        plotting.plot_loss_trace([[1.0, 2.0], [3.0]], best=5)
    with pytest.raises(ValueError, match="losses holds no finite value"):
        plotting.plot_loss_trace([np.nan, np.nan])


def test_calibration_png(tmp_path):
    nominal = np.linspace(0.1, 0.9, 9)
    observed = np.stack([nominal, nominal**1.5, np.sqrt(nominal)])
    ax = plotting.plot_calibration(nominal, observed, labels=["NUTS", "SVI", "Laplace"])
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels == ["calibrated", "NUTS", "SVI", "Laplace"]
    assert ax.get_xlim() == (0, 1) and ax.get_ylim() == (0, 1)
    _save_and_check(ax.figure, tmp_path / "calibration.png")
    with pytest.raises(ValueError, match="observed must have shape"):
        plotting.plot_calibration(nominal, observed[:, :3])
    with pytest.raises(ValueError, match=r"observed levels must lie in \[0, 1\]"):
        plotting.plot_calibration(nominal, observed + 1)
    with pytest.raises(ValueError, match="labels must name the 3 rows"):
        plotting.plot_calibration(nominal, observed, labels=["a"])
