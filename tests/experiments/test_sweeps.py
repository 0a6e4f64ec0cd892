"""Batched sweeps: the rows of a one-at-a-time sweep, fitted together, sharded on request."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from dgpirl_ppl.experiments import load_results, row_key, sweep, sweeps

TOY = dict(size=5, transfer=1, length=4)
OPTIONS = {"maxent": {"steps": 8}, "dgpirl": {"steps": 5}, "mwal": {"iterations": 3}}
GRID = dict(world="objectworld", methods=["maxent", "dgpirl", "mwal"], demos=[2, 3], seeds=2)


@pytest.fixture(scope="module")
def one_at_a_time(tmp_path_factory):
    path = tmp_path_factory.mktemp("one") / "rows.jsonl"
    return sweep(path, **GRID, method_options=OPTIONS, progress=False, **TOY)


def test_a_batched_sweep_writes_the_one_at_a_time_rows(tmp_path, one_at_a_time, monkeypatch):
    calls = []
    batch = sweeps.run_method_batch

    def counted(method, problems, **kwargs):
        calls.append((method, len(problems)))
        return batch(method, problems, **kwargs)

    monkeypatch.setattr(sweeps, "run_method_batch", counted)
    lines = []
    rows = sweep(tmp_path / "rows.jsonl", **GRID, method_options=OPTIONS, progress=lines.append,
                 batch=True, **TOY)  # fmt: skip
    # maxent and dgpirl: one batch of both seeds per demonstration count; mwal alone
    assert sorted(calls) == [("dgpirl", 2)] * 2 + [("maxent", 2)] * 2
    assert [row_key(r) for r in rows] == [row_key(r) for r in one_at_a_time]  # sweep order
    assert load_results(tmp_path / "rows.jsonl") != rows  # written batch by batch ...
    assert sorted(map(row_key, load_results(tmp_path / "rows.jsonl"))) == sorted(map(row_key, rows))
    for a, b in zip(rows, one_at_a_time, strict=True):
        assert set(a) == set(b)
        assert (a["batched"], a["devices"]) == ((1, 1) if a["method"] == "mwal" else (2, 1))
        assert b["batched"] == b["devices"] == 1
        np.testing.assert_allclose(a["evd_train"], b["evd_train"], rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(a["evd_transfer"], b["evd_transfer"], rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(a["reward"], b["reward"], rtol=1e-6, atol=1e-8)
        assert a["nonfinite"] == 0 and a["rejected_steps"] == 0
    assert any("a batch of 2 on 1 device" in line for line in lines)


def test_a_batched_sweep_resumes_a_one_at_a_time_one(tmp_path, one_at_a_time, monkeypatch):
    path = tmp_path / "rows.jsonl"
    missing = {(3, 0), (3, 1), (2, 1)}  # maxent's (N, seed) rows lost
    lost = [r["method"] == "maxent" and (r["demos"], r["seed"]) in missing for r in one_at_a_time]
    keep = [r for r, gone in zip(one_at_a_time, lost, strict=True) if not gone]
    path.write_text("".join(json.dumps(r) + "\n" for r in keep))
    calls = []
    batch, alone = sweeps.run_method_batch, sweeps.protocol.run_method
    monkeypatch.setattr(
        sweeps,
        "run_method_batch",
        lambda m, p, **kw: calls.append((m, len(p))) or batch(m, p, **kw),
    )
    monkeypatch.setattr(
        sweeps.protocol,
        "run_method",
        lambda m, *a, **kw: calls.append((m, 1)) or alone(m, *a, **kw),
    )
    rows = sweep(path, **GRID, method_options=OPTIONS, progress=False, batch=True, **TOY)
    # N=3's two seeds fitted together, N=2's lost seed alone; nothing else refitted
    assert sorted(calls) == [("maxent", 1), ("maxent", 2)]
    assert len(load_results(path)) == len(one_at_a_time)
    assert [row_key(r) for r in rows] == [row_key(r) for r in one_at_a_time]
    assert [r["batched"] for r in rows if r["method"] == "maxent" and r["demos"] == 3] == [2, 2]


def test_devices_block_size_or_lanes_without_batch_is_refused(tmp_path):
    args = (tmp_path / "r.jsonl", "objectworld", ["maxent"], [2], 1)
    with pytest.raises(ValueError, match="devices= spreads batched fits"):
        sweep(*args, devices="all", **TOY)
    with pytest.raises(ValueError, match="block_size= sizes batched fits"):
        sweep(*args, block_size=2, **TOY)
    with pytest.raises(ValueError, match="lanes= runs batched fits"):
        sweep(*args, lanes=2, **TOY)
    with pytest.raises(ValueError, match="block_size must be a positive integer"):
        sweep(*args, batch=True, block_size=0, **TOY)
    with pytest.raises(ValueError, match="lanes must be a positive integer"):
        sweep(*args, batch=True, lanes=0, **TOY)
    assert not (tmp_path / "r.jsonl").exists()


@pytest.mark.parametrize("on_error", ["skip", "raise"])
def test_settings_shared_out_across_processes_report_a_failure_elsewhere(
    tmp_path, one_at_a_time, monkeypatch, on_error
):
    """Process 0 of two (simulated): MWAL's settings, which are not batched,
    alternate between the processes; what process 1 sends is process 1's (here
    a failure), and a failure elsewhere is an error row, or raises after the
    round's rows are written."""
    monkeypatch.setattr(sweeps.jax, "process_count", lambda: 2)
    monkeypatch.setattr(sweeps.jax, "process_index", lambda: 0)
    sent = []

    def broadcast(obj, source):
        sent.append((source, obj if source == 0 else None))
        return obj if source == 0 else "RuntimeError('boom on process 1')"

    monkeypatch.setattr(sweeps, "_broadcast_json", broadcast)
    path = tmp_path / "rows.jsonl"
    grid = dict(GRID, methods=["mwal"])
    run = lambda: sweep(path, **grid, method_options=OPTIONS, progress=False, batch=True,  # noqa: E731
                        devices="global", on_error=on_error, **TOY)  # fmt: skip
    if on_error == "raise":
        with pytest.raises(RuntimeError, match="failed on another process: .*boom on process 1"):
            run()
        rows = load_results(path)  # the first round's rows, then the error
        assert [("error" in r, r.get("process")) for r in rows] == [(False, 0), (True, None)]
        return
    rows = run()
    # MWAL's (N, seed) in rounds of two: (2, 0) here and (2, 1) on process 1, then N = 3
    assert [(r["demos"], r["seed"], "error" in r) for r in load_results(path)] == [
        (2, 0, False),
        (2, 1, True),
        (3, 0, False),
        (3, 1, True),
    ]
    assert [s for s, _ in sent] == [0, 0, 1, 0, 1]  # the file's rows, then each round
    reference = {row_key(r): r for r in one_at_a_time}
    for r in rows:
        if "error" in r:
            assert r["seed"] == 1 and "boom on process 1" in r["error"]
        else:
            assert r["process"] == 0
            np.testing.assert_allclose(r["evd_train"], reference[row_key(r)]["evd_train"])


_SHARDED = textwrap.dedent(
    """
    import sys, jax
    jax.config.update("jax_enable_x64", True)
    from dgpirl_ppl.experiments import sweep
    assert len(jax.local_devices()) == 2, jax.local_devices()
    kw = dict(size=5, transfer=1, length=4, method_options={"maxent": {"steps": 8}},
              progress=False, batch=True, block_size=2)
    two = sweep(sys.argv[1] + "/two.jsonl", "objectworld", ["maxent"], [3], 3, devices="all", **kw)
    one = sweep(sys.argv[1] + "/one.jsonl", "objectworld", ["maxent"], [3], 3, **kw)
    assert [r["devices"] for r in two] == [2, 2, 2] and [r["devices"] for r in one] == [1, 1, 1]
    assert [r["batched"] for r in two] == [3, 3, 3]
    for a, b in zip(two, one):  # each block ran the one-device program: the same bits
        assert a["evd_train"] == b["evd_train"] and a["reward"] == b["reward"]
    print("ok")
    """
)


def test_a_sweep_on_two_cpu_devices_writes_the_one_device_rows(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    out = subprocess.run([sys.executable, "-c", _SHARDED, str(tmp_path)], env=env,
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")
