"""A repeat of a fit runs its first fit's compiled program, and gets the bits a fresh compilation gets."""

from __future__ import annotations

import contextlib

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


def _batch(worlds, num):
    model = dp.models.maxent
    problems = [(w.features, w.mdp, w.sample_demonstrations(jax.random.PRNGKey(i), num=num,
                                                           length=5))
                for i, w in enumerate(worlds)]  # fmt: skip
    return fit_batch(model, AutoDelta(model), problems, steps=12, optimizer=optax.adam(0.05),
                     seeds=[0, 1], progress=False)  # fmt: skip


@contextlib.contextmanager
def _persistent_cache(folder):
    """JAX's persistent compilation cache in ``folder`` (``None``: off) inside, as before after."""
    from jax.experimental.compilation_cache import compilation_cache

    names = ("jax_compilation_cache_dir", "jax_enable_compilation_cache",
             "jax_persistent_cache_min_compile_time_secs")  # fmt: skip
    before = {name: getattr(jax.config, name) for name in names}
    if folder is not None:
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_enable_compilation_cache", folder is not None)
    compilation_cache.reset_cache()  # JAX decides once whether it uses the cache
    try:
        yield
    finally:
        for name, value in before.items():
            jax.config.update(name, value)
        compilation_cache.reset_cache()


def test_a_later_batch_of_the_same_shapes_runs_the_first_batchs_executable():
    """A batch's worlds are inputs: another call on other worlds of one size, with
    another number of demonstrations padded to the same count, runs the first
    call's compiled executable, and gets the bits a fresh compilation gets
    (with JAX's persistent cache off: with it on, the cache keeps the executable)."""
    worlds = [dp.worlds.objectworld(size=5, seed=s) for s in (7, 8)]
    others = [dp.worlds.objectworld(size=5, seed=s) for s in (9, 10)]
    with _persistent_cache(None):
        assert not _programs.persistent_cache_on()
        _programs.clear()
        _batch(worlds, 3)
        kept = _programs.size()
        assert kept >= 1
        again = _batch(others, 9)  # 3 and 9 demonstrations of 5 steps: both padded to 128
        assert _programs.size() == kept
        _programs.clear()
        fresh = _batch(others, 9)
        _programs.clear()
    for a, b in zip(again, fresh, strict=True):
        np.testing.assert_array_equal(a.losses, b.losses)
        np.testing.assert_array_equal(np.asarray(a.params["w_auto_loc"]),
                                      np.asarray(b.params["w_auto_loc"]))  # fmt: skip


def test_with_the_persistent_cache_on_a_batch_keeps_no_executable(tmp_path):
    """With JAX's persistent cache on, a later batch of the same program reads it
    from the cache: no executable compiled ahead of time stays in memory."""
    worlds = [dp.worlds.objectworld(size=5, seed=s) for s in (7, 8)]
    with _persistent_cache(tmp_path):
        assert _programs.persistent_cache_on()
        _programs.clear()
        first = _batch(worlds, 3)
        assert _programs.size() == 0
        again = _batch(worlds, 3)
        assert _programs.size() == 0
    assert any(tmp_path.iterdir())  # the batch's program went to the cache
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a.losses, b.losses)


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
