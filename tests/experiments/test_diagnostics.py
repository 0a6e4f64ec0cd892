"""Fits that never fail silently: run_method's checks, and DGP-IRL on deterministic FrozenLake.

The checks need no true reward; each is tested against a value computed
another way (dense transition matrices, a hand-made trace). The end-to-end test
is the issue's case: FrozenLake 8x8 without slipping, tiles and a cell's row and
column as features, where DGP-IRL at the authors' reward prior learned a reward
whose greedy policy stops beside the absorbing goal, as far from it as a zero
reward gets, and nothing warned.
"""

from __future__ import annotations

import types
import warnings

import jax
import numpy as np
import pytest

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import (
    ConvergenceWarning,
    loss_still_falling,
    policy_agreement,
    recommended_options,
    run_method,
    run_method_batch,
    terminal_reach,
)
from dgpirl_ppl.experiments.diagnostics import absorbing_states, deterministic
from dgpirl_ppl.mdp import TabularMDP, gymnasium_reward
from dgpirl_ppl.models.deepgp import MIXED_REWARD_VARIANCE_FACTOR, mixed_features

gym = pytest.importorskip("gymnasium")


def frozen_lake(map_name: str, slippery: bool = False):
    """The problem of docs/your_environment.md: the MDP, its reward, tiles next to row and column, demonstrations."""
    env = gym.make("FrozenLake-v1", map_name=map_name, is_slippery=slippery)
    mdp = TabularMDP.from_gymnasium(env, discount=0.99)
    desc = env.unwrapped.desc
    tiles = np.stack([desc.reshape(-1) == t for t in (b"S", b"F", b"H", b"G")], 1)
    n = desc.shape[0]
    row, col = np.divmod(np.arange(n * n), n)
    X = np.column_stack([tiles, row / (n - 1), col / (n - 1)]).astype(float)
    r_true = gymnasium_reward(env)
    return env, mdp, X, r_true


@pytest.fixture(scope="module")
def lake4():
    env, mdp, X, r_true = frozen_lake("4x4")
    return mdp, X, r_true


def one_demo(states, actions):
    return dp.Demonstrations.from_episodes([states], [actions])


def test_absorbing_and_deterministic(lake4):
    mdp, _, _ = lake4
    # FrozenLake 4x4: holes 5, 7, 11, 12 and the goal 15 are terminal.
    assert np.flatnonzero(absorbing_states(mdp)).tolist() == [5, 7, 11, 12, 15]
    assert deterministic(mdp)
    slippery = TabularMDP.from_gymnasium(gym.make("FrozenLake-v1", is_slippery=True))
    assert not deterministic(slippery)


def test_terminal_reach_against_dense_powers(lake4):
    mdp, _, r_true = lake4
    # The shortest path 0 -> 15: down, down, right, down, right, right (LEFT 0 DOWN 1 RIGHT 2 UP 3).
    states, actions = [0, 4, 8, 9, 13, 14, 15], [1, 1, 2, 1, 2, 2, 0]
    demos = one_demo(states, actions)
    steps = 2 * len(states)
    P = np.asarray(mdp.to_dense(), np.float64)  # (S, A, S)
    chance = np.linalg.matrix_power(P.mean(1), steps)[0, 15]
    good = terminal_reach(mdp, r_true, demos)
    assert good["demos"] == 1 and good["ends"] == 1 and good["state"] == 15
    assert good["steps"] == steps
    assert good["reach"] == pytest.approx(1.0) and good["chance"] == pytest.approx(chance)
    assert 0 < chance < 0.1
    # The failure's shape: the largest reward beside the goal; the greedy policy bumps
    # the bottom wall at 14 forever.
    beside = np.zeros(16)
    beside[14] = 1.0
    bad = terminal_reach(mdp, beside, demos)
    assert bad["reach"] == 0.0 and bad["chance"] == pytest.approx(chance)
    # No demonstration ends in an absorbing state: nothing to say.
    short = one_demo(states[:3], actions[:3])
    assert terminal_reach(mdp, beside, short)["demos"] == 0


def test_terminal_reach_on_a_stochastic_mdp_counts_the_ends_chosen():
    """On a slippery map a demonstration's end is partly an accident: only the
    absorbing states where the demonstrations end at least twice as often as a
    uniform policy would (and at least twice) count."""
    _, mdp, _, r_true = frozen_lake("4x4", slippery=True)
    demos = one_demo([0, 4, 8, 12], [1, 1, 1, 1])  # one end, in the hole 12
    assert terminal_reach(mdp, r_true, demos)["demos"] == 0
    key = jax.random.PRNGKey(0)
    expert = dp.sample_demonstrations(key, mdp, dp.value_iteration(mdp, r_true).policy,
                                      num=32, length=20)  # fmt: skip
    good = terminal_reach(mdp, r_true, expert)
    assert good["state"] == 15 and good["reach"] > good["chance"]
    beside = np.zeros(16)
    beside[14] = 1.0  # the largest reward beside the goal
    bad = terminal_reach(mdp, beside, expert)
    assert bad["state"] == 15 and bad["demos"] == good["demos"] > 0
    assert bad["reach"] <= bad["chance"]  # the check fires
    uniform = dp.sample_demonstrations(key, mdp, np.full((16, 4), 0.25), num=32, length=20)
    assert terminal_reach(mdp, beside, uniform)["demos"] == 0  # ends by chance: no verdict


def test_logged_episodes_show_the_reach_check_where_they_ended(monkeypatch):
    """Episodes from record stop at the terminal state, which is not among their
    demonstrations: the demonstrations alone end nowhere absorbing, the episodes
    (or their ends) end in the goal, and run_method given the episodes checks
    with those ends and fits their demonstrations."""
    from dgpirl_ppl.experiments import methods
    from dgpirl_ppl.mdp.gymnasium import record

    env, mdp, X, r_true = frozen_lake("4x4")
    ep = record(env, dp.value_iteration(mdp, r_true).policy.argmax(-1), 3, max_steps=20, seed=0)
    assert ep.terminated.all() and (ep.ends == 15).all()
    beside = np.zeros(16)
    beside[14] = 1.0  # the largest reward beside the goal
    assert terminal_reach(mdp, beside, ep.demonstrations)["demos"] == 0  # invisible
    for given in (dict(demos=ep), dict(demos=ep.demonstrations, ends=ep.ends)):
        bad = terminal_reach(mdp, beside, given.pop("demos"), **given)
        assert bad["demos"] == 3 and bad["state"] == 15 and bad["reach"] <= bad["chance"]
    good = terminal_reach(mdp, r_true, ep)
    assert good["reach"] > good["chance"]
    truncated = record(env, np.zeros(16, int), 2, max_steps=3, seed=0)  # walks into the wall
    assert (truncated.ends == -1).all()
    with pytest.raises(ValueError, match="ends must be"):
        terminal_reach(mdp, beside, ep.demonstrations, ends=np.array([15, 15]))
    with pytest.raises(ValueError, match="ends must be states"):
        terminal_reach(mdp, beside, ep.demonstrations, ends=np.array([15, 15, 16]))

    seen = []
    monkeypatch.setattr(methods, "fit_checks", lambda rm, mdp, demos, ends=None: seen.append(ends))
    from_ep = run_method("mwal", X, mdp, ep, iterations=5)
    from_demos = run_method("mwal", X, mdp, ep.demonstrations, iterations=5, warn=False)
    np.testing.assert_array_equal(from_ep.reward, from_demos.reward)
    assert len(seen) == 1 and (seen[0] == 15).all()
    from dgpirl_ppl.experiments import batched

    monkeypatch.setattr(
        batched, "fit_checks", lambda rm, mdp, demos, ends=None, who=None: seen.append(ends)
    )
    (in_batch,) = run_method_batch("mwal", [(X, mdp, ep)], iterations=5)
    np.testing.assert_array_equal(in_batch.reward, from_demos.reward)
    assert len(seen) == 2 and (seen[1] == 15).all()


def test_run_method_batch_names_its_problems(lake4, monkeypatch):
    """Bad problems are refused as problems[i] before any fit, and each check's warning
    says which problem it is about."""
    from dgpirl_ppl.experiments import batched

    mdp, X, _ = lake4
    demos = one_demo([0, 4, 8, 9, 13, 14], [1, 1, 2, 1, 2, 2])
    with pytest.raises(ValueError, match="problems is empty"):
        run_method_batch("mwal", [])
    with pytest.raises(ValueError, match=r"problems\[0\] must be a \(features, mdp, demos\) "
                                         "triple; got a tuple of length 2"):  # fmt: skip
        run_method_batch("mwal", [(X, mdp)])
    with pytest.raises(ValueError, match=r"problems\[1\]: features has 5 rows but the MDP has 16"):
        run_method_batch("mwal", [(X, mdp, demos), (X[:5], mdp, demos)])
    with pytest.raises(TypeError, match=r"problems\[0\]: mdp must be a TabularMDP; got str"):
        run_method_batch("mwal", [(X, "lake", demos)])
    with pytest.raises(ValueError, match=r"problems\[0\]: demos visit state 20"):
        run_method_batch("mwal", [(X, mdp, one_demo([20], [0]))])
    seen = []
    monkeypatch.setattr(batched, "fit_checks", lambda *a, who=None, **k: seen.append(who))
    run_method_batch("mwal", [(X, mdp, demos)] * 2, iterations=2)
    assert seen == [
        "run_method_batch('mwal'), problems[0]",
        "run_method_batch('mwal'), problems[1]",
    ]


def test_the_checks_advice_leaves_out_state_action_features_a_fit_already_had(lake4):
    """A zero reward ties every action where the demonstrations go: the advice offers
    state-action features to a state reward only, and opens with ``who``."""
    from dgpirl_ppl.experiments.diagnostics import fit_checks
    from dgpirl_ppl.experiments.methods import RewardModel

    mdp, _, _ = lake4
    demos = one_demo([0, 4, 8, 9, 13, 14], [1, 1, 2, 1, 2, 2])
    for shape, offered in (((16,), True), ((16, 4), False)):
        rm = RewardModel("mwal", np.zeros(shape), 0.0)
        with pytest.warns(ConvergenceWarning) as caught:
            fit_checks(rm, mdp, demos, who="mine")
        text = " ".join(str(w.message) for w in caught)
        assert text.startswith("mine: ") and ("(S, A, F)" in text) == offered, text


def test_a_baselines_reward_has_no_posterior_to_sample(lake4):
    mdp, X, _ = lake4
    rm = run_method("mwal", X, mdp, one_demo([0, 4, 8], [1, 1, 2]), iterations=2, warn=False)
    with pytest.raises(ValueError, match="mwal: a baseline's reward is a point estimate, with no "
                                         r"posterior to sample; the probabilistic methods \(maxent"):  # fmt: skip
        rm.sample(2)


def test_policy_agreement(lake4):
    mdp, _, r_true = lake4
    states, actions = [0, 4, 8, 9, 13, 14, 15], [1, 1, 2, 1, 2, 2, 0]
    demos = one_demo(states, actions)
    truth = policy_agreement(mdp, r_true, demos)
    # Every step on the shortest path is optimal; the step in the absorbing goal
    # (every action alike) carries no information.
    assert truth["all_steps"] == 7 and truth["steps"] == 6
    assert truth["agreement"] == 1.0
    # chance: the mean over those states of (greedy actions) / 4, from the dense Q.
    q = np.asarray(dp.value_iteration(mdp, r_true).q)
    n_greedy = (q >= q.max(1, keepdims=True) - 1e-9).sum(1)
    assert truth["chance"] == pytest.approx(np.mean(n_greedy[states[:-1]] / 4))
    flat = policy_agreement(mdp, np.zeros(16), demos)
    assert flat["steps"] == 0 and np.isnan(flat["agreement"])


def _result(trace, converged=False, window=20):
    return types.SimpleNamespace(
        best_losses=np.asarray(trace, float), converged=converged, info={"window": window}
    )


def test_loss_still_falling():
    falling = np.linspace(200.0, 100.0, 120)  # 1% a window of 20 steps
    out = loss_still_falling(_result(falling))
    means = falling[-60:].reshape(3, 20).mean(1)
    assert out["steps"] == 120 and np.allclose(out["means"], means)
    assert out["fall"] == pytest.approx((means[1] - means[2]) / means[1])
    assert loss_still_falling(_result(falling, converged=True)) is None
    flat = 100.0 + 1e-5 * np.sin(np.arange(120))  # moving, not falling
    assert loss_still_falling(_result(flat)) is None
    slow = np.linspace(100.0 + 1e-3, 100.0, 120)  # falling by far less than 1e-3 relative
    assert loss_still_falling(_result(slow)) is None
    assert loss_still_falling(_result([3.0, 2.0])) is None  # too short to tell


def test_mixed_features_and_the_recommended_reward_prior(lake4):
    _, X, _ = lake4
    assert mixed_features(X)
    assert not mixed_features(X[:, :4])  # tiles alone: binary
    assert not mixed_features(dp.worlds.objectworld(size=4, seed=0).features)  # continuous
    assert (
        recommended_options("dgpirl", X)["reward_variance_factor"] == MIXED_REWARD_VARIANCE_FACTOR
    )
    assert "reward_variance_factor" not in recommended_options("dgpirl", X[:, 4:])
    with pytest.raises(ValueError, match="reward_variance_factor must be a positive number"):
        dp.models.deepgp.configure(X, None, reward_variance_factor=0.0)


@pytest.fixture(scope="module")
def lake8():
    """The issue's case: 32 demonstrations of 20 steps from the soft-optimal policy of 10 x
    the environment's reward, from the environment's start."""
    env, mdp, X, r_true = frozen_lake("8x8")
    policy = dp.soft_value_iteration(mdp, 10.0 * r_true).policy
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, policy, num=32, length=20)
    zero = float(dp.expected_value_difference(mdp, r_true, np.zeros(mdp.num_states)))
    return mdp, X, r_true, demos, zero


def _fit(problem, **options):
    mdp, X, r_true, demos, _ = problem
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        rm = run_method("dgpirl", X, mdp, demos, **options)
    checks = [w.message.check for w in caught if w.category is ConvergenceWarning]
    return float(dp.expected_value_difference(mdp, r_true, rm.reward)), checks, caught, rm


def test_dgpirl_learns_deterministic_frozen_lake(lake8):
    evd, checks, _, rm = _fit(lake8)
    zero = lake8[-1]
    assert zero > 0.5
    assert evd <= 0.05 * zero
    assert "reach" not in checks and "agreement" not in checks
    # The soft expert of 10 x the reward: of the two reward priors, the tight one bounds better.
    assert _kept_the_lower_bound(rm.options) == "0.001 from prior"
    loss = rm.fit.final_losses[rm.fit.best_restart]
    assert loss == pytest.approx(rm.options["reward_prior_losses"]["0.001 from prior"])


def test_the_authors_reward_prior_fails_there_and_says_so(lake8):
    evd, checks, caught, rm = _fit(lake8, reward_variance_factor=1.0)
    assert "reward_prior_losses" not in rm.options  # the prior's scale given: nothing chosen
    assert evd == pytest.approx(lake8[-1], rel=1e-6)  # the zero reward's: the failure
    assert "reach" in checks
    reach = next(w for w in caught if getattr(w.message, "check", "") == "reach")
    assert "absorbing" in str(reach.message) and "try" in str(reach.message)
    assert reach.filename == __file__  # the warning points at the caller's line
    # warn=False: no checks run.
    mdp, X, _, demos, _ = lake8
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        run_method("dgpirl", X, mdp, demos, steps=5, reward_variance_factor=1.0, warn=False)
    with pytest.raises(TypeError, match="warn must be True or False"):
        run_method("maxent", X, mdp, demos, warn="yes")


def _optimal_expert_problem(slippery: bool):
    """32 demonstrations of 20 steps from the optimal (greedy) policy of the environment's reward."""
    env, mdp, X, r_true = frozen_lake("8x8", slippery)
    policy = dp.value_iteration(mdp, r_true).policy
    demos = dp.sample_demonstrations(jax.random.PRNGKey(0), mdp, policy, num=32, length=20)
    zero = float(dp.expected_value_difference(mdp, r_true, np.zeros(mdp.num_states)))
    return mdp, X, r_true, demos, zero


def _kept_the_lower_bound(options):
    losses = options["reward_prior_losses"]
    assert list(losses) == ["0.001 from prior", "1 from maxent"]
    chosen = min(losses, key=losses.get)
    assert options["reward_variance_factor"] == float(chosen.split()[0])
    return chosen


def test_an_optimal_expert_chooses_the_authors_prior_from_maxents_start():
    # Beside the soft expert above: the authors' prior, started at MaxEnt's reward,
    # bounds better and its greedy policy reaches the goal.
    mdp, X, r_true, demos, zero = _optimal_expert_problem(slippery=False)
    rm = run_method("dgpirl", X, mdp, demos, warn=False)
    assert _kept_the_lower_bound(rm.options) == "1 from maxent"
    assert float(dp.expected_value_difference(mdp, r_true, rm.reward)) <= 0.05 * zero


@pytest.mark.slow
def test_dgpirl_learns_slippery_frozen_lake_from_an_optimal_expert():
    # Issue 42's silent failure: at the tight prior alone DGP-IRL scored the zero reward's EVD
    # (0.4146) without a warning; the prior chosen by the bound reaches the goal as MaxEnt does.
    mdp, X, r_true, demos, zero = _optimal_expert_problem(slippery=True)
    rm = run_method("dgpirl", X, mdp, demos, warn=False)
    assert _kept_the_lower_bound(rm.options) == "1 from maxent"
    assert float(dp.expected_value_difference(mdp, r_true, rm.reward)) <= 0.05 * zero


@pytest.mark.slow
def test_a_batch_chooses_each_problems_reward_prior_by_the_bound(lake8):
    # run_method_batch makes run_method's choice, problem by problem: the soft expert
    # keeps the tight prior, the optimal one the authors' from MaxEnt's start.
    soft, optimal = lake8, _optimal_expert_problem(slippery=False)
    fitted = run_method_batch("dgpirl", [(p[1], p[0], p[3]) for p in (soft, optimal)], warn=False)
    for problem, rm, kept in zip(
        (soft, optimal), fitted, ("0.001 from prior", "1 from maxent"), strict=True
    ):
        mdp, _, r_true, _, zero = problem
        assert _kept_the_lower_bound(rm.options) == kept
        assert float(dp.expected_value_difference(mdp, r_true, rm.reward)) <= 0.05 * zero
        assert rm.seconds > 0


def test_a_batch_fits_both_reward_priors_as_run_method_does(lake4):
    mdp, X, r_true = lake4
    optimal = dp.value_iteration(mdp, r_true).policy
    problems = [
        (X, mdp, dp.sample_demonstrations(jax.random.PRNGKey(k), mdp, optimal, num=8, length=8))
        for k in (0, 1)
    ]
    fitted = run_method_batch("dgpirl", problems, steps=40, warn=False)
    for (features, _, demos), rm in zip(problems, fitted, strict=True):
        alone = run_method("dgpirl", features, mdp, demos, steps=40, warn=False)
        chosen = _kept_the_lower_bound(rm.options)
        assert chosen == _kept_the_lower_bound(alone.options)
        # equal up to the batch's roundoff, which 40 steps of DGP-IRL amplify: started
        # from MaxEnt's reward (cold, or warm-started, 4e-9 apart) the second candidate's
        # losses were 46.41 and 45.96, and a batch and its lone fits 3.5e-6 apart
        for name, loss in alone.options["reward_prior_losses"].items():
            assert rm.options["reward_prior_losses"][name] == pytest.approx(loss, rel=1e-4)
