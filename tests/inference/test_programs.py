"""A repeat of a fit runs its first fit's compiled program, and gets the bits a fresh compilation gets."""

from __future__ import annotations

import jax
import numpy as np
import optax
from numpyro.infer.autoguide import AutoDelta

import dgpirl_ppl as dp
from dgpirl_ppl.inference import fit
from dgpirl_ppl.inference.engine import _programs


def _fit(world, demos, seed):
    model = dp.models.maxent
    return fit(model, AutoDelta(model), world.features, world.mdp, demos, steps=12,
               optimizer=optax.adam(0.05), seed=seed, progress=False)  # fmt: skip


def test_a_repeat_fit_reuses_the_program_and_its_bits():
    world = dp.worlds.objectworld(size=5, seed=7)
    demos = world.sample_demonstrations(jax.random.PRNGKey(3), num=3, length=5)
    _programs.clear()
    first = _fit(world, demos, seed=0)
    kept = _programs.size()
    assert kept >= 1
    again = _fit(world, demos, seed=1)  # another seed: the same program, other inputs
    assert _programs.size() == kept
    _programs.clear()
    fresh = _fit(world, demos, seed=1)  # compiled anew
    for name in again.params:
        np.testing.assert_array_equal(
            np.asarray(again.params[name]), np.asarray(fresh.params[name])
        )
    np.testing.assert_array_equal(again.losses, fresh.losses)
    assert not np.array_equal(np.asarray(first.params["w_auto_loc"]),
                              np.asarray(again.params["w_auto_loc"]))  # fmt: skip


def test_another_world_or_other_demonstrations_of_the_same_shapes_are_other_programs():
    """The program text carries the problem's arrays, so equal shapes are not enough."""
    world = dp.worlds.objectworld(size=5, seed=7)
    demos = world.sample_demonstrations(jax.random.PRNGKey(3), num=3, length=5)
    _programs.clear()
    base = _fit(world, demos, seed=0)
    kept = _programs.size()
    other_world = dp.worlds.objectworld(size=5, seed=8)
    moved = _fit(other_world, demos, seed=0)
    assert _programs.size() == 2 * kept
    other_demos = world.sample_demonstrations(jax.random.PRNGKey(4), num=3, length=5)
    _fit(world, other_demos, seed=0)
    assert _programs.size() == 3 * kept
    assert not np.array_equal(np.asarray(base.params["w_auto_loc"]),
                              np.asarray(moved.params["w_auto_loc"]))  # fmt: skip


def test_every_call_goes_through_jit_and_a_shape_is_looked_up_once():
    traces = []

    @jax.jit
    def f(x):
        traces.append(1)
        return x * 2

    run = _programs.Reusing(f)
    np.testing.assert_array_equal(run(np.ones(3)), 2 * np.ones(3))
    np.testing.assert_array_equal(run(np.ones(3)), 2 * np.ones(3))
    np.testing.assert_array_equal(run(np.ones(4)), 2 * np.ones(4))  # another shape: its own
    assert len(traces) == 2
