"""The ``dgpirl-ppl`` command line at toy size: each subcommand writes its files."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dgpirl_ppl.cli import main

from ._cli_cache import _no_user_cache  # noqa: F401  (autouse)

RESULTS = Path(__file__).resolve().parent / "data" / "results_small.jsonl"
TOY = ["--size", "5", "--length", "4", "--transfer", "1"]
COMMANDS = ["demo", "fit", "sweep", "report", "latent"]


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help(command, capsys):
    argv = ["--help"] if command is None else [command, "--help"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: dgpirl-ppl")
    if command is None:
        assert all(c in out for c in COMMANDS)


@pytest.mark.heavy
def test_demo_small(tmp_path, capsys):
    assert main(["demo", "--small", "--quiet", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for text in ("DGP-IRL", "MaxEnt", "zero reward", "training EVD", "transfer EVD"):
        assert text in out
    for name in ("rewards.png", "transfer.png", "demo.json"):
        assert (tmp_path / name).stat().st_size > 0
    rows = json.loads((tmp_path / "demo.json").read_text())
    assert [r["method"] for r in rows] == ["dgpirl", "maxent"]


@pytest.fixture(scope="module")
def dgpirl_fit(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit")
    # The shapes of test_demo_small and tests/experiments (5x5, 3 demonstrations of
    # 4 steps, m1 = 2): compiled code is reused across the suite.
    argv = ["fit", "--world", "objectworld", *TOY, "--demos", "3", "--method", "dgpirl",
            "--layers", "2", "--steps", "5", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    return out


def test_fit_writes_result_and_pictures(dgpirl_fit):
    result = json.loads((dgpirl_fit / "result.json").read_text())
    assert result["method"] == "dgpirl" and result["world"] == "objectworld"
    assert isinstance(result["evd_train"], float) and result["seconds"] > 0
    assert isinstance(result["evd_transfer"], list) and len(result["evd_transfer"]) == 1
    assert result["options"]["layers"] == [2] and result["settings"]["guide"] == "PaperGuide"
    for name in ("fit.npz", "reward.npy", "rewards.png", "transfer.png", "loss.png"):
        assert (dgpirl_fit / name).stat().st_size > 0, name
        assert name in result["files"]


def test_latent_from_fit(dgpirl_fit, tmp_path):
    assert main(["latent", "--fit", str(dgpirl_fit), "--out", str(tmp_path / "f5.png")]) == 0
    assert (tmp_path / "f5.png").stat().st_size > 0


@pytest.mark.filterwarnings("ignore:highway. placed only")
def test_fit_baseline_and_latent_refusal(tmp_path, capsys):
    argv = ["fit", "--world", "highway", "--size", "8", "--cars", "4,3", "--length", "4",
            "--transfer", "1",
            "--demos", "3", "--method", "mwal", "--iterations", "3", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert 0 <= result["speeding_prob"] <= 1 and not (tmp_path / "fit.npz").exists()
    assert "speeding" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["latent", "--fit", str(tmp_path)])
    assert exc.value.code == 2
    assert "fit.npz" in capsys.readouterr().err


def test_sweep_streams_and_resumes(tmp_path, capsys):
    out = tmp_path / "rows.jsonl"
    argv = ["sweep", "--world", "objectworld", *TOY, "--methods", "maxent,mwal",
            "--demos", "2,3", "--seeds", "2", "--iterations", "3", "--steps", "5",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "seeds batched in blocks of 4 over 1 cpu device(s)" in text
    assert text.count("(a batch of 2 on 1 device(s))") == 4  # maxent's seeds, by N
    assert len(out.read_text().splitlines()) == 8
    assert main([*argv, "--one-at-a-time"]) == 0  # the same rows: nothing to redo
    text = capsys.readouterr().out
    assert text.count("done already") == 8 and "one at a time" in text
    assert len(out.read_text().splitlines()) == 8
    # part 1 of 2 (a second host's share): seed 1 only, all of it done already
    assert main([*argv[:-1], str(out), "--seeds", "3", "--part", "1/2"]) == 0
    text = capsys.readouterr().out
    assert "seeds 1," in text and text.count("done already") == 4


def test_a_warm_started_sweep_records_its_option(tmp_path, capsys):
    """--warm-start on reaches the SVI methods' fits and is part of the rows' settings
    (the baselines run as before)."""
    out = tmp_path / "rows.jsonl"
    argv = ["sweep", "--world", "objectworld", *TOY, "--methods", "maxent,mwal",
            "--demos", "2", "--seeds", "1", "--iterations", "3", "--steps", "5",
            "--warm-start", "on", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    rows = {r["method"]: r for r in map(json.loads, out.read_text().splitlines())}
    assert rows["maxent"]["options"]["warm_start"] is True
    assert "warm_start" not in rows["mwal"]["options"]
    assert all(np.isfinite(r["evd_train"]) for r in rows.values())


def test_a_distributed_sweep_over_two_processes_writes_the_one_process_rows(tmp_path, capsys):
    """Two processes of one CPU device each join one sweep; process 0 alone
    reads and writes its file, and process 1 (no file of its own: hosts that
    share no file system) skips what process 0 had done already. MaxEnt's
    seeds are a batch per demonstration count, in blocks of two dealt out
    over the processes: with 3 demonstrations one block, on process 0 (process
    1 waits for it), with 5 two blocks, one a process. MWAL, which is not
    batched, is shared out, one setting a process at a time."""
    argv = ["sweep", "--world", "objectworld", *TOY, "--methods", "maxent,mwal", "--demos", "3,5",
            "--seeds", "3", "--steps", "8"]  # fmt: skip
    assert main([*argv, "--one-at-a-time", "--out", str(tmp_path / "one.jsonl")]) == 0
    capsys.readouterr()
    one = [json.loads(line) for line in (tmp_path / "one.jsonl").read_text().splitlines()]
    assert [(r["method"], r["seed"]) for r in one[:2]] == [("maxent", 0), ("mwal", 0)]
    assert one[0]["demos"] == 3
    (tmp_path / "p0").mkdir()
    (tmp_path / "p0" / "rows.jsonl").write_text(json.dumps(one[0]) + "\n")  # MaxEnt seed 0 done
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        port = sock.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # one device a process
    procs = [
        subprocess.Popen([sys.executable, "-m", "dgpirl_ppl.cli", *argv, "--distributed",
                          "--coordinator", f"localhost:{port}", "--num-processes", "2",
                          "--process-id", str(i), "--block-size", "2",
                          "--out", str(tmp_path / f"p{i}" / "rows.jsonl")],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(2)
    ]  # fmt: skip
    try:
        outs = [p.communicate(timeout=600) for p in procs]
    finally:  # a process that failed leaves the other waiting for it
        for p in procs:
            p.kill()
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    assert "seeds batched in blocks of 2 over 2 cpu device(s) of 2 process(es)" in outs[0][0]
    assert outs[0][0].count("done already") == 1 and outs[0][0].count("a batch of 2 on 1") == 2
    assert outs[0][0].count("a batch of 3 on 2") == 3
    assert "sweep:" not in outs[1][0] and "EVD" not in outs[1][0]  # process 0 reports
    assert not (tmp_path / "p1").exists()
    rows = [json.loads(line) for line in (tmp_path / "p0" / "rows.jsonl").read_text().splitlines()]
    # the batches first (in order of their first pending seed), then MWAL's
    # rounds of two, by demonstration count and seed
    assert [(r["method"], r["demos"], r["seed"], r.get("process")) for r in rows] == [
        ("maxent", 3, 0, None), ("maxent", 5, 0, None), ("maxent", 5, 1, None),
        ("maxent", 5, 2, None), ("maxent", 3, 1, None), ("maxent", 3, 2, None),
        ("mwal", 3, 0, 0), ("mwal", 3, 1, 1), ("mwal", 3, 2, 0),
        ("mwal", 5, 0, 1), ("mwal", 5, 1, 0), ("mwal", 5, 2, 1),
    ]  # fmt: skip
    batches = [(r["batched"], r["devices"]) for r in rows[:6]]
    assert batches == [(1, 1), (3, 2), (3, 2), (3, 2), (2, 1), (2, 1)]
    reference = {(r["method"], r["demos"], r["seed"]): r for r in one}
    for a in rows:
        b = reference[a["method"], a["demos"], a["seed"]]
        assert a["options"] == b["options"]
        np.testing.assert_allclose(a["evd_train"], b["evd_train"], rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(a["reward"], b["reward"], rtol=1e-6, atol=1e-8)


@pytest.mark.filterwarnings("ignore:highway. placed only")
def test_report_from_checked_in_results(tmp_path, capsys):
    assert main(["report", str(RESULTS), "--out", str(tmp_path)]) == 0
    for name in ("evd_objectworld5.png", "speeding_highway8.png", "results.md", "summary.csv"):
        assert (tmp_path / name).stat().st_size > 0
    assert "results.md" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["fit", "--out", "x", "--layers", "6,x"], "--layers"),
        (["fit", "--out", "x", "--demos", "0"], "--demos"),
        (["fit", "--out", "x", "--method", "maxent", "--layers", "4"], "--layers"),
        (["fit", "--out", "x", "--method", "mmp", "--steps", "4"], "--steps"),
        (["fit", "--out", "x", "--method", "mwal", "--warm-start", "on"], "--warm-start"),
        (["fit", "--out", "x", "--method", "gpirl", "--warm-start", "off"], "--warm-start"),
        (["fit", "--out", "x", "--warm-start", "yes"], "--warm-start"),
        (["fit", "--out", "x", "--world", "binaryworld", "--discrete"], "--discrete"),
        (["sweep", "--methods", "maxent,foo"], "--methods"),
        (["sweep", "--one-at-a-time", "--block-size", "2"], "--block-size"),
        (["sweep", "--one-at-a-time", "--lanes", "2"], "--lanes"),
        (["sweep", "--cars", "4"], "--cars"),
        (["sweep", "--part", "2/2"], "--part"),
        (["sweep", "--distributed", "--part", "1/2"], "--part"),
        (["sweep", "--distributed", "--one-at-a-time"], "--one-at-a-time"),
        (["sweep", "--process-id", "1"], "--process-id"),
        (["sweep", "--cars", "4,3"], "--cars"),
        (["report", "no-such-file.jsonl"], "results"),
    ],
)
def test_bad_values_are_named(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_float64_is_the_default_and_float32_is_a_flag():
    import argparse

    import jax
    import jax.numpy as jnp

    from dgpirl_ppl import cli

    try:
        cli._setup(argparse.Namespace(float32=True))
        assert jnp.zeros(1).dtype == jnp.float32
        cli._setup(argparse.Namespace())
        assert jnp.zeros(1).dtype == jnp.float64
    finally:
        jax.config.update("jax_enable_x64", True)


def test_the_commands_that_fit_keep_their_programs_unless_told_not_to(monkeypatch, tmp_path):
    import jax

    from dgpirl_ppl.cli import _cache, _parser

    parser = _parser()
    for argv in (["demo"], ["fit", "--out", "x"], ["sweep"]):
        assert parser.parse_args(argv).no_cache is False
        assert parser.parse_args([*argv, "--no-cache"]).no_cache is True
    for argv in (["report", "r.jsonl"], ["latent", "--fit", "x"]):
        assert not hasattr(parser.parse_args(argv), "no_cache")

    # on: in the user's cache folder (XDG_CACHE_HOME respected), created
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    want = tmp_path / "xdg" / "dgpirl_ppl" / "jax"
    assert _cache.use_compilation_cache(True) == str(want) and want.is_dir()
    assert jax.config.jax_compilation_cache_dir == str(want)
    assert jax.config.jax_persistent_cache_min_compile_time_secs == _cache.MIN_COMPILE_SECONDS
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert _cache.default_cache_dir() == Path.home() / ".cache" / "dgpirl_ppl" / "jax"
    # a folder the user named is left to JAX
    jax.config.update("jax_compilation_cache_dir", None)
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine"))
    assert _cache.use_compilation_cache(True) == str(tmp_path / "mine")
    assert jax.config.jax_compilation_cache_dir is None  # (JAX reads the variable at import)
    # off (--no-cache): none at all
    assert _cache.use_compilation_cache(False) is None
    assert not jax.config.jax_enable_compilation_cache


def test_the_library_turns_no_cache_on():
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    code = "import jax, dgpirl_ppl, dgpirl_ppl.cli; print(jax.config.jax_compilation_cache_dir)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "None"
