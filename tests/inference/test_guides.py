"""PaperGuide's restart starts, and restarts that use them."""

from __future__ import annotations

import warnings

import jax
import numpy as np
import optax
import pytest
from numpy.testing import assert_array_equal
from numpyro.handlers import seed, substitute, trace

import dgpirl_ppl as dp
from dgpirl_ppl.experiments import run_method
from dgpirl_ppl.inference import PaperBound, PaperGuide, fit
from dgpirl_ppl.inference.variational.bound import point_value

OPTIONS = dict(layers=(2,), input_connected=True)


@pytest.fixture(scope="module")
def problem():
    # 100 states, 3 short demonstrations: the 64 inducing states are the
    # demonstrated ones topped up at random, so the top-up seed matters.
    world = dp.worlds.objectworld(size=10, seed=3)
    demos = world.sample_demonstrations(jax.random.PRNGKey(3), num=3, length=6)
    return world, demos


def test_starts_differ_in_inducing_states_and_v(problem):
    world, demos = problem
    guide = PaperGuide(dp.models.dgpirl)
    args = (world.features, world.mdp, demos)
    starts = guide.starts(jax.random.PRNGKey(0), *args, num=3, **OPTIONS)
    assert len(starts) == 3
    # Start 0 is exactly what a single fit starts from.
    plain = trace(seed(guide, 0)).get_trace(*args, **OPTIONS)
    for name, site in plain.items():
        if site["type"] == "param":
            assert_array_equal(starts[0][name], site["value"])
    for s in starts[1:]:
        assert s.keys() == starts[0].keys()
        assert all(np.shape(s[k]) == np.shape(starts[0][k]) for k in s)
        assert not np.array_equal(s["W"], starts[0]["W"])  # another random top-up
        assert not np.array_equal(s["paper_V_loc"], starts[0]["paper_V_loc"])
    # The demonstrated states are inducing in every start.
    visited = world.features[np.unique(np.asarray(demos.states)[np.asarray(demos.states) >= 0])]
    for s in starts:
        rows = {tuple(r) for r in np.asarray(s["W"])}
        assert all(tuple(r) in rows for r in visited)
    # No jitter: restart r differs only by its inducing top-up.
    flat = guide.starts(jax.random.PRNGKey(0), *args, num=2, jitter=0.0, **OPTIONS)
    again = guide.starts(jax.random.PRNGKey(1), *args, num=2, jitter=0.0, **OPTIONS)
    assert_array_equal(flat[1]["paper_V_loc"], again[1]["paper_V_loc"])


def test_starts_validation(problem):
    world, demos = problem
    guide = PaperGuide(dp.models.dgpirl)
    args = (world.features, world.mdp, demos)
    with pytest.raises(ValueError, match="num must be a positive integer"):
        guide.starts(jax.random.PRNGKey(0), *args, num=0, **OPTIONS)
    with pytest.raises(ValueError, match="jitter must be a finite number >= 0"):
        guide.starts(jax.random.PRNGKey(0), *args, num=2, jitter=-1.0, **OPTIONS)


def test_restarts_explore_and_the_best_bound_wins(problem):
    world, demos = problem
    guide = PaperGuide(dp.models.dgpirl)
    args = (world.features, world.mdp, demos)
    starts = guide.starts(jax.random.PRNGKey(0), *args, num=3, **OPTIONS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "restart 2 starts from the same values"
        result = fit(
            dp.models.dgpirl, guide, *args, steps=30, optimizer=optax.adam(0.05),
            loss=PaperBound(), restarts=3, init_params=starts, progress=False, **OPTIONS,
        )  # fmt: skip
    finals = result.final_losses
    assert np.all(np.isfinite(finals)) and len(np.unique(finals)) == 3
    assert result.best_restart == int(np.argmin(result.scores))
    # run_method gives every PaperGuide restart its own start, and runs them as one batch.
    rm = run_method("dgpirl", *args, steps=30, restarts=2)
    assert rm.fit.final_losses.shape == (2,) and rm.fit.final_losses[0] != rm.fit.final_losses[1]
    assert rm.fit.info["batch"]["size"] == 2 and rm.fit.best_restart == np.argmin(rm.fit.scores)


def test_point_values_and_fit_starts_draw_nothing(problem, monkeypatch):
    """``median`` and ``fit``'s initialisation take the guide's sites at their point
    values: no draw from q(V) or q(B) (nor a sampler compiled), the same values."""
    from dgpirl_ppl.distributions import InducingGaussian, LayerConditional

    world, demos = problem
    guide = PaperGuide(dp.models.dgpirl)
    args = (world.features, world.mdp, demos)
    starts = guide.starts(jax.random.PRNGKey(0), *args, num=1, **OPTIONS)[0]
    # What median gave before: the point values read off a trace with draws.
    tr = trace(seed(substitute(guide, data=starts), 0)).get_trace(*args, **OPTIONS)
    drawn = {n: point_value(s) for n, s in tr.items() if s["type"] == "sample"}

    def refuse(self, *a, **k):
        raise AssertionError(f"{type(self).__name__} was sampled")

    monkeypatch.setattr(InducingGaussian, "sample", refuse)
    monkeypatch.setattr(LayerConditional, "sample", refuse)
    point = guide.median(starts, *args, **OPTIONS)
    assert point.keys() == drawn.keys()
    for name in point:
        assert_array_equal(point[name], drawn[name])
    result = fit(
        dp.models.dgpirl, guide, *args, steps=2, optimizer=optax.adam(0.05),
        loss=PaperBound(), init_params=starts, progress=False, **OPTIONS,
    )  # fmt: skip
    assert np.isfinite(result.final_losses).all()


def test_median_without_demonstrations(problem):
    """The guide runs the whole program; without data (prediction, a transfer
    world) the demonstrations site is the model's, not a point mass to give."""
    world, demos = problem
    guide = PaperGuide(dp.models.dgpirl)
    args = (world.features, world.mdp, demos)
    starts = guide.starts(jax.random.PRNGKey(0), *args, num=1, **OPTIONS)[0]
    with_data = guide.median(starts, *args, **OPTIONS)
    without = guide.median(starts, world.features, world.mdp, None, **OPTIONS)
    assert "demos" not in without and without.keys() == with_data.keys()
    for name in with_data:
        assert_array_equal(without[name], with_data[name])
