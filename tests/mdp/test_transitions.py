"""TabularMDP.from_transitions: the smoothing rule, convergence, and the errors."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import dgpirl_ppl as dp
from dgpirl_ppl.worlds.grid import grid_transitions

S, A = 9, 5  # a 3x3 stochastic grid


@pytest.fixture(scope="module")
def grid():
    succ, probs = grid_transitions(3, determinism=0.7)
    return dp.TabularMDP(succ, probs, 0.9), np.asarray(dp.TabularMDP(succ, probs, 0.9).to_dense())


def _sample(P, n, rng, pairs=None):
    """``n`` transitions from uniformly drawn (s, a) pairs (or from ``pairs``, (M, 2))."""
    if pairs is None:
        s, a = rng.integers(0, S, n), rng.integers(0, A, n)
    else:
        s, a = pairs[rng.integers(0, len(pairs), n)].T
    cdf = P[s, a].cumsum(-1)
    s2 = np.minimum((rng.random(n)[:, None] >= cdf).sum(-1), P.shape[0] - 1)
    return s, a, s2


@pytest.mark.parametrize("n", [2_000, 200_000])
def test_estimate_converges_to_the_true_model(grid, n):
    """Each entry lies within 5 binomial sigmas of the truth plus the prior's bias bound
    ``prior m / n(s, a)``; with 200k transitions (about 4400 per pair) that is < 0.04."""
    _, P = grid
    s, a, s2 = _sample(P, n, np.random.default_rng(n))
    est = dp.TabularMDP.from_transitions(s, a, s2, S, A, discount=0.9)
    E = np.asarray(est.to_dense())
    assert_allclose(E.sum(-1), 1.0, atol=1e-12)
    visits = np.zeros((S, A))
    np.add.at(visits, (s, a), 1)
    assert visits.min() > 0  # every pair visited at both sizes
    observed = np.zeros((S, A, S), bool)
    observed[s, a, s2] = True
    m = observed.sum(-1, keepdims=True)
    sd = np.sqrt(P * (1 - P) / visits[..., None])
    bias = 1.0 * m / visits[..., None]
    assert np.all(np.abs(E - P) <= 5 * sd + bias + 1e-12)
    assert np.all(E[P == 0] == 0)  # no mass where the true model has none
    assert est.num_successors == 5  # the most distinct successors of a pair (centre state)
    if n == 200_000:
        assert np.abs(E - P).max() < 0.04
    # prior=0: exactly the empirical frequencies.
    mle = dp.TabularMDP.from_transitions(s, a, s2, S, A, discount=0.9, prior=0.0)
    counts = np.zeros((S, A, S))
    np.add.at(counts, (s, a, s2), 1)
    assert_allclose(np.asarray(mle.to_dense()), counts / visits[..., None], atol=1e-15)


def test_the_smoothing_rule_by_hand():
    # (0, 1) -> 1 twice, -> 2 once; (1, 0) -> 0 once; everything else unvisited.
    s, a, s2 = [0, 0, 0, 1], [1, 1, 1, 0], [1, 2, 1, 0]
    mdp = dp.TabularMDP.from_transitions(s, a, s2, 3, 2, discount=0.5, prior=0.5)
    assert mdp.num_successors == 2 and mdp.discount == 0.5 and mdp.start is None
    P = np.asarray(mdp.to_dense())
    assert_allclose(P[0, 1], [0, 2.5 / 4, 1.5 / 4])  # (N + prior) / (n + prior m), m = 2
    assert_allclose(P[1, 0], [1, 0, 0])  # one successor seen: certain
    for sa in [(0, 0), (1, 1), (2, 0), (2, 1)]:  # unvisited: stay put
        assert_allclose(P[sa], np.eye(3)[sa[0]])
    # Successor lists in increasing state order, padded with zero-probability self-loops.
    assert_array_equal(mdp.successors[0, 1], [1, 2])
    assert_array_equal(mdp.successors[1, 0], [0, 1])
    assert_allclose(mdp.probs[1, 0], [1, 0])


def test_unvisited_pairs_stay_put(grid):
    """Pairs never tried (action 4 anywhere, and state 8 entirely) become self-loops."""
    _, P = grid
    pairs = np.array([(s, a) for s in range(8) for a in range(4)])
    s, a, s2 = _sample(P, 20_000, np.random.default_rng(1), pairs)
    mdp = dp.TabularMDP.from_transitions(s, a, s2, S, A, discount=0.9)
    E = np.asarray(mdp.to_dense())
    for st in range(S):
        assert_allclose(E[st, 4], np.eye(S)[st])
    assert_allclose(E[8], np.broadcast_to(np.eye(S)[8], (A, S)))
    assert 8 in s2  # entered, never left
    # The visited pairs (625 visits each on average) within 5 sigmas plus the prior's bias.
    visits = np.zeros((S, A))
    np.add.at(visits, (s, a), 1)
    n = visits[:8, :4, None]
    sd = np.sqrt(P[:8, :4] * (1 - P[:8, :4]) / n)
    assert np.all(np.abs(E[:8, :4] - P[:8, :4]) <= 5 * sd + 5 / n)


def test_episodes_and_the_empirical_start(grid):
    _, P = grid
    rng = np.random.default_rng(2)
    episodes = []
    for _ in range(40):
        T = int(rng.integers(1, 6))
        s = [int(rng.choice([0, 4], p=[0.75, 0.25]))]
        acts = rng.integers(0, A, T)
        for t in range(T):
            s.append(int(rng.choice(S, p=P[s[-1], acts[t]])))
        episodes.append((np.array(s[:-1]), acts, np.array(s[1:])))
    states, actions, nexts = (list(x) for x in zip(*episodes, strict=True))
    mdp = dp.TabularMDP.from_transitions(
        states, actions, nexts, S, A, discount=0.9, start="empirical"
    )
    first = np.array([e[0] for e in states])
    assert_allclose(mdp.start, np.bincount(first, minlength=S) / 40)
    assert set(np.flatnonzero(np.asarray(mdp.start))) <= {0, 4}
    flat = dp.TabularMDP.from_transitions(
        np.concatenate(states),
        np.concatenate(actions),
        np.concatenate(nexts),
        S,
        A,
        discount=0.9,
    )
    assert_allclose(np.asarray(flat.to_dense()), np.asarray(mdp.to_dense()), atol=1e-15)
    given = dp.TabularMDP.from_transitions(
        states, actions, nexts, S, A, discount=0.9, start=np.full(S, 1 / S)
    )
    assert_allclose(given.start, 1 / S)


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        (([0, 9], [0, 0], [1, 1]), {}, r"states\[1\] = 9 lies outside \[0, 9\) \(num_states = 9\)"),
        (([0, 1], [0, 5], [1, 1]), {}, r"actions\[1\] = 5 lies outside \[0, 5\) \(num_actions"),
        (([0, 1], [0, 0], [1, 10]), {}, r"next_states\[1\] = 10 lies outside \[0, 9\)"),
        (([[0], [1, 12]], [[0], [0, 0]], [[1], [1, 1]]), {}, r"states\[1\]\[1\] = 12 lies"),
        (([0, 1], [0], [1, 1]), {}, "actions has 1 entries but states has 2"),
        (([0, 1], [0, 0], [1]), {}, "next_states has 1 entries but states has 2"),
        (([[0, 1]], [[0, 0]], [[1]]), {}, r"next_states\[0\] has 1 steps but states\[0\] has 2"),
        (([[0, 1]], [[0, 0], [1]], [[1, 1]]), {}, "actions has 2 episodes but states has 1"),
        (
            ([[0, 1]], [0, 0], [[1, 1]]),
            {},
            "must all be 1-d arrays of transitions or all sequences of episodes",
        ),
        (([], [], []), {}, "states holds no episodes"),
        ((np.zeros(0, int),) * 3, {}, "states holds no transitions"),
        (([0, -1], [0, 0], [1, 1]), {}, r"states holds a negative entry -1 at step 1"),
        (([0, 0.5], [0, 0], [1, 1]), {}, r"states holds a non-integer entry 0.5"),
        (([0], [0], [1]), {"start": "empirical"}, "start='empirical' needs episodes"),
        (([0], [0], [1]), {"start": "first"}, "start must be None, 'empirical' or an"),
        (([0], [0], [1]), {"start": np.ones(9)}, "start must sum to 1 within 1e-08"),
        (([0], [0], [1]), {"prior": -1.0}, "prior must be a finite number >= 0"),
        (([0], [0], [1]), {"prior": np.inf}, "prior must be a finite number >= 0"),
        (([0], [0], [1]), {"num_states": 0}, "num_states must be a positive integer"),
        (([0], [0], [1]), {"num_actions": 2.5}, "num_actions must be a positive integer"),
        (([0], [0], [1]), {"discount": 1.0}, r"discount must lie in \[0, 1\)"),
    ],
)
def test_errors(args, kwargs, match):
    kw = {"num_states": S, "num_actions": A, "discount": 0.9, **kwargs}
    with pytest.raises(ValueError, match=match):
        dp.TabularMDP.from_transitions(*args, **kw)
