"""A repeat of a fit reuses its compiled program, and gets the bits a fresh compilation gets."""

from __future__ import annotations

import jax
import numpy as np
import optax
from numpyro.infer.autoguide import AutoDelta

import dgpirl_ppl as dp
from dgpirl_ppl.inference import _programs, fit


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
    other = dp.worlds.objectworld(size=5, seed=8)  # another world: another program
    _fit(other, demos, seed=0)
    assert _programs.size() == 2 * kept


def test_arguments_the_program_was_not_compiled_for_go_through_jit():
    calls = []

    @jax.jit
    def f(x):
        calls.append(1)
        return x * 2

    run = _programs.Reusing(f)
    np.testing.assert_array_equal(run(np.ones(3)), 2 * np.ones(3))
    np.testing.assert_array_equal(run(np.ones(4)), 2 * np.ones(4))  # another shape: its own
    assert len(calls) == 2
