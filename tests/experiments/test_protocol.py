"""The evaluation protocol: every method end to end at toy size, resuming, tables."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from numpyro.infer.autoguide import AutoDelta

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import (
    aggregate,
    load_results,
    make_world,
    protocol,
    row_key,
    run_setting,
    sweep,
)

# Toy settings: a 5x5 object world, 3 demonstrations of 4 steps, a handful of
# optimiser steps. The numbers mean nothing; the plumbing is what is tested.
TOY = dict(size=5, transfer=1, length=4)
FAST = {m: {"steps": 5} for m in ("maxent", "gpirl", "dgpirl")}
FAST.update({m: {"iterations": 3} for m in ("mmp", "mwal", "learch")})
ROW_KEYS = {
    "world", "size", "method", "algorithm", "options", "world_options", "demos", "length",
    "seed", "transfer", "evd_train", "evd_transfer", "evd_transfer_mean", "evd_zero",
    "speeding_prob", "speeding_prob_expert", "speeding_prob_transfer", "seconds",
    "seconds_total", "settings", "reward", "x64", "finished", "rejected_steps", "nonfinite",
    "batched", "devices",
}  # fmt: skip


def test_every_method_end_to_end(tmp_path):
    path = tmp_path / "rows.jsonl"
    methods = ["maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch"]
    user = ("user-maxent", dp.models.maxent, {"guide": AutoDelta, "steps": 5})
    lines = []
    rows = sweep(path, "objectworld", methods + [user], [3], [0], method_options=FAST,
                 progress=lines.append, **TOY)  # fmt: skip
    assert [r["method"] for r in rows] == methods + ["user-maxent"]
    assert len(lines) == len(rows) and all("EVD" in line for line in lines)
    assert load_results(path) == rows  # everything streamed to the file, in order
    for row in rows:
        assert ROW_KEYS <= set(row), ROW_KEYS - set(row)
        assert math.isfinite(row["evd_train"]) and row["evd_train"] > -1e-3
        assert len(row["evd_transfer"]) == 1 and math.isfinite(row["evd_transfer"][0])
        assert len(row["reward"]) == 25 and np.all(np.isfinite(row["reward"]))
        assert row["seconds"] > 0 and row["speeding_prob"] is None
        assert row["rejected_steps"] == 0 and row["nonfinite"] == 0  # the NaN audit
        json.dumps(row)  # JSON-able as it stands
    assert rows[-1]["algorithm"] == "maxent" and rows[-1]["settings"]["guide"] == "AutoDelta"
    assert rows[2]["settings"]["guide"] == "PaperGuide"


@pytest.mark.filterwarnings("ignore:highway. placed only")
def test_highway_speeding_probability():
    row = run_setting("highway", 8, "mwal", 3, 0, transfer=1, length=4,
                      world_options={"num_cars": (4, 3)}, iterations=3)  # fmt: skip
    for key in ("speeding_prob", "speeding_prob_expert"):
        assert 0.0 <= row[key] <= 1.0
    assert len(row["speeding_prob_transfer"]) == 1
    assert len(row["reward"]) == 8 * 3 * 4
    assert row["world_options"] == {"num_cars": [4, 3]}


class _Counter:
    """Counts run_method calls; raises KeyboardInterrupt on call number ``stop``."""

    def __init__(self, stop=None):
        self.calls, self.stop, self.run = 0, stop, protocol.run_method

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.calls == self.stop:
            raise KeyboardInterrupt
        return self.run(*args, **kwargs)


def test_sweep_resumes_without_redoing_rows(tmp_path, monkeypatch):
    path = tmp_path / "rows.jsonl"
    grid = dict(world="objectworld", methods=["mwal", "learch"], demos=[2, 3], seeds=2)
    kwargs = dict(method_options=FAST, progress=False, **TOY)
    # 1. interrupted (Ctrl-C) during the 4th of 8 settings: 3 rows survive
    counter = _Counter(stop=4)
    monkeypatch.setattr(protocol, "run_method", counter)
    with pytest.raises(KeyboardInterrupt):
        sweep(path, **grid, **kwargs)
    assert len(load_results(path)) == 3
    # 2. a crash mid-write leaves half a line: it is skipped, and the first new
    #    row's append drops it
    text = path.read_text()
    path.write_text(text + text.splitlines()[0][:40])
    counter = _Counter()
    monkeypatch.setattr(protocol, "run_method", counter)
    with (
        pytest.warns(UserWarning, match="unreadable line"),
        pytest.warns(UserWarning, match="dropping a cut-off last line"),
    ):
        rows = sweep(path, **grid, **kwargs)
    assert counter.calls == 5 and len(rows) == 8
    stored = load_results(path)
    keys = [row_key(r) for r in stored]
    assert len(stored) == 8 and len(set(keys)) == 8
    assert {row_key(r) for r in rows} == set(keys)
    # 3. a finished sweep reruns nothing; new options are new rows
    counter = _Counter()
    monkeypatch.setattr(protocol, "run_method", counter)
    sweep(path, **grid, **kwargs)
    assert counter.calls == 0
    sweep(path, "objectworld", ["mwal"], [2], [0], method_options={"mwal": {"iterations": 4}},
          progress=False, **TOY)  # fmt: skip
    assert counter.calls == 1


def test_sweep_records_failures_and_retries_them(tmp_path, monkeypatch):
    path = tmp_path / "rows.jsonl"

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(protocol, "run_method", broken)
    rows = sweep(path, "objectworld", ["mwal"], [2], [0], progress=False, on_error="skip", **TOY)
    assert "boom" in rows[0].get("error", "")
    assert aggregate(load_results(path)) == []
    monkeypatch.undo()
    rows = sweep(path, "objectworld", ["mwal"], [2], [0], method_options=FAST, progress=False,
                 **TOY)  # fmt: skip
    assert "error" not in rows[0] and len(load_results(path)) == 2


def test_aggregate_mean_and_std():
    def row(method, demos, seed, evd, transfer):
        return dict(world="objectworld", size=5, method=method, demos=demos, seed=seed,
                    evd_train=evd, evd_transfer=transfer, seconds=1.0)  # fmt: skip

    rows = [row("a", 4, 0, 1.0, [2.0, 4.0]), row("a", 4, 1, 3.0, [4.0, 6.0]),
            row("a", 2, 0, 5.0, []), row("b", 4, 0, 7.0, [1.0]),
            dict(row("b", 4, 1, 0.0, []), error="boom")]  # fmt: skip
    table = aggregate(rows)
    assert [(t["method"], t["demos"]) for t in table] == [("a", 2), ("a", 4), ("b", 4)]
    a4 = table[1]
    assert a4["runs"] == 2
    np.testing.assert_allclose(a4["evd_train_mean"], 2.0, rtol=1e-12)
    np.testing.assert_allclose(a4["evd_train_std"], np.sqrt(2.0), rtol=1e-12)  # ddof=1
    np.testing.assert_allclose(a4["evd_transfer_mean"], 4.0, rtol=1e-12)
    assert table[0]["evd_train_std"] == 0.0 and table[0]["evd_transfer_mean"] is None
    assert table[2]["runs"] == 1 and table[2]["speeding_prob_mean"] is None


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="world must be one of"):
        make_world("lava", 5)
    with pytest.raises(ValueError, match="world_options"):
        make_world("binaryworld", 5, continuous=False)
    with pytest.raises(ValueError, match="num_demos"):
        run_setting("objectworld", 5, "mwal", 0, 0)
    with pytest.raises(ValueError, match="methods"):
        sweep("unused.jsonl", "objectworld", [("x", "mwal")], [2], 1)
