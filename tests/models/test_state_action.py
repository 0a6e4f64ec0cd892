"""State-action rewards: (S, A, F) features give an (S, A) reward (issue 42).

The world (:func:`tiny_world`) has a state-action preference no state reward
can express: from the start both actions lead to the same next state, but
the expert prefers action 1 (action 0 costs 3). Under any state reward the two
actions' Q values are identical, so the greedy planner takes action 0 there
(ties go to the first action) and pays for it; a state-action reward learns
the preference.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose
from numpyro import handlers

import dgpirl_ppl as dp
from dgpirl_ppl import models
from dgpirl_ppl.experiments import run_method
from dgpirl_ppl.gp.inducing import demonstrated_pairs, select_inducing_pairs
from dgpirl_ppl.inference import predict_reward
from dgpirl_ppl.models.setup import default_num_inducing

S, A = 4, 2


def tiny_world(num=32, length=8, seed=0):
    """(mdp, true (S, A) reward, demos, state features (S, S), state-action features (S, A, S*A)).

    State 0 (the start): both actions go to state 1, action 0 costs 3. State 1:
    action 0 to state 2, action 1 to state 3, where every action earns 3.
    States 2 and 3 return to the start. Demonstrations: the soft-optimal
    policy of the true reward.
    """
    P = np.zeros((S, A, S))
    P[0, :, 1] = 1.0
    P[1, 0, 2] = P[1, 1, 3] = 1.0
    P[2, :, 0] = P[3, :, 0] = 1.0
    mdp = dp.mdp.TabularMDP.from_dense(P, 0.9, start=np.eye(S)[0])
    r_true = np.zeros((S, A))
    r_true[0, 0], r_true[3] = -3.0, 3.0
    policy = dp.mdp.soft_value_iteration(mdp, jnp.asarray(r_true)).policy
    demos = dp.mdp.sample_demonstrations(jax.random.PRNGKey(seed), mdp, policy, num, length)
    return mdp, r_true, demos, np.eye(S), np.eye(S * A).reshape(S, A, S * A)


def brute_force_log_likelihood(P, discount, reward, states, actions):
    """sum over steps of Q(s, a) - V(s) by plain soft value iteration, in numpy."""
    V = np.zeros(P.shape[0])
    for _ in range(5000):
        Q = reward + discount * P @ V
        V_new = np.log(np.exp(Q).sum(1))
        if np.max(np.abs(V_new - V)) < 1e-13:
            break
        V = V_new
    Q = reward + discount * P @ V_new
    return float(np.sum(Q[states, actions] - V_new[states]))


def best_state_reward_evd(mdp, r_true):
    """The smallest EVD of any deterministic policy taking action 0 at the start
    (what every state reward's greedy plan does there): a lower bound on a state
    model's EVD, by enumerating the policies."""
    best_value = -np.inf
    for acts in itertools.product(range(A), repeat=S - 1):
        policy = np.eye(A)[np.array((0, *acts))]
        best_value = max(best_value, float(dp.mdp.policy_return(mdp, policy, r_true)))
    optimal = dp.mdp.value_score(mdp, r_true, r_true).optimal
    return float(optimal) - best_value


@pytest.fixture(scope="module")
def world():
    return tiny_world()


def _trace(model, *args, **kwargs):
    with handlers.seed(rng_seed=0):
        return handlers.trace(model).get_trace(*args, **kwargs)


# -- numerics --------------------------------------------------------------------------
def test_maxent_likelihood_of_a_state_action_reward_is_the_brute_force_one(world):
    mdp, r_true, demos, _, X_sa = world
    P = np.asarray(mdp.to_dense())
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    rng = np.random.default_rng(1)
    for reward in (r_true, rng.normal(size=(S, A))):
        want = brute_force_log_likelihood(P, mdp.discount, reward, states, actions)
        got = dp.maxent_log_likelihood(mdp, jnp.asarray(reward), demos)
        assert_allclose(float(got), want, rtol=1e-10)
        # maxent on one-hot pair features at w = vec(reward): that reward, that likelihood
        tr = _trace(
            handlers.substitute(models.maxent, data={"w": jnp.asarray(reward.reshape(-1))}),
            X_sa, mdp, demos,
        )  # fmt: skip
        assert tr["reward"]["value"].shape == (S, A)
        assert_allclose(np.asarray(tr["reward"]["value"]), reward, atol=1e-14)
        ll = tr["demos"]["fn"].log_prob(tr["demos"]["value"]).sum()
        assert_allclose(float(ll), want, rtol=1e-10)


def test_state_features_repeated_per_action_give_the_state_reward(world):
    mdp, _, demos, X_s, _ = world
    X = np.random.default_rng(0).normal(size=(S, 3))
    w = {"w": jnp.asarray([0.3, -1.2, 0.5])}
    state = _trace(handlers.substitute(models.maxent, data=w), X, mdp, demos)
    pairs = _trace(
        handlers.substitute(models.maxent, data=w), np.repeat(X[:, None], A, 1), mdp, demos
    )
    r = np.asarray(state["reward"]["value"])
    assert_allclose(np.asarray(pairs["reward"]["value"]), np.repeat(r[:, None], A, 1))
    lp = [t["demos"]["fn"].log_prob(t["demos"]["value"]).sum() for t in (state, pairs)]
    assert_allclose(float(lp[1]), float(lp[0]), rtol=1e-12)


# -- shapes ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "model, options",
    [
        (models.maxent, {}),
        (models.gpirl, {"hyperparameters": "toolkit"}),
        (models.gpirl, {"hyperparameters": "data"}),
        (models.dgpirl, {"layers": (2,), "input_connected": True}),
    ],
    ids=["maxent", "gpirl-toolkit", "gpirl-data", "dgpirl"],
)
def test_state_action_features_give_a_state_action_reward(world, model, options):
    mdp, _, demos, _, X_sa = world
    tr = _trace(model, X_sa, mdp, demos, **options)
    assert tr["reward"]["value"].shape == (S, A)
    assert tr["demos"]["value"].shape == (demos.num, demos.length, 2)
    if model is models.dgpirl:
        # the per-point sites live on the S * A state-action points, in the plate "states"
        for name in ("B", "D"):
            assert tr[name]["value"].shape == (S * A, 2)
        assert tr["states"]["args"] == (S * A, None)
    # with mdp=None, the reward alone (how a reward is predicted)
    assert _trace(model, X_sa, None, None, **options)["reward"]["value"].shape == (S, A)


def test_a_users_blocks_program_takes_state_action_features(world):
    mdp, _, demos, _, X_sa = world

    def my_model(features, mdp, demos=None):
        idx = models.inducing_states(features, demos)
        D = models.latent_layer(1, features, 3, inducing=idx)
        r = models.reward_gp(jnp.concatenate([D, features], -1), inducing=idx)
        assert D.shape == (S, A, 3) and r.shape == (S, A)
        models.observe_demonstrations(r, mdp, demos)

    tr = _trace(my_model, X_sa, mdp, demos)
    assert tr["reward"]["value"].shape == (S, A)
    assert tr["D"]["value"].shape == (S * A, 3)
    assert models.structure_of(my_model, X_sa, mdp, demos).deep_gp


def test_inducing_pairs_are_the_demonstrated_pairs_topped_up(world):
    mdp, _, demos, _, X_sa = world
    st, ac = np.asarray(demos.states)[:2, :3], np.asarray(demos.actions)[:2, :3]
    few = dp.mdp.Demonstrations(st, ac, lengths=np.array([3, 2]))  # a padded last step
    pairs = np.unique(demonstrated_pairs(few, A))
    assert set(pairs) == set(st[0] * A + ac[0]) | set(st[1, :2] * A + ac[1, :2])
    num = len(pairs) + 2
    idx = np.asarray(models.inducing_states(X_sa, few, num=num, seed=3))
    assert len(idx) == num and set(pairs) <= set(idx) and idx.max() < S * A
    assert_allclose(idx, select_inducing_pairs(3, X_sa, few, num))
    # every demonstrated pair is kept; the default count is min(64 * A, S * A): 64 states' pairs
    default = np.asarray(models.inducing_states(X_sa, demos))
    assert set(np.unique(demonstrated_pairs(demos, A))) <= set(default)
    assert len(default) == S * A
    assert default_num_inducing(np.zeros((48, 4, 3))) == 192
    assert default_num_inducing(np.zeros((200, 4, 3))) == 256
    assert default_num_inducing(np.zeros((200, 3))) == default_num_inducing(np.zeros((64, 3))) == 64
    with pytest.raises(ValueError, match=r"inducing must index state-action pairs in \[0, 8\)"):
        models.inducing_states(X_sa, demos, inducing=np.array([0, 8]))
    with pytest.raises(ValueError, match="more inducing points than the 8 state-action pairs"):
        _trace(models.dgpirl, X_sa, mdp, demos, num_inducing=9)


def test_state_action_features_are_checked(world):
    mdp, _, demos, X_s, X_sa = world
    with pytest.raises(ValueError, match="features has 3 actions per state .* MDP has 2 actions"):
        _trace(models.maxent, np.zeros((S, 3, 5)), mdp, demos)
    with pytest.raises(ValueError, match=r"features must have shape \(S, F\) .* or \(S, A, F\)"):
        _trace(models.dgpirl, np.zeros((S, A, 2, 2)), mdp, demos)
    with pytest.raises(ValueError, match="features has 3 rows but the MDP has 4 states"):
        _trace(models.gpirl, X_sa[:3], mdp, demos)


# -- recovery and transfer ---------------------------------------------------------------
@pytest.fixture(scope="module")
def fits(world):
    mdp, _, demos, X_s, X_sa = world
    return {
        "maxent-state": run_method("maxent", X_s, mdp, demos, steps=200),
        "maxent": run_method("maxent", X_sa, mdp, demos, steps=200),
        "gpirl": run_method("gpirl", X_sa, mdp, demos, restarts=2),
        "dgpirl": run_method("dgpirl", X_sa, mdp, demos, steps=200),
    }


def test_a_state_action_model_recovers_the_preference(world, fits):
    mdp, r_true, demos, _, _ = world
    zero = float(dp.mdp.expected_value_difference(mdp, r_true, np.zeros(S)))
    bound = best_state_reward_evd(mdp, r_true)  # every state reward's EVD is at least this
    state = float(dp.mdp.expected_value_difference(mdp, r_true, fits["maxent-state"].reward))
    assert 0 < bound <= state + 1e-9 < zero
    expert = np.argmax(r_true[0])  # 1: at the start the expert avoids the cost
    for name in ("maxent", "gpirl", "dgpirl"):
        r = fits[name].reward
        assert r.shape == (S, A), name
        assert np.argmax(r[0]) == expert, name
        greedy = dp.mdp.value_iteration(mdp, jnp.asarray(r)).policy
        assert np.argmax(greedy[0]) == expert, name
        evd = float(dp.mdp.expected_value_difference(mdp, r_true, r))
        assert evd < 0.1 * bound, (name, evd, bound)


@pytest.mark.parametrize("name", ["maxent", "gpirl", "dgpirl"])
def test_a_state_action_fit_transfers_to_state_action_features(world, fits, name):
    mdp, _, _, X_s, X_sa = world
    rm = fits[name]
    new = X_sa[[2, 0, 1]]  # three states of a new world, the same pair features
    got = rm.predict(new)
    assert got.shape == (3, A)
    assert_allclose(got, rm.reward[[2, 0, 1]], rtol=1e-6, atol=1e-8)
    direct = np.asarray(predict_reward(rm.fit, new))
    assert_allclose(direct, got, rtol=1e-6, atol=1e-8)
    msg = r"features must have shape \(S', A, F\) = \(S', 2, 8\)"
    with pytest.raises(ValueError, match=msg + ".*got state features of shape"):
        rm.predict(X_sa[:3, 0])  # (S', F)
    with pytest.raises(ValueError, match=msg):
        rm.predict(np.zeros((3, 3, 8)))  # another A
    with pytest.raises(ValueError, match=msg):
        predict_reward(rm.fit, np.zeros((3, 2, 7)))  # another F
    with pytest.raises(ValueError, match=msg):
        rm.sample(2, features=X_sa[:3, 0])
    with pytest.raises(ValueError, match="features has 3 rows but the MDP has 4 states"):
        rm.predict(new, mdp)


def test_a_state_fit_refuses_state_action_features(world, fits):
    _, _, _, X_s, _ = world
    rm = fits["maxent-state"]
    assert rm.predict(X_s[:2]).shape == (2,)
    with pytest.raises(ValueError, match=r"features must have shape \(S', F\) = \(S', 4\)"):
        rm.predict(np.repeat(X_s[:, None], A, 1))
