"""Results files: durable appends, tolerant reads, and the identity of a row."""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest

from dgpirl_ppl.experiments.results import (
    append_row,
    jsonable,
    load_results,
    recorded_options,
    row_key,
)

ROW = dict(world="objectworld", size=5, method="maxent", demos=4, seed=0, length=8, transfer=1)


def test_jsonable_converts_arrays_tuples_and_callables():
    value = {"layers": (6, 4), "x": np.float64(0.5), "a": jnp.arange(3), "guide": json.dumps}
    assert jsonable(value) == {"layers": [6, 4], "x": 0.5, "a": [0, 1, 2], "guide": "dumps"}
    assert json.loads(json.dumps(jsonable(value))) == jsonable(value)


def test_row_key_ignores_option_order_and_progress():
    a = dict(ROW, options=recorded_options({"steps": 5, "lr": 0.1, "progress": True}))
    b = dict(ROW, options=recorded_options({"lr": 0.1, "steps": 5}))
    assert row_key(a) == row_key(b)
    assert row_key(a) != row_key(dict(b, options={"lr": 0.1, "steps": 6}))
    assert row_key(a) != row_key(dict(b, seed=1))


def test_append_drops_a_cut_off_line(tmp_path):
    path = tmp_path / "rows.jsonl"
    append_row(path, dict(ROW, seed=0))
    with open(path, "a") as f:
        f.write('{"world": "objec')  # a crash mid-write
    with pytest.warns(UserWarning, match=r"rows.jsonl:2: skipping an unreadable line"):
        assert [r["seed"] for r in load_results(path)] == [0]
    with pytest.warns(UserWarning, match=r"rows.jsonl:2: dropping a cut-off last line"):
        append_row(path, dict(ROW, seed=1))
    assert path.read_text().count("\n") == 2  # the fragment is gone, the new row whole
    assert [r["seed"] for r in load_results(path)] == [0, 1]


def test_load_results_names_a_missing_file(tmp_path):
    with pytest.raises(ValueError, match="no results file"):
        load_results(tmp_path / "missing.jsonl")
