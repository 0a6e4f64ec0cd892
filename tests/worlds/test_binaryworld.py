"""Binary world against the authors' exported worlds, plus its own rules."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from dgpirl_ppl.worlds import binaryworld

DATA = Path(__file__).resolve().parent.parent / "data"


@pytest.mark.parametrize("name", ["bw12_det07", "bw12_det10"])
def test_matches_toolkit_export(name):
    d = np.load(DATA / f"{name}.npz")
    n = int(d["n"])
    colors = d["map"].T.reshape(-1)  # map[x, y] -> state y*n + x
    world = binaryworld(
        size=n, determinism=float(d["determinism"]), discount=float(d["discount"]), colors=colors
    )
    # Exact rebuild: tolerance 1e-12 (the values agree bit for bit here).
    assert_allclose(world.features, d["features"], rtol=0, atol=1e-12)
    assert_allclose(np.repeat(world.reward[:, None], 5, 1), d["r_true"], rtol=0, atol=1e-12)
    assert_array_equal(np.asarray(world.mdp.successors), d["sa_s_0based"])
    assert_allclose(np.asarray(world.mdp.probs), d["sa_p"], rtol=0, atol=1e-12)
    assert world.shape == (n, n) and world.features.shape == (n * n, 9)


def test_neighbourhood_columns_and_border():
    n = 4
    colors = np.zeros(n * n, int)
    colors[1 * n + 2] = 1  # (x, y) = (2, 1)
    world = binaryworld(size=n, colors=colors)
    # Column j is the cell at offset (dx, dy) = (j // 3 - 1, j % 3 - 1).
    for j in range(9):
        dx, dy = j // 3 - 1, j % 3 - 1
        x, y = 2 - dx, 1 - dy  # the state that sees (2, 1) at this offset
        assert world.features[y * n + x, j] == 1.0
        assert world.features[:, j].sum() == 1.0
    # Outside the grid counts as red (0): an all-blue corner sees 4 blue cells.
    full = binaryworld(size=n, colors=np.ones(n * n, int))
    assert full.features[0].sum() == 4 and full.features[n + 1].sum() == 9
    assert full.features[1].sum() == 6
    assert full.reward[0] == 5.0 and full.reward[n + 1] == 0.0


def test_reward_counts_blue_cells():
    world = binaryworld(size=10, seed=4)
    blue = world.features.sum(1)
    assert_array_equal(world.reward, np.select([blue == 4, blue == 5], [5.0, -5.0], 0.0))
    assert set(np.unique(world.reward)) == {-5.0, 0.0, 5.0}


def test_same_seed_same_world_bit_for_bit():
    a, b = binaryworld(size=9, seed=5), binaryworld(size=9, seed=5)
    assert_array_equal(a.layout["colors"], b.layout["colors"])
    assert a.features.tobytes() == b.features.tobytes()
    assert a.reward.tobytes() == b.reward.tobytes()
    c = binaryworld(size=9, seed=6)
    assert not np.array_equal(a.layout["colors"], c.layout["colors"])


def test_p_blue():
    assert_array_equal(binaryworld(size=5, p_blue=0.0).layout["colors"], 0)
    assert_array_equal(binaryworld(size=5, p_blue=1.0).layout["colors"], 1)
    frac = binaryworld(size=30, p_blue=0.3, seed=1).layout["colors"].mean()
    assert abs(frac - 0.3) < 6 * math.sqrt(0.3 * 0.7 / 900)  # binomial, 6 sigma


def test_bool_colors_accepted():
    colors = np.arange(16) % 3 == 0
    assert_array_equal(binaryworld(size=4, colors=colors).layout["colors"], colors.astype(int))


def test_demonstration_shapes():
    world = binaryworld(size=5, seed=2)
    demos = world.sample_demonstrations(jax.random.PRNGKey(1), num=6, length=4)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    assert states.shape == actions.shape == (6, 4)
    assert 0 <= states.min() and states.max() < 25 and 0 <= actions.min() and actions.max() < 5


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(size=1), "size"),
        (dict(size=-3), "size"),
        (dict(p_blue=1.5), "p_blue"),
        (dict(p_blue=-0.5), "p_blue"),
        (dict(p_blue=float("nan")), "p_blue"),
        (dict(determinism=2.0), "determinism"),
        (dict(discount=-0.1), "discount"),
        (dict(colors=np.zeros(15, int)), "colors.*shape"),
        (dict(colors=np.zeros((4, 4), int)), "colors.*shape"),
        (dict(colors=np.full(16, 2)), "colors.*unknown"),
        (dict(colors=np.full(16, 0.5)), "colors.*integer"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        binaryworld(**{"size": 4, **kwargs})
