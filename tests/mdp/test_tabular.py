"""TabularMDP: construction, validation, pytree behaviour."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

import dgpirl_ppl as dp

from .reference import dense, random_mdp


def test_from_dense_round_trip():
    succ, probs = random_mdp(0, S=7, A=3, K=4)
    P = dense(succ, probs)
    mdp = dp.TabularMDP.from_dense(P, discount=0.8)
    assert mdp.num_states == 7 and mdp.num_actions == 3
    assert mdp.num_successors <= 4
    assert_allclose(np.asarray(mdp.to_dense()), P, atol=1e-15)
    assert_allclose(np.asarray(dp.TabularMDP(succ, probs, 0.8).to_dense()), P, atol=1e-15)


def test_pytree_through_jit_and_vmap():
    succ, probs = random_mdp(1, S=5, A=2, K=3)
    mdp = dp.TabularMDP(succ, probs, discount=0.9)
    leaves, treedef = jax.tree_util.tree_flatten(mdp)
    assert len(leaves) == 3  # successors, probs and the predecessor index
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    assert back.discount == 0.9 and back.num_states == 5
    bare = mdp.without_predecessors()
    assert bare.predecessors is None and bare.successors is mdp.successors

    @jax.jit
    def total(m):
        return m.probs.sum()

    assert_allclose(total(mdp), 10.0)
    stacked = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), mdp)
    out = jax.vmap(lambda m, r: dp.soft_value_iteration(m, r).v)(stacked, jnp.ones((2, 5)))
    assert out.shape == (2, 5)
    assert_allclose(out[0], out[1])


def _grid():
    succ, probs = random_mdp(2, S=4, A=2, K=2)
    return succ, probs


@pytest.mark.parametrize(
    "succ_fn, probs_fn, discount, exc, match",
    [
        (lambda s: s[0], lambda p: p, 0.9, ValueError, r"successors must have rank 3"),
        (lambda s: s, lambda p: p[0], 0.9, ValueError, r"probs must have rank 3"),
        (lambda s: s, lambda p: p[:, :, :1], 0.9, ValueError, r"same shape"),
        (lambda s: s + 4, lambda p: p, 0.9, ValueError, r"successors must lie in \[0, 4\)"),
        (lambda s: s - 1 - s, lambda p: p, 0.9, ValueError, r"successors must lie in \[0, 4\)"),
        (lambda s: s + 0.5, lambda p: p, 0.9, ValueError, r"non-integers"),
        (lambda s: s.astype(bool), lambda p: p, 0.9, TypeError, r"successors must be an integer"),
        (lambda s: s, lambda p: p * 1.01, 0.9, ValueError, r"sum to 1 within 1e-06"),
        (lambda s: s, lambda p: p - p + np.array([-0.5, 1.5]), 0.9, ValueError, r"non-negative"),
        (
            lambda s: s,
            lambda p: np.where(p > 0, np.nan, p),
            0.9,
            ValueError,
            r"probs contains non-finite",
        ),
        (
            lambda s: s * 1.0 + np.nan,
            lambda p: p,
            0.9,
            ValueError,
            r"successors contains non-finite",
        ),
        (lambda s: s, lambda p: p, 1.0, ValueError, r"discount must lie in \[0, 1\)"),
        (lambda s: s, lambda p: p, -0.1, ValueError, r"discount must lie in \[0, 1\)"),
        (lambda s: s, lambda p: p, float("nan"), ValueError, r"discount must lie"),
        (lambda s: s, lambda p: p, "0.9", TypeError, r"discount must be a float"),
        (lambda s: s[:0], lambda p: p[:0], 0.9, ValueError, r"S, A, K >= 1"),
    ],
)
def test_validation_errors(succ_fn, probs_fn, discount, exc, match):
    succ, probs = _grid()
    with pytest.raises(exc, match=match):
        dp.TabularMDP(succ_fn(succ), probs_fn(probs), discount)


def test_from_dense_errors():
    with pytest.raises(ValueError, match=r"P must have shape \(S, A, S\)"):
        dp.TabularMDP.from_dense(np.ones((3, 2, 4)) / 4)
    P = np.full((3, 1, 3), 1 / 3)
    with pytest.raises(ValueError, match="more than max_successors=2"):
        dp.TabularMDP.from_dense(P, max_successors=2)
    with pytest.raises(ValueError, match="P contains non-finite"):
        dp.TabularMDP.from_dense(np.full((2, 1, 2), np.nan))


def test_tolerance_is_stated_and_applied():
    succ, probs = _grid()
    ok = probs.copy()
    ok[0, 0, 0] += 0.5e-6
    dp.TabularMDP(succ, ok, 0.9)  # within PROB_ATOL
    assert dp.mdp.tabular.PROB_ATOL == 1e-6
