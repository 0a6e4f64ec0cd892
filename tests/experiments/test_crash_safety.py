"""Crash safety: a sweep killed with SIGKILL resumes exactly; torn results lines and
damaged or half-written fit files are handled, never half-read."""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from dgpirl_ppl.experiments.results import append_row, load_results, row_key
from dgpirl_ppl.inference.engine.result import FitResult

ROW = dict(world="objectworld", size=5, method="maxent", demos=4, seed=0, length=8, transfer=1)

# 2 methods x 2 demonstration counts x 3 seeds = 12 rows of baselines at toy size:
# after the first row (compilation) each takes a few tens of milliseconds.
SWEEP = ["sweep", "--world", "objectworld", "--size", "5", "--length", "4", "--transfer", "1",
         "--methods", "mwal,learch", "--demos", "2,3", "--seeds", "3", "--iterations", "3"]  # fmt: skip
TOTAL = 12


# -- a sweep killed mid-run ----------------------------------------------------------
def _sweep_command(out):
    return [sys.executable, "-m", "dgpirl_ppl.cli", *SWEEP, "--out", str(out)]


def _env(cache):
    env = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")
    # One persistent compilation cache for the three runs: only the first compiles.
    env.update(JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    return env


def _run(out, env):
    proc = subprocess.run(_sweep_command(out), env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def _complete_lines(path):
    return path.read_bytes().count(b"\n") if path.exists() else 0


@pytest.mark.heavy
def test_sweep_killed_with_sigkill_resumes_without_redoing_rows(tmp_path):
    env = _env(tmp_path / "jax-cache")
    # The reference: an uninterrupted sweep (it also fills the compilation cache).
    _run(tmp_path / "reference.jsonl", env)
    reference = load_results(tmp_path / "reference.jsonl")
    assert len(reference) == TOTAL
    # The same sweep into a new file, killed (SIGKILL: no cleanup) once a row is written.
    out = tmp_path / "rows.jsonl"
    proc = subprocess.Popen(
        _sweep_command(out), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 240
        while _complete_lines(out) < 1:
            if proc.poll() is not None:
                pytest.fail(f"the sweep ended before writing a row:\n{proc.stderr.read().decode()}")
            if time.monotonic() > deadline:
                pytest.fail("no row written within 240 s")
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=60)
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the kill may have torn the last line
        survivors = load_results(out)
    assert 1 <= len(survivors) < TOTAL, "the kill landed after the sweep had finished"
    # The rerun skips every finished row, runs the rest and leaves a clean file.
    rerun = _run(out, env)
    assert rerun.stdout.count("done already") == len(survivors)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a torn tail was dropped by the first append
        rows = load_results(out)
    keys = [row_key(r) for r in rows]
    assert collections.Counter(keys) == collections.Counter(row_key(r) for r in reference)
    assert keys == [row_key(r) for r in reference]  # sweep order, each row once
    assert rows[: len(survivors)] == survivors  # finished rows were not redone
    for got, want in zip(rows, reference, strict=True):
        np.testing.assert_allclose(got["evd_train"], want["evd_train"], rtol=1e-12, atol=0)
        np.testing.assert_allclose(got["evd_transfer"], want["evd_transfer"], rtol=1e-12, atol=0)
        np.testing.assert_allclose(got["reward"], want["reward"], rtol=1e-12, atol=1e-12)


# -- torn and corrupt results lines ---------------------------------------------------
def test_torn_last_line_is_skipped_with_a_warning_naming_file_and_line(tmp_path):
    path = tmp_path / "rows.jsonl"
    append_row(path, dict(ROW, seed=0))
    append_row(path, dict(ROW, seed=1))
    with open(path, "ab") as f:
        f.write(json.dumps(dict(ROW, seed=2)).encode()[:25])  # killed mid-write
    with pytest.warns(UserWarning, match=r"rows\.jsonl:3: skipping an unreadable line") as rec:
        rows = load_results(path)
    assert [r["seed"] for r in rows] == [0, 1]
    assert len(rec) == 1 and str(path) in str(rec[0].message)


def test_torn_last_line_followed_by_blank_lines_is_still_the_last(tmp_path):
    path = tmp_path / "rows.jsonl"
    path.write_bytes(json.dumps(ROW).encode() + b'\n{"wor\n\n  \n')
    with pytest.warns(UserWarning, match=r"rows\.jsonl:2:"):
        assert load_results(path) == [ROW]


@pytest.mark.parametrize("bad", [b'{"world": "obj', b"\x00\x00\x00", b"[1, 2]", b"\xff\xfe"])
def test_corrupt_middle_line_raises(tmp_path, bad):
    path = tmp_path / "rows.jsonl"
    path.write_bytes(json.dumps(ROW).encode() + b"\n" + bad + b"\n" + json.dumps(ROW).encode())
    with pytest.raises(ValueError, match=r"rows\.jsonl:2 is not a JSON row.*corrupt"):
        load_results(path)


def test_append_after_a_torn_tail_drops_the_fragment(tmp_path):
    path = tmp_path / "rows.jsonl"
    append_row(path, dict(ROW, seed=0))
    with open(path, "ab") as f:
        f.write(b'{"world": "objec')  # a crash mid-write
    with pytest.warns(UserWarning, match=r"rows\.jsonl:2: dropping a cut-off last line") as rec:
        append_row(path, dict(ROW, seed=1))
    assert len(rec) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        append_row(path, dict(ROW, seed=2))  # the tail is whole again: no second warning
        rows = load_results(path)
    assert [r["seed"] for r in rows] == [0, 1, 2]
    assert path.read_bytes().endswith(b"\n") and path.read_text().count("\n") == 3


def test_append_keeps_a_whole_row_that_lost_only_its_newline(tmp_path):
    path = tmp_path / "rows.jsonl"
    path.write_text(json.dumps(dict(ROW, seed=0)))  # no trailing newline
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        append_row(path, dict(ROW, seed=1))
        assert [r["seed"] for r in load_results(path)] == [0, 1]


def test_append_with_a_torn_first_line_and_an_unjsonable_row(tmp_path):
    path = tmp_path / "rows.jsonl"
    path.write_bytes(b'{"wor')  # the only line, torn
    with pytest.raises(TypeError):
        append_row(path, {"x": object()})
    assert path.read_bytes() == b'{"wor'  # a row that cannot be written changes nothing
    with pytest.warns(UserWarning, match=r"rows\.jsonl:1: dropping"):
        append_row(path, ROW)
    assert load_results(path) == [ROW]


def test_append_row_is_one_write_then_flush_and_fsync(tmp_path, monkeypatch):
    path = tmp_path / "rows.jsonl"
    append_row(path, dict(ROW, seed=0))
    calls = []
    real_fsync = os.fsync
    monkeypatch.setattr(
        os, "fsync", lambda fd: calls.append(path.read_bytes().count(b"\n")) or real_fsync(fd)
    )
    append_row(path, dict(ROW, seed=1, reward=[float("nan"), 1.0]))
    assert calls == [2]  # the whole line was in the file (flushed) when fsync ran
    rows = load_results(path)
    assert rows[1]["seed"] == 1 and np.isnan(rows[1]["reward"][0])


# -- fit files ------------------------------------------------------------------------
def _fit_result(seed=0):
    """A FitResult made by hand (no fitting): two restarts, model arguments of each kind."""
    rng = np.random.default_rng(seed)
    return FitResult(
        params={"w_auto_loc": rng.normal(size=3), "s": np.float64(0.5)},
        losses=np.array([[3.0, 2.0, np.nan], [4.0, 3.5, 3.0]]),
        final_losses=np.array([2.0, 3.0]),
        scores=np.array([2.0, 3.2]),
        best_restart=0,
        seconds=1.5,
        converged=False,
        restart_converged=np.array([False, False]),
        steps_run=np.array([2, 3]),
        rejected=np.array([0, 1]),
        seed=seed,
        info={"optimizer": "adam", "tol": None},
        model_args=(rng.normal(size=(4, 2)), 3),
        model_kwargs={"length": 4, "name": "x"},
    )


def _assert_same(a, b):
    assert list(a.params) == list(b.params)
    for k in a.params:
        assert np.array_equal(a.params[k], b.params[k])
    for name in ("losses", "final_losses", "scores", "steps_run", "rejected", "restart_converged"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert (a.best_restart, a.seconds, a.converged, a.seed) == (
        b.best_restart,
        b.seconds,
        b.converged,
        b.seed,
    )
    assert np.array_equal(a.model_args[0], b.model_args[0]) and a.model_args[1] == b.model_args[1]
    assert a.model_kwargs == b.model_kwargs


def _entries(path):
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def test_save_is_atomic_when_the_write_fails(tmp_path, monkeypatch):
    path = tmp_path / "fit.npz"
    old = _fit_result(0)
    old.save(path)
    before = path.read_bytes()

    def broken_savez(file, **arrays):
        file.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        _fit_result(1).save(path)
    assert path.read_bytes() == before  # the old file is intact ...
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.npz"]  # ... and no temp file
    monkeypatch.undo()
    _assert_same(FitResult.load(path), old)


def test_save_cleans_up_after_an_interrupt_and_creates_no_partial_file(tmp_path, monkeypatch):
    path = tmp_path / "fit.npz"

    def interrupted(file, **arrays):
        file.write(b"PK")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _fit_result().save(path)
    assert list(tmp_path.iterdir()) == []


def test_save_replaces_an_existing_file_with_ordinary_permissions(tmp_path):
    path = tmp_path / "fit.npz"
    _fit_result(0).save(path)
    new = _fit_result(1)
    new.save(str(path))  # a str path is used as given, as a Path is
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.npz"]
    _assert_same(FitResult.load(path), new)
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not a temp file's 0o600


@pytest.mark.parametrize("keep", [0.0, 0.01, 0.3, 0.6, 0.9, 0.999])
def test_truncated_fit_file_is_refused(tmp_path, keep):
    path = tmp_path / "fit.npz"
    _fit_result().save(path)
    raw = path.read_bytes()
    path.write_bytes(raw[: int(len(raw) * keep)])
    with pytest.raises(ValueError, match=rf"{path}.*truncated or damaged"):
        FitResult.load(path)


def test_tampered_fit_file_is_refused(tmp_path):
    path = tmp_path / "fit.npz"
    _fit_result().save(path)
    entries = _entries(path)
    # A consistent rewrite (zip CRCs valid) with one number changed: only the checksum sees it.
    entries["final_losses"] = entries["final_losses"] + 1e-9
    with open(path, "wb") as f:
        np.savez(f, **entries)
    with pytest.raises(ValueError, match=rf"{path} fails its checksum"):
        FitResult.load(path)
    # The header is covered too.
    entries = _entries(_resave(tmp_path))
    meta = json.loads(str(entries["__meta__"]))
    entries["__meta__"] = np.array(json.dumps({**meta, "seed": 7}))
    with open(path, "wb") as f:
        np.savez(f, **entries)
    with pytest.raises(ValueError, match="fails its checksum"):
        FitResult.load(path)
    # Dropping the checksum of a current-format file is detected as well.
    entries = _entries(_resave(tmp_path))
    del entries["__sha256__"]
    with open(path, "wb") as f:
        np.savez(f, **entries)
    with pytest.raises(ValueError, match="lost its checksum"):
        FitResult.load(path)


def _resave(tmp_path):
    path = tmp_path / "fresh.npz"
    _fit_result().save(path)
    return path


def test_flipped_byte_is_refused(tmp_path):
    path = tmp_path / "fit.npz"
    _fit_result().save(path)
    raw = bytearray(path.read_bytes())
    start = raw.index(b"\x93NUMPY")  # the first stored array (.npy format 1.0)
    data = start + 10 + int.from_bytes(raw[start + 8 : start + 10], "little")
    raw[data + 3] ^= 0x01  # one bit of its first number
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=str(path)):
        FitResult.load(path)


def test_old_format_file_without_checksum_still_loads(tmp_path):
    path = tmp_path / "fit.npz"
    res = _fit_result()
    res.save(path)
    # What save wrote before checksums: the same entries, format /1, no checksum.
    entries = _entries(path)
    del entries["__sha256__"]
    meta = json.loads(str(entries["__meta__"]))
    entries["__meta__"] = np.array(json.dumps({**meta, "format": "dgpirl_ppl.FitResult/1"}))
    with open(path, "wb") as f:
        np.savez(f, **entries)
    back = FitResult.load(path)
    _assert_same(back, res)
    assert back.info == {**res.info, "args_saved": True}


def test_other_files_are_refused_clearly(tmp_path):
    npy = tmp_path / "a.npy"
    np.save(npy, np.arange(3))
    with pytest.raises(ValueError, match="not a saved FitResult"):
        FitResult.load(npy)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(ValueError, match=rf"{other} is not a saved FitResult"):
        FitResult.load(other)
    with pytest.raises(FileNotFoundError):
        FitResult.load(tmp_path / "missing.npz")
