"""LEARCH and MaxEnt against the original toolkit's fits on the original code's own runs.

``bench/data/runs/*_learch_*.npz`` and ``*_maxent_*.npz`` (``bench/data/README.md``)
hold the toolkit's fits (Levine's IRL toolkit under GNU Octave) with their
worlds, demonstrations, the reward each learned (``r_learned``; on two
transfer worlds ``transfer*_r_learned``) and its EVDs. These tests keep the
deterministic baselines from drifting (MWAL's are in ``test_mwal_original.py``):

* **LEARCH learns the original's reward.** Tolerance ``5e-4 * max|r_learned|``,
  absolute. Measured: at most 1.9e-4 of ``max|r_learned|`` (binary world 16x16
  with 64 demonstrations; 6.5e-6 to 1.5e-4 on the others), from the
  iterative visitation solves whose errors its 150 steps carry into the cost;
  transfer rewards alike (at most 1.9e-4).
* **MaxEnt is no worse than the original** on every run, by the rule of
  ``bench/vs_original.py``: training and mean transfer EVD each at most
  ``max(1.1 * original, original + 0.5)``. Its reward is not the original's,
  by design: ``run_method("maxent")`` is the MAP reward under a ``Normal(0, 1)``
  prior on the weights after 300 Adam steps, the toolkit's the unregularised
  maximum-likelihood reward by L-BFGS (``maxentdiscounted`` with no Laplace
  prior), which with 4 demonstrations can lie far out along a direction the
  likelihood barely sees. Measured: rewards 1.3% to 92% of ``max|r_learned|``
  apart, training EVDs within 0.24 above the original's where ours is worse.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import run_method

from .test_mwal_original import load

RUNS = Path(__file__).resolve().parents[2] / "bench" / "data" / "runs"
LEARCH_RUNS = sorted(RUNS.glob("*_learch_*.npz"))
MAXENT_RUNS = sorted(RUNS.glob("*_maxent_*.npz"))
#: max|ours - original| <= LEARCH_RTOL * max|original| (see the module notes).
LEARCH_RTOL = 5e-4


def no_worse(ours: float, original: float) -> bool:
    """``bench/vs_original.py``'s rule: at most ``max(1.1 * original, original + 0.5)``."""
    return ours <= max(1.1 * original, original + 0.5)


def _transfer_evd(rm, d, mdp) -> float:
    return float(
        np.mean(
            [
                dp.expected_value_difference(
                    mdp, d[f"transfer{k}_r_true"], rm.predict(d[f"transfer{k}_features"], mdp)
                )
                for k in (1, 2)
            ]
        )
    )


def test_the_runs_are_there():
    for runs in (LEARCH_RUNS, MAXENT_RUNS):
        assert {p.name.split("_")[0] for p in runs} == {
            "binaryworld16",
            "binaryworld32",
            "objectworld32",
        }
        assert len(runs) == 9


@pytest.mark.parametrize("path", LEARCH_RUNS, ids=lambda p: p.stem)
def test_learch_learns_the_originals_reward(path):
    d, mdp, demos = load(path)
    assert str(d["method"]) == "learch"
    rm = run_method("learch", d["features"], mdp, demos, seed=0)
    original = np.asarray(d["r_learned"])
    assert_allclose(rm.reward, original, rtol=0, atol=LEARCH_RTOL * np.abs(original).max())
    for k in (1, 2):
        original = np.asarray(d[f"transfer{k}_r_learned"])
        assert_allclose(
            rm.predict(d[f"transfer{k}_features"], mdp),
            original,
            rtol=0,
            atol=LEARCH_RTOL * np.abs(original).max(),
        )


@pytest.mark.parametrize("path", MAXENT_RUNS, ids=lambda p: p.stem)
def test_maxent_is_no_worse_than_the_original(path):
    d, mdp, demos = load(path)
    assert str(d["method"]) == "maxent"
    rm = run_method("maxent", d["features"], mdp, demos, seed=0, warn=False)
    train = float(dp.expected_value_difference(mdp, d["r_true"], rm.reward))
    # The stored EVD is the original's reward scored by our evaluator.
    original = float(dp.expected_value_difference(mdp, d["r_true"], d["r_learned"]))
    assert original == pytest.approx(float(d["evd_train_std"]), abs=1e-4)
    assert no_worse(train, original), (train, original)
    transfer, original_transfer = _transfer_evd(rm, d, mdp), float(np.mean(d["evd_transfer_std"]))
    assert no_worse(transfer, original_transfer), (transfer, original_transfer)
