"""Reward pictures: files of the right size, shared colour scales, pure numpy/matplotlib."""

from __future__ import annotations

import ast
import functools
import types
from pathlib import Path

import jax.numpy as jnp
import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure

from dgpirl_ppl import plotting
from dgpirl_ppl.worlds import binaryworld, gridworld, highway, objectworld

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
DPI = 50

WORLDS = {
    "objectworld": functools.partial(objectworld, size=8, placement_prob=0.15, seed=1),
    "binaryworld": functools.partial(binaryworld, size=6, seed=1),
    "highway": functools.partial(highway, length=10, lanes=3, speeds=4, num_cars=(4, 2), seed=1),
    "gridworld": functools.partial(gridworld, 4),
}


def _figure(obj) -> Figure:
    return obj if isinstance(obj, Figure) else obj.figure


def _save_and_check(fig: Figure, path: Path) -> np.ndarray:
    fig.savefig(path, dpi=DPI)
    assert path.exists() and path.stat().st_size > 0
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    image = mpimg.imread(path)
    width, height = fig.get_size_inches() * DPI
    assert image.shape[:2] == (round(height), round(width))
    assert image.shape[2] in (3, 4)
    assert image[..., :3].std() > 0.05  # something was drawn
    return image


@pytest.mark.parametrize("name", list(WORLDS))
def test_plot_reward_png(name, tmp_path):
    world = WORLDS[name]()
    out = plotting.plot_reward(world)
    if name == "highway":
        assert isinstance(out, Figure)
        panels = [ax for ax in out.get_axes() if ax.images]
        assert len(panels) == world.shape[2]  # one panel per speed
    else:
        assert out.images and out.images[0].get_array().shape == world.shape
    _save_and_check(_figure(out), tmp_path / f"{name}.png")


@pytest.mark.parametrize("name", list(WORLDS))
def test_plot_rewards_shared_scale_png(name, tmp_path):
    world = WORLDS[name]()
    rng = np.random.default_rng(0)
    rewards = {
        "truth": world.reward,
        "DGP-IRL": jnp.asarray(world.reward + rng.normal(size=world.reward.shape)),
        "flat": np.zeros((world.num_states, 5)),  # (S, A) is averaged over actions
    }
    fig = plotting.plot_rewards(world, rewards)
    assert isinstance(fig, Figure)
    images = [im for ax in fig.get_axes() for im in ax.images]
    per_reward = world.shape[2] if name == "highway" else 1
    assert len(images) == 3 * per_reward
    lo = min(float(np.min(r)) for r in rewards.values())
    hi = max(float(np.max(r)) for r in rewards.values())
    for im in images:
        assert im.norm.vmin == pytest.approx(lo) and im.norm.vmax == pytest.approx(hi)
    _save_and_check(fig, tmp_path / f"{name}_all.png")


def test_objects_and_cells_are_drawn():
    world = WORLDS["objectworld"]()
    ax = plotting.plot_reward(world)
    objects = int((world.layout["primary"] > 0).sum())
    assert objects > 0
    # Two concentric dots per object: outer primary colour, inner secondary colour.
    assert sum(len(c.get_paths()) for c in ax.collections) == 2 * objects
    ax = plotting.plot_reward(WORLDS["binaryworld"]())
    assert sum(len(c.get_paths()) for c in ax.collections) == 36  # one dot per cell


def test_plot_on_given_axes_and_grid_layout(tmp_path):
    world = WORLDS["gridworld"]()
    fig = Figure(figsize=(4, 3))
    ax = fig.add_subplot()
    assert plotting.plot_reward(world, ax=ax, title="mine", colorbar=False) is ax
    assert ax.get_title() == "mine"
    fig = plotting.plot_rewards(world, {str(i): world.reward * i for i in range(3)}, ncols=2)
    assert sum(ax.get_visible() for ax in fig.get_axes() if ax.images) == 3
    _save_and_check(fig, tmp_path / "grid.png")
    hw = WORLDS["highway"]()
    fig = Figure(figsize=(6, 4))
    axes = fig.subplots(1, 4)
    assert plotting.plot_reward(hw, ax=axes) is fig
    with pytest.raises(ValueError, match="ax"):
        plotting.plot_reward(hw, ax=axes[:2])


def test_a_grid_of_your_own_drawn_with_row_0_at_the_top():
    # Any object with a shape will do; origin="upper" draws row 0 at the top (gymnasium's maps).
    own = types.SimpleNamespace(shape=(3, 4), origin="upper")
    reward = np.arange(12.0)
    ax = plotting.plot_reward(own, reward, title="mine")
    bottom, top = ax.get_ylim()
    assert bottom > top  # y grows downward: row 0 at the top
    assert ax.images[0].get_array()[0, 3] == 3.0  # [row, col], s = row * cols + col
    lower = plotting.plot_reward(types.SimpleNamespace(shape=(3, 4)), reward)
    assert lower.get_ylim()[0] < lower.get_ylim()[1]  # the default: row 0 at the bottom
    fig = plotting.plot_rewards(own, {"a": reward, "b": -reward})
    assert all(ax.get_ylim()[0] > ax.get_ylim()[1] for ax in fig.get_axes() if ax.images)
    with pytest.raises(ValueError, match=r"world.origin must be one of \('lower', 'upper'\)"):
        plotting.plot_reward(types.SimpleNamespace(shape=(3, 4), origin="top"), reward)


def test_a_state_action_reward_drawn_by_its_mean_best_or_one_action():
    own = types.SimpleNamespace(shape=(2, 3))
    reward = np.arange(24.0).reshape(6, 4) * np.array([1.0, -1.0, 3.0, 0.0])  # (S, A)
    drawn = {
        "mean": reward.mean(1),
        "max": reward.max(1),
        1: reward[:, 1],
    }
    for actions, want in drawn.items():
        ax = plotting.plot_reward(own, reward, actions=actions)
        np.testing.assert_array_equal(np.asarray(ax.images[0].get_array()).ravel(), want)
    fig = plotting.plot_rewards(own, {"a": reward, "b": reward[:, 2]}, actions="max")
    images = [ax.images[0] for ax in fig.get_axes() if ax.images]
    np.testing.assert_array_equal(np.asarray(images[0].get_array()).ravel(), reward.max(1))
    for bad, match in (("min", "actions must be one of"), (4, "no action 4"), (True, "actions")):
        with pytest.raises(ValueError, match=match):
            plotting.plot_reward(own, reward, actions=bad)


def test_reward_grid_layout():
    world = gridworld(3, reward=np.arange(9.0))
    assert plotting.reward_grid(world, world.reward)[1, 2] == 5.0  # [y, x], s = y*n + x
    hw = WORLDS["highway"]()
    grid = plotting.reward_grid(hw, np.arange(hw.num_states, dtype=float))
    assert grid.shape == (10, 3, 4) and grid[2, 1, 3] == (2 * 3 + 1) * 4 + 3


def test_bad_rewards():
    world = gridworld(3)
    with pytest.raises(ValueError, match="reward"):
        plotting.plot_reward(world, np.zeros(8))
    with pytest.raises(ValueError, match="rewards"):
        plotting.plot_rewards(world, {})


def test_module_imports_numpy_and_matplotlib_only():
    # Every module of the package; its own modules (relative imports) are allowed.
    sources = sorted(Path(plotting.__file__).parent.glob("*.py"))
    assert len(sources) > 1
    roots = set()
    for path in sources:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                roots |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                roots.add((node.module or "").split(".")[0])
    assert roots <= {"__future__", "collections", "typing", "numpy", "matplotlib"}
