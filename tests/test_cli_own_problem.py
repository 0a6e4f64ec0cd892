"""``dgpirl-ppl fit`` on a user's own problem: ``--env ID`` (a gymnasium environment)
and ``--data FILE.npz`` (its arrays), at toy size (FrozenLake 4x4, not slippery)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from dgpirl_ppl.cli import main

from ._cli_cache import _no_user_cache  # noqa: F401  (autouse)

gym = pytest.importorskip("gymnasium")

ENV = ["--env", "FrozenLake-v1", "--env-option", "is_slippery=False"]
FIT = ["--method", "maxent", "--steps", "20", "--quiet"]


def _frozen():
    from dgpirl_ppl.mdp import TabularMDP, gymnasium_reward

    env = gym.make("FrozenLake-v1", is_slippery=False)
    return env, TabularMDP.from_gymnasium(env, discount=0.99), gymnasium_reward(env)


def _evd(mdp, r_true, reward) -> float:
    from dgpirl_ppl.mdp import expected_value_difference

    return float(expected_value_difference(mdp, r_true, reward))


@pytest.fixture(scope="module")
def env_fit(tmp_path_factory):
    out = tmp_path_factory.mktemp("env")
    argv = ["fit", *ENV, "--expert-demos", "8", "--length", "10", *FIT, "--out", str(out)]
    assert main(argv) == 0
    return out


def test_env_fit_writes_reward_result_and_pictures(env_fit):
    _, mdp, r_true = _frozen()
    reward = np.load(env_fit / "reward.npy")
    assert reward.shape == (16,)
    result = json.loads((env_fit / "result.json").read_text())
    assert result["source"] == "env" and result["env"] == "FrozenLake-v1"
    assert result["env_options"] == {"is_slippery": False}
    assert result["method"] == "maxent" and result["options"]["steps"] == 20
    assert (result["states"], result["actions"], result["demos"], result["length"]) == (
        16,
        4,
        8,
        10,
    )
    assert result["features"] == "auto" and result["feature_shape"] == [16, 6]
    assert result["seconds"] > 0 and result["seconds_total"] >= result["seconds"]
    assert result["evd_train"] == pytest.approx(_evd(mdp, r_true, reward), rel=1e-9, abs=1e-12)
    assert result["evd_zero"] == pytest.approx(_evd(mdp, r_true, np.zeros(16)), rel=1e-9)
    assert all(set(w) == {"check", "message"} and w["message"] for w in result["warnings"])
    for name in ("reward.npy", "rewards.png", "loss.png"):
        assert (env_fit / name).stat().st_size > 0, name
        assert name in result["files"]


def _logged_problem():
    """FrozenLake's features, the expert's demonstrations, and transitions logged by a
    uniformly random policy, as an --data file's arrays."""
    import jax

    import dgpirl_ppl as dp
    from dgpirl_ppl.mdp import gymnasium_features
    from dgpirl_ppl.mdp.gymnasium import record

    env, mdp, r_true = _frozen()
    policy = dp.soft_value_iteration(mdp, 10.0 * r_true).policy
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, policy, num=8, length=10)
    ep = record(env, np.full((16, 4), 0.25), 60, max_steps=30, seed=0)
    return dict(
        features=gymnasium_features(env),
        states=np.concatenate(ep.states),
        actions=np.concatenate(ep.actions),
        next_states=np.concatenate(ep.next_states),
        demos=np.asarray(demos.as_array()),
        start=np.asarray(mdp.start),
        reward=r_true,
        discount=np.float64(0.99),
    )


def test_data_fit_from_logged_transitions(tmp_path):
    from dgpirl_ppl.mdp import TabularMDP

    arrays = _logged_problem()
    path = tmp_path / "frozen.npz"
    np.savez(path, **arrays)
    out = tmp_path / "out"
    assert main(["fit", "--data", str(path), *FIT, "--out", str(out)]) == 0
    reward = np.load(out / "reward.npy")
    assert reward.shape == (16,)
    result = json.loads((out / "result.json").read_text())
    assert result["source"] == "data" and result["dynamics"] == "logged transitions"
    assert (result["states"], result["actions"], result["demos"], result["length"]) == (
        16,
        4,
        8,
        10,
    )
    mdp = TabularMDP.from_transitions(arrays["states"], arrays["actions"], arrays["next_states"],
                                      16, 4, discount=0.99, start=arrays["start"])  # fmt: skip
    assert result["evd_train"] == pytest.approx(_evd(mdp, arrays["reward"], reward), rel=1e-9)
    assert result["evd_model"].startswith("estimated from the logged transitions")
    assert not (out / "rewards.png").exists()  # no grid known


def test_data_fit_says_where_its_evd_and_action_count_come_from(tmp_path, capsys):
    """Logged dynamics: the EVD is the estimated model's (printed), A is inferred from
    the logs (printed) unless the (S, A) reward gives it."""
    arrays = _logged_problem()
    keep = arrays["actions"] < 2  # logs that try actions 0 and 1 only
    for key in ("states", "actions", "next_states"):
        arrays[key] = arrays[key][keep]
    arrays["demos"] = np.array(arrays["demos"])
    arrays["demos"][..., 1] %= 2  # demonstrated actions 0 and 1 only
    arrays["demos"][arrays["demos"][..., 0] < 0] = -1  # the padding -1 again
    no_reward = {k: v for k, v in arrays.items() if k != "reward"}
    argv = ["fit", "--data", _data(tmp_path, **no_reward), "--method", "mmp", "--iterations",
            "2", "--out", str(tmp_path / "a")]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "A = 2 actions, the largest logged or demonstrated action plus one" in out, out
    argv[2] = _data(tmp_path, **dict(arrays, reward=np.zeros((16, 4))))
    argv[-1] = str(tmp_path / "b")
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "4 actions" in out and "A = 2" not in out, out
    assert "the EVD is measured in the model estimated from the logged transitions" in out
    result = json.loads((tmp_path / "b" / "result.json").read_text())
    assert result["actions"] == 4 and result["evd_model"].startswith("estimated from")


def test_data_without_a_valid_step_is_named(tmp_path, capsys):
    arrays = dict(_logged_problem(), demos=-np.ones((2, 3, 2), np.int64))
    err = _error(["fit", "--data", _data(tmp_path, **arrays), *FIT, "--out", "x"], capsys)
    assert "dgpirl-ppl fit: error: --data" in err and "demos hold no valid steps" in err, err


def test_warning_advice_reads_as_flags():
    from dgpirl_ppl.cli.own_problem import _as_flags, _shown

    assert _as_flags("pass more steps (steps=600, say)") == "pass more steps (--steps 600, say)"
    assert _as_flags("try more steps= (or restarts=), x") == "try more --steps, x"
    assert _shown(-4.8e-14, 0.9) == "0" and _shown(-0.25, 0.9) == "-0.25"


def _data(tmp_path, **arrays) -> str:
    path = tmp_path / "problem.npz"
    np.savez(path, **arrays)
    return str(path)


def _error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    "drop, message",
    [
        ("features", "no key 'features' (expected (S, F) or (S, A, F)"),
        ("demos", "expected key 'demos' ((N, T, 2)"),
        ("states", "no key 'states'"),
        ("next_states,states,actions", "expected key 'transitions' ((S, A, S) = (16, A, 16)"),
    ],
)
def test_data_missing_a_key_is_named(drop, message, tmp_path, capsys):
    arrays = _logged_problem()
    for key in drop.split(","):
        del arrays[key]
    err = _error(["fit", "--data", _data(tmp_path, **arrays), *FIT, "--out", "x"], capsys)
    assert "dgpirl-ppl fit: error: --data" in err and message in err, err


@pytest.mark.parametrize(
    "change, message",
    [
        (
            {"features": np.zeros(16)},
            "key 'features': expected (S, F) or (S, A, F); got shape (16,)",
        ),
        (
            {"features": np.zeros((16, 3, 2))},
            "A = 3, from the (S, A, F) features of 'features'",
        ),
        ({"demos": np.zeros((8, 10))}, "key 'demos': expected (N, T, 2)"),
        ({"reward": np.zeros(5)}, "key 'reward': expected (S,) = (16,) or (S, A) = (16, 4)"),
        ({"discount": np.float64(1.5)}, "key 'discount': expected a number in [0, 1)"),
        ({"transitions": np.full((16, 4, 16), 1 / 16)}, "give 'transitions' or states"),
        ({"episode_lengths": np.array([3])}, "give 'demos' or episode_states"),
    ],
)
def test_data_malformed_keys_are_named(change, message, tmp_path, capsys):
    arrays = dict(_logged_problem(), **change)
    err = _error(["fit", "--data", _data(tmp_path, **arrays), *FIT, "--out", "x"], capsys)
    assert message in err, err


def test_data_reads_dense_transitions_and_flat_episodes(tmp_path):
    """The other layouts: (S, A, S) transitions, and episodes of different lengths as
    flat episode_states / episode_actions with episode_lengths (the fit is a baseline's,
    fast; no reward: no EVD)."""
    _, mdp, _ = _frozen()
    arrays = _logged_problem()
    demos = arrays["demos"]
    lengths = np.array([10, 4, 7])
    flat = np.concatenate([demos[i, :n] for i, n in enumerate(lengths)])
    path = _data(tmp_path, features=arrays["features"], transitions=np.asarray(mdp.to_dense()),
                 episode_states=flat[:, 0], episode_actions=flat[:, 1],
                 episode_lengths=lengths)  # fmt: skip
    out = tmp_path / "out"
    argv = ["fit", "--data", path, "--method", "mmp", "--iterations", "2", "--state-action",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["dynamics"] == "transitions" and result["demos"] == 3
    assert result["length"] == 10 and result["steps"] == 21
    assert result["feature_shape"] == [16, 4, 10] and result["state_action"] is True
    assert result["evd_train"] is None and np.load(out / "reward.npy").shape == (16, 4)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "NoSuchEnv-v0"], "--env NoSuchEnv-v0: Environment `NoSuchEnv` doesn't exist"),
        ([*ENV, "--env-option", "colour=1"], "--env-option"),
        ([*ENV, "--env-option", "map_name=5x5"], "--env-option: FrozenLake-v1 refused"),
        (["--env", "CartPole-v1"], "exposes its model"),
        ([*ENV, "--env-option", "is_slippery"], "KEY=VALUE"),
        ([*ENV, "--demos", "8"], "--demos: for --world, not --env; use --expert-demos"),
        ([*ENV, "--world", "objectworld"], "not allowed with argument"),
        ([*ENV, "--features", "nofile.npy"], "--features"),
        (["--world", "objectworld", "--expert-demos", "8"], "--expert-demos: for --env"),
        (["--world", "objectworld", "--expert", "optimal"], "--expert: for --env"),
        ([*ENV, "--expert", "best"], "invalid choice: 'best'"),
        (["--data", "no-such.npz"], "--data no-such.npz: no such file"),
        (["--data", "no-such.npz", "--length", "3"], "--length: for --env, not --data"),
    ],
)
def test_bad_problems_are_named(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = _error(["fit", *argv, *FIT, "--out", "x"], capsys)
    assert message in err, err


def test_data_that_is_no_npz_is_named(tmp_path, capsys):
    (tmp_path / "notes.npz").write_text("not an archive")
    err = _error(["fit", "--data", str(tmp_path / "notes.npz"), *FIT, "--out", "x"], capsys)
    assert "not an .npz archive of arrays (np.savez)" in err, err


def test_env_without_gymnasium_says_how_to_install_it(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # import gymnasium: ImportError
    err = _error(["fit", *ENV, *FIT, "--out", "x"], capsys)
    assert 'pip install "dgpirl_ppl[gym]"' in err, err


def test_env_options_are_python_literals_where_they_parse():
    from dgpirl_ppl.cli import _parser

    args = _parser().parse_args(["fit", *ENV, "--env-option", "map_name=8x8", "--out", "x"])
    assert args.env_option == [("is_slippery", False), ("map_name", "8x8")]
    shell = [
        "--env-option",
        "is_slippery=false",
        "--env-option",
        "a=TRUE",
        "--env-option",
        "b=none",
    ]
    args = _parser().parse_args(["fit", "--env", "FrozenLake-v1", *shell, "--out", "x"])
    assert args.env_option == [("is_slippery", False), ("a", True), ("b", None)]


def test_an_expert_close_to_uniform_is_reported_and_the_optimal_one_is_offered(tmp_path):
    """On slippery FrozenLake the soft expert is within 0.001 nats of uniform: the fit
    warns (printed, and in result.json) and names --expert optimal, whose
    demonstrations are the reward's optimal policy (log A nats from uniform)."""
    slippery = ["--env", "FrozenLake-v1", "--expert-demos", "8", "--length", "10", *FIT]
    results = {}
    for expert in ("soft", "optimal"):
        out = tmp_path / expert
        assert main(["fit", *slippery, "--expert", expert, "--out", str(out)]) == 0
        results[expert] = json.loads((out / "result.json").read_text())
    soft, optimal = results["soft"], results["optimal"]
    assert soft["expert_information"] < 0.02 and soft["expert"].startswith("soft-optimal")
    notes = [w["message"] for w in soft["warnings"] if w["check"] == "expert"]
    assert len(notes) == 1 and "close to uniform" in notes[0] and "--expert optimal" in notes[0]
    assert optimal["expert_information"] == pytest.approx(np.log(4))
    assert optimal["expert"].startswith("optimal (greedy) policy")
    assert not [w for w in optimal["warnings"] if w["check"] == "expert"]


def test_gymnasium_features_shapes():
    from dgpirl_ppl.mdp import gymnasium_features

    frozen = gym.make("FrozenLake-v1", map_name="8x8")
    X = gymnasium_features(frozen)
    assert X.shape == (64, 6) and X[0, 0] == 1 and X[-1, 3] == 1  # start, goal
    np.testing.assert_array_equal(X[:, 4:].max(0), [1, 1])  # row, column in [0, 1]
    assert gymnasium_features(gym.make("CliffWalking-v1")).shape == (48, 6)
    assert gymnasium_features(frozen, "onehot").shape == (64, 64)
    with pytest.raises(ValueError, match="kind"):
        gymnasium_features(frozen, "tiles")
