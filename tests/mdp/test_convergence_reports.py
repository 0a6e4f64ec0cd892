"""convergence_reports: a solve traced at the block's level reports into the block
(no host callback); elsewhere it warns as before."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dgpirl_ppl as dp
from dgpirl_ppl.mdp import planning

from . import reference as ref


@pytest.fixture(scope="module")
def problem():
    succ, probs = ref.random_mdp(7, 9, 3, 2)
    mdp = dp.TabularMDP(succ, probs, 0.9)
    return mdp, jnp.asarray(np.random.default_rng(0).normal(size=9))


def _callbacks(lowered) -> bool:
    return "callback" in lowered.as_text()


def test_a_block_collects_what_jit_would_call_back(problem):
    mdp, r = problem

    def values(r, max_iter):
        with planning.convergence_reports() as reports:
            sol = dp.soft_value_iteration(mdp, r, max_iter=max_iter)
            dp.occupancy(mdp, sol.policy)
        assert [x.solver for x in reports] == ["soft_value_iteration", "occupancy"]
        return sol.v, planning.summarize_reports(reports)

    def plain(r):
        return dp.soft_value_iteration(mdp, r, max_iter=3).v

    # the same solve outside a block calls back (so the check below means something)
    assert _callbacks(jax.jit(plain).lower(r))
    assert not _callbacks(jax.jit(values, static_argnums=1).lower(r, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error", dp.ConvergenceWarning)  # nothing warns inside jit
        v, (count, its, res) = jax.jit(values, static_argnums=1)(r, 3)
        jax.effects_barrier()
    k = planning.SOLVERS.index("soft_value_iteration")
    with pytest.warns(dp.ConvergenceWarning):
        eager = dp.soft_value_iteration(mdp, r, max_iter=3)
    np.testing.assert_allclose(v, eager.v, rtol=1e-12)
    assert count.tolist() == [1, 0, 0, 0] and its[k] == eager.iterations
    np.testing.assert_allclose(res[k], eager.residual, rtol=1e-12)
    assert res.dtype == jnp.result_type(float)
    # warned on the host as the solver warns
    with pytest.warns(dp.ConvergenceWarning) as caught:
        planning.warn_unconverged(count, its, res)
    assert len(caught) == 1 and caught[0].filename == __file__
    assert str(caught[0].message) == (
        f"soft_value_iteration did not converge: stopped after {int(its[k])} "
        f"iterations with max|dV| = {float(res[k]):.3g}; raise max_iter or tol"
    )
    # a converged solve: nothing to report
    _, (count, its, res) = jax.jit(values, static_argnums=1)(r, None)
    assert not count.any() and not its.any() and not res.any()


def test_other_levels_and_eager_solves_warn_as_before(problem):
    mdp, r = problem
    rs = jnp.stack([r, 2 * r])

    def batched(rs):
        with planning.convergence_reports() as reports:
            # inside the vmap: another trace level than the block's, so it calls back
            v = jax.vmap(lambda x: dp.soft_value_iteration(mdp, x, max_iter=3).v)(rs)
        assert reports == []
        return v

    assert _callbacks(jax.jit(batched).lower(rs))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jax.block_until_ready(jax.jit(batched)(rs))
        jax.effects_barrier()
        with planning.convergence_reports() as reports:  # eager: warns at once
            dp.soft_value_iteration(mdp, r, max_iter=3)
        assert reports == []
    unconverged = [w for w in caught if issubclass(w.category, dp.ConvergenceWarning)]
    assert len(unconverged) == 2


def test_a_batch_of_reports_warns_with_its_worst():
    k = planning.SOLVERS.index("occupancy")
    count = np.zeros((3, len(planning.SOLVERS)), np.int32)
    its = np.zeros_like(count)
    res = np.zeros(count.shape)
    count[[0, 2], k] = 1
    its[[0, 2], k] = [7, 9]
    res[:, k] = [0.5, 4.0, 0.25]  # the converged element's residual is left out
    with pytest.warns(dp.ConvergenceWarning, match="occupancy did not converge") as caught:
        planning.warn_unconverged(count, its, res)
    assert len(caught) == 1
    assert "after 9 iterations with max|dV| = 0.5;" in str(caught[0].message)
