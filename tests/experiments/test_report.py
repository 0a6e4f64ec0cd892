"""Figures and tables from the checked-in toy results file.

``tests/data/results_small.jsonl`` was made once by the protocol itself at toy
size (object and binary world 5x5, highway of length 8 with 4 + 3 cars; every
method with 20 SVI steps or 10 baseline iterations; 2 and 4 demonstrations of
4 steps; seeds 0 and 1; 2 transfer worlds):

    sweep(path, world, ["maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch"],
          [2, 4], 2, size=5 (highway 8), transfer=2, length=4, ...)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dgpirl_ppl import plotting
from dgpirl_ppl.experiments import aggregate, load_results, markdown_table, report
from dgpirl_ppl.experiments.report import audit_line, display_scaled

RESULTS = Path(__file__).resolve().parents[1] / "data" / "results_small.jsonl"
METHODS = ["maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch"]


def test_results_file_is_complete():
    rows = load_results(RESULTS)
    assert len(rows) == 3 * len(METHODS) * 2 * 2
    table = aggregate(rows)
    assert len(table) == 3 * len(METHODS) * 2
    assert all(t["runs"] == 2 for t in table)
    highway = [t for t in table if t["world"] == "highway"]
    assert all(0 <= t["speeding_prob_mean"] <= 1 for t in highway)


@pytest.mark.filterwarnings("ignore:highway. placed only")
def test_report_writes_every_figure_and_table(tmp_path):
    written = report(RESULTS, tmp_path, speeding_demos=4)
    expected = {
        "evd_objectworld5.png", "rewards_objectworld5.png",
        "evd_binaryworld5.png", "rewards_binaryworld5.png",
        "evd_highway8.png", "rewards_highway8.png", "speeding_highway8.png",
        "results.md", "summary.csv",
    }  # fmt: skip
    assert set(written) == expected
    for name in expected:
        path = tmp_path / name
        assert path.exists() and path.stat().st_size > 0, name
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (tmp_path / "results.md").read_text()
    for heading in ("object world 5", "binary world 5", "highway 8", "DGP-IRL", "LEARCH"):
        assert heading in text
    assert "±" in text and "Probability of speeding" in text
    csv = (tmp_path / "summary.csv").read_text().splitlines()
    assert csv[0].startswith("world,size,method,demos,runs,evd_train_mean")
    assert len(csv) == 1 + 3 * len(METHODS) * 2


def test_report_picks_the_requested_reward_map(tmp_path):
    rows = [r for r in load_results(RESULTS) if r["world"] == "objectworld"]
    written = report(rows, tmp_path, seed=1, demos=2)
    assert "rewards_objectworld5.png" in written
    with pytest.raises(ValueError, match="seed"):
        report(rows, tmp_path, seed=7)
    with pytest.raises(ValueError, match="no finished rows"):
        report([], tmp_path)


def test_markdown_table_cells():
    rows = load_results(RESULTS)
    text = markdown_table([r for r in rows if r["world"] == "binaryworld"])
    lines = [line for line in text.splitlines() if line.startswith("| 2 |")]
    assert len(lines) == 2  # the EVD table and the seconds table
    assert lines[0].count("±") == 2 * len(METHODS)  # training and transfer per method


def test_display_scaled_maps_onto_the_truth_range():
    truth = np.array([-10.0, 0.0, 5.0])
    out = display_scaled(np.array([1.0, 2.0, 3.0]), truth)
    np.testing.assert_allclose(out, [-10.0, -2.5, 5.0], rtol=1e-12)
    np.testing.assert_allclose(display_scaled(np.ones(3), truth), [-2.5] * 3, rtol=1e-12)


def test_plot_helpers_reject_bad_input():
    with pytest.raises(ValueError, match="curves"):
        plotting.plot_evd_curves({})
    with pytest.raises(ValueError, match="demos and mean"):
        plotting.plot_evd_curves({"a": ([1, 2], [1.0], None)})
    with pytest.raises(ValueError, match="values"):
        plotting.plot_speeding({"a": []})
    with pytest.raises(ValueError, match="latent"):
        plotting.plot_latent(np.zeros((3, 2)), np.zeros((4, 2)), np.zeros(3))
    ax = plotting.plot_evd_curves({"a": ([4, 16, 64], [3.0, 2.0, 1.0], [0.5, 0.4, 0.1])})
    assert [t.get_text() for t in ax.get_xticklabels()] == ["4", "16", "64"]


def test_audit_line_counts_runs_with_rejected_steps_or_nonfinite_values():
    base = dict(world="objectworld", size=5, demos=4)
    rows = [
        dict(base, method="dgpirl", seed=0, rejected_steps=0, nonfinite=0),
        dict(base, method="dgpirl", seed=1, rejected_steps=3, nonfinite=0),
        dict(base, method="gpirl", seed=0, rejected_steps=7, nonfinite=2),
        dict(base, method="maxent", seed=0),  # written before the audit existed
    ]
    assert audit_line(rows) == (
        "NaN audit: 2 of 3 runs had rejected (non-finite) steps, 1 a non-finite reward or EVD "
        "(1 rows predate the audit); most rejected: gpirl N=4 seed=0 (7), dgpirl N=4 seed=1 (3)."
    )
    assert audit_line(rows[:1]).startswith("NaN audit: 0 of 1 runs")
    assert "NaN audit: 0 of 0 runs" in markdown_table(load_results(RESULTS))
