"""MWAL reproduces the original toolkit's learned rewards on the original code's own runs.

``bench/data/runs/*_mwal_*.npz`` (``bench/data/README.md``) hold the toolkit's
MWAL fits (Levine's IRL toolkit, ``mwalrun``, under GNU Octave) with their
worlds, demonstrations and the reward each learned (``r_learned``, and on two
transfer worlds ``transfer*_r_learned``, ``mwaltransfer``'s ``F w``): binary
world 16x16 and 32x32 (0/1 features) and object world 32x32 (continuous
distances, up to 13.4), 4, 16 and 64 demonstrations. Ours must learn the same
reward, not one as good.

Tolerance: ``1e-8 * max|r_learned|``, absolute. Measured: at most 8e-11 of
``max|r_learned|`` (1.3e-10 absolute on object world, 3e-12 on binary world),
the learner's occupancy being an iterative solve to ~1e-12 relative whose
error the 50 multiplicative updates carry into the weights: 1e-8 leaves a
factor 100 for other machines. Returning any other round of the same game
misses by 1.1e-2 to 9.1e-2 of ``max|r_learned|`` (the nearest, per run), and
the two former differences from the toolkit by far more (checked below):
min-max scaling object world's distances 0.83-0.98, planning binary world to
convergence instead of the toolkit's 1e-4 value-iteration tolerance 0.42-4.1.

LEARCH and MaxEnt are tested in ``test_original_rewards.py``: LEARCH's reward
to 5e-4 of the largest cost, MaxEnt's EVDs by the no-worse rule (its reward
is a MAP under a prior, the toolkit's an unregularised maximum likelihood).
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import dgpirl_ppl as dp
from dgpirl_ppl.baselines import mwal
from dgpirl_ppl.baselines.mwal import unit_scaling
from dgpirl_ppl.experiments import run_method
from dgpirl_ppl.worlds.grid import grid_transitions

RUNS = Path(__file__).resolve().parents[2] / "bench" / "data" / "runs"
MWAL_RUNS = sorted(RUNS.glob("*_mwal_*.npz"))
#: max|ours - original| <= RTOL * max|original| (see the module notes).
RTOL = 1e-8


def load(path: Path):
    d = dict(np.load(path))
    succ, probs = grid_transitions(int(d["n"]), float(d["determinism"]))
    mdp = dp.TabularMDP(succ, probs, float(d["discount"]))
    demos = dp.Demonstrations.from_array(np.asarray(d["demos_0based"], np.int64))
    return d, mdp, demos


def assert_same_reward(ours, original):
    original = np.asarray(original)
    assert_allclose(ours, original, rtol=0, atol=RTOL * np.abs(original).max())


def test_the_runs_are_there():
    worlds = {p.name.split("_")[0] for p in MWAL_RUNS}
    assert worlds == {"binaryworld16", "binaryworld32", "objectworld32"}
    assert len(MWAL_RUNS) == 9


@pytest.mark.parametrize("path", MWAL_RUNS, ids=lambda p: p.stem)
def test_mwal_learns_the_originals_reward(path):
    d, mdp, demos = load(path)
    assert str(d["method"]) == "mwal"
    rm = run_method("mwal", d["features"], mdp, demos, seed=0)
    assert_same_reward(rm.reward, d["r_learned"])
    for k in (1, 2):  # mwaltransfer: the same weights on a new world's features
        assert_same_reward(rm.predict(d[f"transfer{k}_features"], mdp), d[f"transfer{k}_r_learned"])
    info = rm.baseline.info
    # The toolkit's own rule picks the same round: skipping constant rounds changes nothing here.
    assert info["round"] == int(np.argmin(info["feature_gap"])) > 0
    assert info["scaling"] == "none" and info["tol"] == 1e-4
    # and so the original's EVD, with our evaluator (the original's own reward gives the same).
    evd = float(dp.expected_value_difference(mdp, d["r_true"], rm.reward))
    evd_original = float(dp.expected_value_difference(mdp, d["r_true"], d["r_learned"]))
    assert evd == pytest.approx(evd_original, abs=1e-9)
    assert evd == pytest.approx(float(d["evd_train_std"]), abs=1e-4)


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("objectworld32_mwal_s1_N16", {"scaling": "unit"}),  # min-max scaled distances
        ("binaryworld16_mwal_s1_N16", {"tol": 1e-10}),  # value iteration to convergence
    ],
)
def test_not_the_toolkit_learns_another_reward(name, options):
    """What used to differ from the toolkit: each alone moves the reward far past the tolerance."""
    d, mdp, demos = load(RUNS / f"{name}.npz")
    model = mwal(d["features"], mdp, demos, **options)
    gap = np.abs(model.reward - d["r_learned"]).max() / np.abs(d["r_learned"]).max()
    assert gap > 1e-3, gap


def test_unit_scaling_is_folded_into_the_weights():
    succ, probs = grid_transitions(6, 0.7)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    S = mdp.num_states
    y, x = np.divmod(np.arange(S), 6)
    blocks = np.eye(9)[(y // 2) * 3 + x // 2]
    feats = np.hstack([blocks, np.linspace(-3.0, 7.0, S)[:, None]])
    reward = 5.0 * blocks @ np.random.default_rng(0).normal(size=9)
    policy = dp.soft_value_iteration(mdp, reward).policy
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, policy, num=16, length=6)
    low, scale = unit_scaling(feats)
    assert_array_equal(low[:-1], 0.0)
    assert_array_equal(scale[:-1], 1.0)
    assert_allclose([low[-1], scale[-1]], [-3.0, 10.0])
    for scaling in ("unit", "none"):
        model = mwal(feats, mdp, demos, iterations=10, scaling=scaling)
        w = model.info["weights_path"][model.info["round"]]
        assert np.abs(w).sum() <= 1.0 + 1e-12  # a folded simplex point
        lo, sc = (low, scale) if scaling == "unit" else (0.0, 1.0)
        game = np.hstack([(feats - lo) / sc, np.ones((S, 1))])
        assert_allclose(model.reward, game @ w, atol=1e-12)
        assert_allclose(model.predict(feats), model.reward, atol=1e-12)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"scaling": "minmax"}, "scaling must be one of"),
        ({"tol": 0.0}, "tol must be a positive number"),
        ({"tol": float("nan")}, "tol must be a positive number"),
        ({"tol": "1e-4"}, "tol must be a positive number"),
    ],
)
def test_bad_options(options, match):
    d, mdp, demos = load(MWAL_RUNS[0])
    with pytest.raises(ValueError, match=match):
        mwal(d["features"], mdp, demos, **options)
