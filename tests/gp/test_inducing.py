"""Tests for dgpirl_ppl.gp.inducing."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from dgpirl_ppl.gp import select_inducing

S = 100


@pytest.fixture
def X():
    return np.random.default_rng(0).normal(size=(S, 3))


@pytest.fixture
def demos():
    # (N, T) visited states with repeats
    return np.array([[3, 4, 4, 5], [10, 11, 3, 3], [50, 51, 52, 52]])


def _assert_valid(idx, count):
    assert idx.dtype == np.int64
    assert idx.shape == (count,)
    assert len(np.unique(idx)) == count
    assert_array_equal(idx, np.sort(idx))
    assert idx.min() >= 0 and idx.max() < S


def test_examplesplus_contains_every_demonstrated_state(X, demos):
    idx = select_inducing(0, X, demos, 20)
    _assert_valid(idx, 20)
    assert set(np.unique(demos)) <= set(idx.tolist())


def test_examplesplus_is_deterministic_per_seed(X, demos):
    a = select_inducing(7, X, demos, 30)
    assert_array_equal(a, select_inducing(7, X, demos, 30))
    assert not np.array_equal(a, select_inducing(8, X, demos, 30))
    # a jax key and a numpy Generator work too, deterministically
    k = jax.random.PRNGKey(3)
    assert_array_equal(select_inducing(k, X, demos, 30), select_inducing(k, X, demos, 30))
    tk = jax.random.key(3)
    assert_array_equal(select_inducing(tk, X, demos, 30), select_inducing(tk, X, demos, 30))
    g1 = select_inducing(np.random.default_rng(5), X, demos, 30)
    assert_array_equal(g1, select_inducing(np.random.default_rng(5), X, demos, 30))


def test_examplesplus_overflow_options(X, demos):
    distinct = np.unique(demos)  # 10 distinct states
    kept = select_inducing(0, X, demos, 4)
    assert_array_equal(kept, distinct)  # the toolkit keeps them all: K grows
    capped = select_inducing(0, X, demos, 4, overflow="random")
    _assert_valid(capped, 4)
    assert set(capped.tolist()) <= set(distinct.tolist())
    visits = select_inducing(0, X, demos, 3, overflow="visits")
    # counts: 3 -> 3, 4 -> 2, 52 -> 2; the rest once
    assert_array_equal(visits, [3, 4, 52])
    exact = select_inducing(0, X, demos, distinct.size, overflow="random")
    assert_array_equal(exact, distinct)


def test_examplesplus_reads_demonstration_objects_and_ignores_padding(X):
    states = np.array([[1, 2, 0, 0], [7, 8, 9, 0]])
    obj = SimpleNamespace(states=states, lengths=np.array([2, 3]))
    # padded zeros are not visited states: exactly the five real ones are kept
    assert_array_equal(select_inducing(0, X, obj, 3), [1, 2, 7, 8, 9])
    assert_array_equal(select_inducing(0, X, obj, 5), [1, 2, 7, 8, 9])
    no_lengths = SimpleNamespace(states=states)
    assert 0 in select_inducing(0, X, no_lengths, 6)


def test_examplesplus_without_demonstrations_is_random(X):
    idx = select_inducing(0, X, None, 12)
    _assert_valid(idx, 12)
    _assert_valid(select_inducing(0, X, np.zeros((0,), int), 12), 12)


def test_random_method(X, demos):
    idx = select_inducing(1, X, demos, 25, method="random")
    _assert_valid(idx, 25)
    assert_array_equal(idx, select_inducing(1, X, None, 25, method="random"))
    _assert_valid(select_inducing(1, X, None, S, method="random"), S)


def test_kmeans_picks_one_state_per_cluster():
    rng = np.random.default_rng(2)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    X = np.concatenate([c + 0.1 * rng.normal(size=(25, 2)) for c in centres])
    idx = select_inducing(0, X, None, 4, method="kmeans")
    assert idx.shape == (4,) and len(np.unique(idx)) == 4
    assert sorted(set((idx // 25).tolist())) == [0, 1, 2, 3]
    assert_array_equal(idx, select_inducing(0, X, None, 4, method="kmeans"))


def test_kmeans_distinct_even_with_duplicate_features():
    X = np.repeat(np.eye(3), 10, axis=0)  # 30 states, 3 distinct feature rows
    idx = select_inducing(0, X, None, 8, method="kmeans", kmeans_iterations=5)
    assert idx.shape == (8,) and len(np.unique(idx)) == 8


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"num": 0}, ValueError, "num must be between 1 and the number of states"),
        ({"num": S + 1}, ValueError, r"num must be between 1 and the number of states \(100\)"),
        ({"num": 2.5}, TypeError, "num must be an int"),
        ({"num": 5, "method": "grid"}, ValueError, "method must be one of"),
        ({"num": 5, "overflow": "drop"}, ValueError, "overflow must be one of"),
        ({"num": 5, "demo_states": [3, S]}, ValueError, r"demo_states must be state indices"),
        ({"num": 5, "demo_states": [-1, 2]}, ValueError, r"demo_states must be state indices"),
        ({"num": 5, "demo_states": [1.5]}, ValueError, "demo_states must hold integer"),
    ],
)
def test_validation_errors_name_the_argument(X, kwargs, exc, match):
    demo_states = kwargs.pop("demo_states", None)
    with pytest.raises(exc, match=match):
        select_inducing(0, X, demo_states, **kwargs)


def test_bad_inputs_and_keys(X):
    with pytest.raises(ValueError, match="X must be a 2-d"):
        select_inducing(0, X[:, 0], None, 3)
    with pytest.raises(TypeError, match="key must be"):
        select_inducing("seed", X, None, 3)
    with pytest.raises(ValueError, match="key must be a non-negative seed"):
        select_inducing(-1, X, None, 3)
