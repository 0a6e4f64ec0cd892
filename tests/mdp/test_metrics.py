"""Expected value difference against the toolkit's ``valuescore``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import dgpirl_ppl as dp

from . import reference as ref

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.parametrize("name", ["ow16_det07", "ow16_det10", "bw12_det07", "bw12_det10"])
def test_standard_valuescore(name):
    d = np.load(DATA / f"{name}.npz")
    mdp = dp.TabularMDP(d["sa_s_0based"], d["sa_p"], float(d["discount"]))
    for k in ("true", 1, 3):
        key = f"valuescore_standardmdp_true_vs_{'true' if k == 'true' else f'r{k}'}"
        learned = d["r_true"] if k == "true" else d[f"r{k}_r"]
        score = dp.value_score(mdp, d["r_true"], learned)
        assert_allclose(np.array(score), d[key], atol=1e-8)
        assert_allclose(
            dp.expected_value_difference(mdp, d["r_true"], learned), d[key][0], atol=1e-8
        )


@pytest.mark.parametrize("name", ["ow16_det07", "bw12_det07"])
def test_soft_valuescore_within_toolkit_threshold(name):
    """The toolkit's soft EVD ran at its 1e-4 thresholds: agree to ~1% of the values."""
    d = np.load(DATA / f"{name}.npz")
    mdp = dp.TabularMDP(d["sa_s_0based"], d["sa_p"], float(d["discount"]))
    for k in (1, 3):
        score = np.array(dp.value_score(mdp, d["r_true"], d[f"r{k}_r"], planner="soft"))
        theirs = d[f"valuescore_linearmdp_true_vs_r{k}"]
        assert_allclose(score, theirs, atol=0.01 * np.abs(theirs).max())


def test_evd_brute_force_and_properties():
    succ, probs = ref.random_mdp(21, 15, 4, 3)
    gamma = 0.9
    mdp = dp.TabularMDP(succ, probs, gamma)
    P = ref.dense(succ, probs)
    rng = np.random.default_rng(0)
    r_true, r_learned = rng.normal(size=15), rng.normal(size=15)
    _, _, a_opt = ref.hard_vi(P, r_true, gamma)
    _, _, a_hat = ref.hard_vi(P, r_learned, gamma)
    start = np.full(15, 1 / 15)
    val = lambda a: start @ ref.policy_value(P, np.eye(4)[a], r_true, gamma)  # noqa: E731
    assert_allclose(
        dp.expected_value_difference(mdp, r_true, r_learned), val(a_opt) - val(a_hat), atol=1e-10
    )
    assert dp.expected_value_difference(mdp, r_true, r_learned) >= 0
    assert_allclose(dp.expected_value_difference(mdp, r_true, 3 * r_true + 1), 0.0, atol=1e-10)
    # Soft planner: both policies soft.
    _, _, pi_opt = ref.soft_vi(P, r_true, gamma)
    _, _, pi_hat = ref.soft_vi(P, r_learned, gamma)
    v = lambda pi: start @ ref.policy_value(P, pi, r_true, gamma)  # noqa: E731
    assert_allclose(
        dp.expected_value_difference(mdp, r_true, r_learned, planner="soft"),
        v(pi_opt) - v(pi_hat),
        atol=1e-8,
    )
    with pytest.raises(ValueError, match="planner must be one of"):
        dp.expected_value_difference(mdp, r_true, r_learned, planner="greedy")
    with pytest.raises(ValueError, match="learned_reward must have shape"):
        dp.expected_value_difference(mdp, r_true, r_learned[:3])
    with pytest.raises(ValueError, match="true_reward contains non-finite"):
        dp.expected_value_difference(mdp, np.full(15, np.inf), r_learned)
