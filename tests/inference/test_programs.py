"""A repeat of a fit runs its first fit's compiled program, and gets the bits a fresh compilation gets."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
import pytest
from numpyro.infer.autoguide import AutoDelta

import dgpirl_ppl as dp
from dgpirl_ppl.inference import fit, fit_batch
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


def test_other_demonstrations_and_counts_on_one_world_run_one_program():
    """The demonstrations are inputs, padded to a bucket; the world's arrays are
    constants: one world is one program, another world another, and each fit
    gets the bits its own fresh compilation gets."""
    world = dp.worlds.objectworld(size=5, seed=7)
    demos = world.sample_demonstrations(jax.random.PRNGKey(3), num=3, length=5)
    _programs.clear()
    base = _fit(world, demos, seed=0)
    kept = _programs.size()
    more = world.sample_demonstrations(jax.random.PRNGKey(4), num=9, length=5)
    moved = _fit(world, more, seed=0)
    assert _programs.size() == kept  # 3 and 9 demonstrations of 5 steps: both padded to 128
    assert not np.array_equal(np.asarray(base.params["w_auto_loc"]),
                              np.asarray(moved.params["w_auto_loc"]))  # fmt: skip
    _fit(dp.worlds.objectworld(size=5, seed=8), demos, seed=0)
    assert _programs.size() == 2 * kept  # another world's arrays: another program
    _programs.clear()
    fresh = _fit(world, more, seed=0)
    np.testing.assert_array_equal(moved.losses, fresh.losses)
    np.testing.assert_array_equal(
        np.asarray(moved.params["w_auto_loc"]), np.asarray(fresh.params["w_auto_loc"])
    )


def test_world_inputs_run_one_program_for_every_world_of_one_size():
    """fit(world_inputs=True): the features and the MDP's arrays are inputs too, so
    another world of the same shapes runs the first world's program, and each fit
    is its constant-folded fit's up to roundoff; run_method's maxent opts in."""
    worlds = [dp.worlds.objectworld(size=5, seed=s) for s in (7, 8)]
    demos = [w.sample_demonstrations(jax.random.PRNGKey(3), num=3, length=5) for w in worlds]
    model = dp.models.maxent

    def run(w, d, world_inputs):
        return fit(model, AutoDelta(model), w.features, w.mdp, d, steps=12, progress=False,
                   optimizer=optax.adam(0.05), world_inputs=world_inputs)  # fmt: skip

    _programs.clear()
    first = run(worlds[0], demos[0], True)
    kept = _programs.size()
    second = run(worlds[1], demos[1], True)
    assert _programs.size() == kept  # another world: the same program
    for w, d, got in zip(worlds, demos, (first, second), strict=True):
        folded = run(w, d, False)
        np.testing.assert_allclose(got.losses, folded.losses, rtol=1e-5)
        np.testing.assert_allclose(np.asarray(got.params["w_auto_loc"]),
                                   np.asarray(folded.params["w_auto_loc"]), rtol=1e-4, atol=1e-6)  # fmt: skip
    assert not np.allclose(first.losses, second.losses)
    _programs.clear()
    rm = dp.experiments.run_method("maxent", worlds[0].features, worlds[0].mdp, demos[0],
                                   steps=12, warn=False)  # fmt: skip
    kept = _programs.size()
    dp.experiments.run_method("maxent", worlds[1].features, worlds[1].mdp, demos[1],
                              steps=12, warn=False)  # fmt: skip
    assert _programs.size() == kept
    assert rm.reward.shape == (25,)
    with pytest.raises(TypeError, match="world_inputs must be True or False"):
        run(worlds[0], demos[0], "yes")


def _batch(worlds, num):
    model = dp.models.maxent
    problems = [(w.features, w.mdp, w.sample_demonstrations(jax.random.PRNGKey(i), num=num,
                                                           length=5))
                for i, w in enumerate(worlds)]  # fmt: skip
    return fit_batch(model, AutoDelta(model), problems, steps=12, optimizer=optax.adam(0.05),
                     seeds=[0, 1], progress=False)  # fmt: skip


def test_a_later_batch_of_the_same_shapes_runs_the_first_batchs_executable():
    """A batch's worlds are inputs: another call on other worlds of one size, with
    another number of demonstrations padded to the same count, runs the first
    call's compiled executable, and gets the bits a fresh compilation gets."""
    worlds = [dp.worlds.objectworld(size=5, seed=s) for s in (7, 8)]
    others = [dp.worlds.objectworld(size=5, seed=s) for s in (9, 10)]
    _programs.clear()
    _batch(worlds, 3)
    kept = _programs.size()
    assert kept >= 1
    again = _batch(others, 9)  # 3 and 9 demonstrations of 5 steps: both padded to 128
    assert _programs.size() == kept
    _programs.clear()
    fresh = _batch(others, 9)
    for a, b in zip(again, fresh, strict=True):
        np.testing.assert_array_equal(a.losses, b.losses)
        np.testing.assert_array_equal(np.asarray(a.params["w_auto_loc"]),
                                      np.asarray(b.params["w_auto_loc"]))  # fmt: skip
    _programs.clear()


def test_padded_demonstrations_give_the_unpadded_fit():
    world = dp.worlds.objectworld(size=5, seed=7)
    demos = world.sample_demonstrations(jax.random.PRNGKey(3), num=3, length=5)
    model = dp.models.maxent
    fits = [
        fit(model, AutoDelta(model), world.features, world.mdp, demos, steps=12,
            optimizer=optax.adam(0.05), progress=False, pad_demonstrations=pad)
        for pad in (True, False)
    ]  # fmt: skip
    np.testing.assert_allclose(fits[0].losses, fits[1].losses, rtol=1e-12)
    np.testing.assert_allclose(
        np.asarray(fits[0].params["w_auto_loc"]),
        np.asarray(fits[1].params["w_auto_loc"]),
        rtol=1e-10,
    )
    assert fits[0].model_args[2] is demos  # the result holds the demonstrations given


def test_a_model_that_fixes_the_demonstration_count_is_told_how_to_fit():
    world = dp.worlds.objectworld(size=5, seed=7)
    demos = world.sample_demonstrations(jax.random.PRNGKey(3), num=3, length=5)

    def fixed(features, mdp, demos):
        w = numpyro.sample("w", dist.Normal(jnp.zeros(features.shape[1]), 1.0).to_event(1))
        with numpyro.plate("demonstrations", 3):  # the count written into the model
            numpyro.sample("demos", dp.MaxEntIRL(mdp, features @ w, length=5), obs=demos.as_array())

    with pytest.raises(ValueError) as err:
        fit(fixed, AutoDelta(fixed), world.features, world.mdp, demos, steps=2, progress=False)
    assert "pad_demonstrations=False" in "".join(getattr(err.value, "__notes__", []))
    result = fit(fixed, AutoDelta(fixed), world.features, world.mdp, demos, steps=2,
                 progress=False, pad_demonstrations=False)  # fmt: skip
    assert np.isfinite(result.losses).all()
