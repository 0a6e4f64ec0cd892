"""Every refused input of docs/inputs.md: refused before any compilation, naming the argument.

Each row of the table in docs/inputs.md is one case here, fed to
``run_method`` for every method (or to the function the table names, or to
the command line).
"""

from __future__ import annotations

import re

import jax
import numpy as np
import pytest

import dgpirl_ppl as dp
from dgpirl_ppl.cli import main
from dgpirl_ppl.experiments import run_method

METHODS = ["maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch"]


@pytest.fixture(scope="module")
def tiny():
    w = dp.worlds.objectworld(size=5, seed=0)
    demos = w.sample_demonstrations(jax.random.PRNGKey(0), num=3, length=4)
    return w, np.asarray(w.features), demos


def _with(X, index, value):
    X = np.array(X, np.float64)
    X.flat[index] = value
    return X


# (case, builder of (features, mdp, demos) from (world, X, demos), error, message)
CASES = [
    ("NaN feature", lambda w, X, d: (_with(X, 3, np.nan), w.mdp, d), ValueError,
     "features contains non-finite values"),
    ("infinite feature", lambda w, X, d: (_with(X, 3, np.inf), w.mdp, d), ValueError,
     "features contains non-finite values"),
    ("feature rows differ from the states", lambda w, X, d: (X[:-1], w.mdp, d), ValueError,
     "features .*(24 rows|S = mdp.num_states = 25)"),
    ("features not 2-d", lambda w, X, d: (X[:, 0], w.mdp, d), ValueError,
     r"features must have shape \(S, F\)"),
    ("demonstrated state outside the MDP", lambda w, X, d: (X, w.mdp, np.array([[[30, 0], [1, 1]]])),
     ValueError, "demos visit state 30, outside the MDP's 25 states"),
    ("demonstrated action outside the MDP", lambda w, X, d: (X, w.mdp, np.array([[[3, 7], [1, 1]]])),
     ValueError, "demos take action 7, outside the MDP's 5 actions"),
    ("no demonstrations", lambda w, X, d: (X, w.mdp, np.zeros((0, 4, 2), np.int64)), ValueError,
     "demos hold no valid steps"),
    ("demonstrations of length 0", lambda w, X, d: (X, w.mdp, np.zeros((2, 0, 2), np.int64)),
     ValueError, "demos hold no valid steps"),
    ("demonstrations not (N, T, 2)", lambda w, X, d: (X, w.mdp, np.array([[1, 0], [1, 1]])),
     ValueError, r"trajectories must have shape \(N, T, 2\)"),
    ("non-integer demonstrations", lambda w, X, d: (X, w.mdp, np.array([[[1.5, 0], [1, 1]]])),
     TypeError, "states must be an integer array"),
    ("not an MDP", lambda w, X, d: (X, "grid", d), TypeError, "mdp must be a TabularMDP"),
    ("complex features", lambda w, X, d: (X + 1j, w.mdp, d), ValueError,
     r"features must be a real array; got dtype complex128"),
    ("string features", lambda w, X, d: (X.astype(str), w.mdp, d), ValueError,
     r"features must be a real array; got dtype <U"),
    ("demonstrated state beyond int32", lambda w, X, d: (X, w.mdp, np.array([[[2**32 + 3, 0]]])),
     ValueError, "states must be non-negative at every valid step, and within the int32 range; "
     "got 4294967299"),
    ("infinite demonstrated state", lambda w, X, d: (X, w.mdp, np.array([[[np.inf, 0.0]]])),
     TypeError, "states must be an integer array; got dtype float64 holding non-integral"),
]  # fmt: skip


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_run_method_refuses(tiny, case, method):
    _, build, error, message = case
    w, X, demos = tiny
    options = {"steps": 2} if method in ("maxent", "gpirl", "dgpirl") else {"iterations": 2}
    with pytest.raises(error, match=message):
        run_method(method, *build(w, X, demos), **options)


@pytest.mark.parametrize(
    "method, options, message",
    [
        ("dgpirl", {"lr": -0.1}, "lr must be a positive number"),
        ("maxent", {"lr": float("nan")}, "lr must be a positive number"),
        ("dgpirl", {"steps": 0}, "steps must be a positive integer"),
        ("maxent", {"steps": 2.5}, "steps must be a positive integer"),
        ("dgpirl", {"restarts": 0}, "restarts must be a positive integer"),
        ("nope", {}, "method must be one of"),
    ],
)
def test_run_method_refuses_bad_settings(tiny, method, options, message):
    w, X, demos = tiny
    with pytest.raises(ValueError, match=message):
        run_method(method, X, w.mdp, demos, **options)


@pytest.mark.parametrize("method", ["maxent", "gpirl", "dgpirl", "mmp", "mwal", "learch"])
def test_run_method_refuses_an_unknown_option(tiny, method):
    w, X, demos = tiny
    with pytest.raises(TypeError, match=r"run_method: unknown option \['layer'\] for .*known: \["):
        run_method(method, X, w.mdp, demos, layer=(2,))


def test_fit_refuses_a_model_option_given_twice(tiny):
    from numpyro.infer.autoguide import AutoDelta

    w, X, demos = tiny
    with pytest.raises(TypeError, match=r"model options \['prior_scale'\] given both"):
        dp.inference.fit(dp.models.maxent, AutoDelta(dp.models.maxent), X, w.mdp, demos,
                         steps=1, prior_scale=1.0, model_kwargs={"prior_scale": 2.0})  # fmt: skip


@pytest.mark.parametrize(
    "reward, message",
    [
        (np.where(np.arange(25) == 2, np.nan, 1.0), "reward contains non-finite values"),
        (np.where(np.arange(25) == 2, np.inf, 1.0), "reward contains non-finite values"),
        (np.ones(24), r"reward must have shape \(S,\) = \(25,\) or \(S, A\) = \(25, 5\)"),
    ],
)
def test_planners_and_scores_refuse_bad_rewards(tiny, reward, message):
    w = tiny[0]
    for fn in (dp.soft_value_iteration, dp.value_iteration):
        with pytest.raises(ValueError, match=message):
            fn(w.mdp, reward)
    with pytest.raises(ValueError, match="learned_" + message):
        dp.expected_value_difference(w.mdp, w.reward, reward)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["demo", "--demos", "-3"], "argument --demos: expected a positive integer; got '-3'"),
        (["demo", "--demos", "2.5"], "argument --demos: expected a positive integer; got '2.5'"),
        (["demo", "--size", "0"], "argument --size: expected a positive integer; got '0'"),
        (["demo", "--transfer", "-1"], "argument --transfer: expected an integer >= 0"),
        (["demo", "--steps", "0"], "argument --steps: expected a positive integer"),
        (["fit", "--out", "x", "--lr", "-1"], "argument --lr: expected a positive number"),
        (["fit", "--out", "x", "--determinism", "1.5"], r"argument --determinism: expected a probability in \[0, 1\]"),
        (["fit", "--out", "x", "--seed", "-2"], "argument --seed: expected an integer >= 0"),
        (["sweep", "--seeds", "0"], "argument --seeds: expected a positive integer"),
        (["sweep", "--part", "2/2"], r"argument --part: expected I/N with 0 <= I < N; got '2/2'"),
    ],
)  # fmt: skip
def test_command_line_refuses(capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert re.search(message, capsys.readouterr().err)


def test_a_programs_inducing_inputs_must_match_its_fitted_inducing_outputs(tiny):
    """W (or Z) computed from another world's features, beside a fitted V (or f)."""
    from numpyro.handlers import seed, substitute

    from dgpirl_ppl.models import latent_layer, observe_demonstrations, reward_gp

    w, X, _ = tiny

    def program(features, mdp, demos=None):
        F = np.asarray(features)
        observe_demonstrations(reward_gp(latent_layer(1, F, 2, W=F[::3]), Z=F[::4, :2]),
                               mdp, demos)  # fmt: skip

    fitted = {"V": np.zeros((2, 12)), "f": np.zeros(9)}  # fitted on 36 states
    with pytest.raises(ValueError, match="site 'V' holds 12 inducing outputs, but W has 9 .*"
                                         "the same points on every world"):  # fmt: skip
        seed(substitute(program, data=fitted), 0)(X, w.mdp)
    with pytest.raises(ValueError, match="site 'f' holds 9 inducing outputs, but Z has 7"):
        seed(substitute(program, data={**fitted, "V": np.zeros((2, 9))}), 0)(X, w.mdp)


@pytest.fixture(scope="module")
def fitted(tiny):
    """One short fit of each kind of predictor: DGP-IRL with the paper's guide (its compiled
    transfer program), an autoguide, and a baseline."""
    w, X, demos = tiny
    fits = {
        "dgpirl": run_method("dgpirl", X, w.mdp, demos, steps=2, warn=False),
        "maxent": run_method("maxent", X, w.mdp, demos, steps=2, warn=False),
        "mmp": run_method("mmp", X, w.mdp, demos, iterations=2, warn=False),
    }
    return X, fits


@pytest.mark.parametrize("method", ["dgpirl", "maxent", "mmp"])
@pytest.mark.parametrize(
    "change, message",
    [
        (lambda X: _with(X, 3, np.nan), "features contains non-finite values"),
        (lambda X: X[:0], r"features must have at least one row \(a state\)"),
        (lambda X: X + 0j, "features must be a real array; got dtype complex128"),
        (lambda X: "abc", "features must be a real array; got dtype <U3"),
    ],
    ids=["NaN", "no rows", "complex", "a string"],
)
def test_predict_refuses_bad_features_without_an_mdp(fitted, method, change, message):
    """Without an MDP to check against (the paper guide's compiled transfer program
    returned a NaN reward here once)."""
    X, fits = fitted
    with pytest.raises(ValueError, match=message):
        fits[method].predict(change(X))


def test_sample_refuses_a_non_integer_seed(fitted):
    with pytest.raises(ValueError, match="seed must be an integer; got 1.5"):
        fitted[1]["dgpirl"].sample(2, seed=1.5)


def test_demonstrations_refuse_what_int32_cannot_hold_and_take_whole_float_lengths():
    from dgpirl_ppl.mdp import Demonstrations

    with pytest.raises(
        ValueError, match=r"states must .* int32 range; got 4294967301 \(episode 0, step 1\)"
    ):
        Demonstrations(np.array([[0, 2**32 + 5]]), np.array([[1, 1]]))
    with pytest.raises(ValueError, match="actions must be non-negative .*got -2"):
        Demonstrations(np.array([[0, 1]]), np.array([[1, -2]]))
    d = Demonstrations(np.array([[0.0, np.nan]]), np.array([[1, 7]]), lengths=[1.0])
    assert d.lengths.tolist() == [1] and d.states.tolist() == [[0, 0]]  # padding is ignored
    with pytest.raises(TypeError, match="lengths must be integers"):
        Demonstrations(np.array([[0, 1]]), np.array([[1, 1]]), lengths=[1.5])


def test_sample_demonstrations_names_a_key_that_is_no_key(tiny):
    w = tiny[0]
    policy = np.full((25, 5), 0.2)
    with pytest.raises(TypeError, match=r"key must be a jax.random key .*got int"):
        dp.sample_demonstrations(0, w.mdp, policy, num=2, length=3)
    typed = dp.sample_demonstrations(jax.random.key(0), w.mdp, policy, num=2, length=3)
    raw = dp.sample_demonstrations(jax.random.PRNGKey(0), w.mdp, policy, num=2, length=3)
    assert typed.states.shape == raw.states.shape == (2, 3)


def test_from_dense_names_P():
    P = np.zeros((2, 1, 2))
    P[:, 0, 0] = 0.5
    with pytest.raises(
        ValueError, match=r"P rows must sum to 1 within 1e-06; row \(s=0, a=0\) sums to 0.5"
    ):
        dp.TabularMDP.from_dense(P)
    P[:, 0, 0], P[:, 0, 1] = 1.5, -0.5
    with pytest.raises(ValueError, match="P must be non-negative; found -0.5"):
        dp.TabularMDP.from_dense(P)
