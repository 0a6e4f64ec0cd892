"""fit_batch: many problems as one vmapped program, the same fits as one at a time."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import optax
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from numpyro.infer.autoguide import AutoDelta

import dgpirl_ppl as dp
from dgpirl_ppl.inference import PaperBound, PaperGuide, fit, fit_batch, predict_reward
from dgpirl_ppl.inference.engine.batch import (
    BLOCK_SIZE,
    CPU_BLOCK_SIZE,
    default_block_size,
    default_lanes,
)


@pytest.fixture(scope="module")
def world():
    return dp.worlds.objectworld(size=6, seed=3)


def _problems(w, counts):
    return [
        (w.features, w.mdp, w.sample_demonstrations(jax.random.PRNGKey(i), num=n, length=6))
        for i, n in enumerate(counts)
    ]


def _evd(w, res):
    return float(dp.expected_value_difference(w.mdp, w.reward, predict_reward(res, w.features)))


def test_maxent_batch_is_the_one_at_a_time_fits(world):
    """Two demonstration counts, padded to one (as fit pads them): one group,
    compiled once, keeping the demonstrations as given; every parameter, loss
    trace and EVD as fit gives them, problem by problem. Unpadded, two groups."""
    problems = _problems(world, [4, 4, 8])
    opts = dict(steps=40, optimizer=optax.adam(0.05), progress=False, tol=1e-6, window=5)
    batch = fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems, seeds=[0, 1, 2],
                      **opts)  # fmt: skip
    assert [r.info["batch"]["problems"] for r in batch] == [3, 3, 3]
    assert all(r.model_args[2] is args[2] for r, args in zip(batch, problems, strict=True))
    unpadded = fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems,
                         seeds=[0, 1, 2], pad_demonstrations=False, **opts)  # fmt: skip
    assert [r.info["batch"]["problems"] for r in unpadded] == [2, 2, 1]
    for res, alone in zip(batch, unpadded, strict=True):  # the same likelihood
        assert_allclose(res.best_losses, alone.best_losses, rtol=1e-10)
    for args, s, res in zip(problems, [0, 1, 2], batch, strict=True):
        one = fit(dp.models.maxent, AutoDelta(dp.models.maxent), *args, seed=s, **opts)
        assert_allclose(res.params["w_auto_loc"], one.params["w_auto_loc"], rtol=1e-10, atol=1e-12)
        assert_allclose(res.best_losses, one.best_losses, rtol=1e-10)
        assert list(res.steps_run) == list(one.steps_run)
        assert abs(_evd(world, res) - _evd(world, one)) < 1e-6


def test_dgpirl_batch_with_restarts_is_the_one_at_a_time_fits(world):
    """DGP-IRL with PaperGuide, two restarts each (from PaperGuide.starts), three
    problems of equal shape: one group of six; EVDs to 1e-6, bounds to 1e-6."""
    problems = _problems(world, [6, 6, 6])
    kw = dict(layers=(2,), input_connected=True, inducing=np.arange(0, 36, 2))
    starts = [PaperGuide(dp.models.dgpirl).starts(jax.random.PRNGKey(s), *args, num=2, **kw)
              for s, args in enumerate(problems)]  # fmt: skip
    opts = dict(steps=25, optimizer=optax.adam(0.05), loss=PaperBound(), progress=False,
                restarts=2, **kw)  # fmt: skip
    batch = fit_batch(dp.models.dgpirl, PaperGuide(dp.models.dgpirl), problems, seeds=[0, 1, 2],
                      init_params=starts, **opts)  # fmt: skip
    assert batch[0].info["batch"]["size"] == 6
    for args, s, start, res in zip(problems, [0, 1, 2], starts, batch, strict=True):
        one = fit(dp.models.dgpirl, PaperGuide(dp.models.dgpirl), *args, seed=s,
                  init_params=start, **opts)  # fmt: skip
        assert res.best_restart == one.best_restart
        assert_allclose(res.final_losses, one.final_losses, rtol=1e-6)
        assert abs(_evd(world, res) - _evd(world, one)) < 1e-6


def test_mdps_of_one_size_with_unequal_predecessor_indices_share_a_group(world):
    """Two MDPs of 36 states whose predecessor indices differ in depth run as one
    group, their transposed maps scattering, and give the one-at-a-time fits'
    results (which gather) up to the batched program's roundoff."""
    from dgpirl_ppl.inference.engine.batch import _one_index_depth

    succ = np.asarray(world.mdp.successors).copy()
    succ[1:3, :, 1] = 0  # two more entries lead to state 0: a deeper index
    deep = dp.TabularMDP(succ, world.mdp.probs, world.mdp.discount)
    assert deep.predecessors.shape[0] > world.mdp.predecessors.shape[0]
    demos = world.sample_demonstrations(jax.random.PRNGKey(0), num=4, length=6)
    problems = [(world.features, world.mdp, demos), (world.features, deep, demos)]
    stripped = _one_index_depth(problems)
    assert all(args[1].predecessors is None for args in stripped)
    assert _one_index_depth(problems[:1])[0][1] is world.mdp  # one depth: kept
    opts = dict(steps=30, optimizer=optax.adam(0.05), progress=False)
    batch = fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems, seeds=[0, 1],
                      **opts)  # fmt: skip
    assert [r.info["batch"]["problems"] for r in batch] == [2, 2]
    for args, s, res in zip(problems, [0, 1], batch, strict=True):
        one = fit(dp.models.maxent, AutoDelta(dp.models.maxent), *args, seed=s, **opts)
        assert_allclose(res.best_losses, one.best_losses, rtol=1e-10)


def test_restarts_from_one_start_warn_as_fit_warns(world):
    """A batch's restarts that start from the same values repeat one run under a
    deterministic loss: fit_batch warns as fit does, and so run_method does."""
    problems = _problems(world, [4, 4])
    one = {"w_auto_loc": np.zeros(world.features.shape[1])}
    opts = dict(steps=2, optimizer=optax.adam(0.05), progress=False, restarts=2)
    with pytest.warns(UserWarning, match="problem 0: restart 2 starts from the same values"):
        fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems,
                  init_params=[one, one], **opts)  # fmt: skip
    with pytest.warns(UserWarning, match="one init_params dict starts every restart"):
        dp.experiments.run_method("maxent", *problems[0], steps=2, restarts=2, init_params=one)


def test_bad_batches_are_refused(world):
    problems = _problems(world, [4])
    g = AutoDelta(dp.models.maxent)
    with pytest.raises(ValueError, match="problems is empty"):
        fit_batch(dp.models.maxent, g, [], steps=2)
    with pytest.raises(ValueError, match="seeds has 2 entries for 1 problems"):
        fit_batch(dp.models.maxent, g, problems, steps=2, seeds=[0, 1])
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        fit_batch(dp.models.maxent, g, problems, steps=0)
    with pytest.raises(ValueError, match="'all', 'global' or a list"):
        fit_batch(dp.models.maxent, g, problems, steps=2, devices="every")
    with pytest.raises(ValueError, match="block_size must be a positive integer"):
        fit_batch(dp.models.maxent, g, problems, steps=2, block_size=0)
    with pytest.raises(ValueError, match="lanes must be a positive integer"):
        fit_batch(dp.models.maxent, g, problems, steps=2, lanes=0)


def test_block_size_and_lanes_default_by_platform():
    """On CPU devices blocks of 4, one lane a core; the defaults are what fit_batch uses."""
    assert default_block_size() == default_block_size("all") == CPU_BLOCK_SIZE == 4
    assert BLOCK_SIZE == 8  # accelerators'
    assert default_lanes() == len(os.sched_getaffinity(0))


def test_a_group_larger_than_a_block_runs_as_several_programs(world):
    """Five problems in blocks of two, two lanes: three blocks, two programs (of
    two sizes), the same fits as one block of five up to roundoff, each
    problem's seconds its share."""
    problems = _problems(world, [4] * 5)
    opts = dict(steps=15, optimizer=optax.adam(0.05), progress=False, seeds=list(range(5)))
    g = AutoDelta(dp.models.maxent)
    cut = fit_batch(dp.models.maxent, g, problems, block_size=2, lanes=2, **opts)
    whole = fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems, block_size=5,
                      **opts)  # fmt: skip
    assert cut[0].info["batch"] | {"seconds": 0} == dict(
        size=5, problems=5, blocks=3, block_size=2, devices=1, lanes=2, programs=2, seconds=0
    )
    assert whole[0].info["batch"]["blocks"] == 1
    for a, b in zip(cut, whole, strict=True):
        assert_allclose(a.params["w_auto_loc"], b.params["w_auto_loc"], rtol=1e-10, atol=1e-12)
    assert_allclose(sum(r.seconds for r in cut), cut[0].info["batch"]["seconds"], rtol=1e-9)


def test_lanes_share_one_program_and_change_no_bit(world):
    """Four problems in blocks of two on one device: with two lanes the blocks
    run side by side, calling one compiled program, and every loss and
    parameter is the one lane's to the bit."""
    problems = _problems(world, [4, 4, 4, 4])
    opts = dict(steps=12, optimizer=optax.adam(0.05), progress=False, seeds=list(range(4)),
                block_size=2)  # fmt: skip
    runs = {lanes: fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems,
                             lanes=lanes, **opts) for lanes in (1, 2)}  # fmt: skip
    assert runs[2][0].info["batch"]["lanes"] == 2 and runs[1][0].info["batch"]["lanes"] == 1
    assert runs[2][0].info["batch"]["programs"] == 1
    for a, b in zip(runs[1], runs[2], strict=True):
        assert_array_equal(a.params["w_auto_loc"], b.params["w_auto_loc"])
        assert_array_equal(a.losses, b.losses)


def test_a_failing_lane_stops_the_others_and_its_error_is_raised(world, monkeypatch):
    """Two lanes: when one lane's block fails, the other stops at its next chunk
    and fit_batch raises the failure itself, not the other lane's stop."""
    from dgpirl_ppl.inference.engine import scheduling as batch

    seen, original = [], batch._run_block

    def run_block(block, elements, programs, stop, **loop):
        if block.lane == 1:
            raise RuntimeError("lane 1 failed")
        assert stop.wait(timeout=60)  # lane 0 starts once lane 1 has failed
        try:
            original(block, elements, programs, stop, **loop)
        except batch._Stopped:
            seen.append("stopped")
            raise

    monkeypatch.setattr(batch, "_run_block", run_block)
    with pytest.raises(RuntimeError, match="lane 1 failed"):
        fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), _problems(world, [4, 4]),
                  steps=5, optimizer=optax.adam(0.05), progress=False, seeds=[0, 1],
                  block_size=1, lanes=2)  # fmt: skip
    assert seen == ["stopped"]


def test_a_problems_restarts_may_straddle_two_blocks(world):
    """Two problems of three restarts in blocks of two: problem 0's third
    restart shares a block with problem 1's first; each problem still gets its
    own three restarts and the best of them, as in one block of six."""
    problems = _problems(world, [4, 4])
    opts = dict(steps=10, optimizer=optax.adam(0.05), progress=False, seeds=[0, 5], restarts=3)
    cut = fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems, block_size=2, **opts)
    whole = fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems, block_size=6,
                      **opts)  # fmt: skip
    assert cut[0].info["batch"]["blocks"] == 3 and whole[0].info["batch"]["blocks"] == 1
    for a, b in zip(cut, whole, strict=True):
        assert a.best_restart == b.best_restart
        assert_allclose(a.final_losses, b.final_losses, rtol=1e-10)
        assert_allclose(a.losses, b.losses, rtol=1e-10)


_SHARDED = textwrap.dedent(
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np, optax
    import dgpirl_ppl as dp
    from dgpirl_ppl.inference import PaperBound, PaperGuide, fit_batch
    assert len(jax.local_devices()) == 2, jax.local_devices()
    w = dp.worlds.objectworld(size=6, seed=3)
    problems = [(w.features, w.mdp, w.sample_demonstrations(jax.random.PRNGKey(i), num=6,
                 length=6)) for i in range(3)]
    kw = dict(layers=(2,), input_connected=True, inducing=np.arange(0, 36, 2))
    opts = dict(steps=30, optimizer=optax.adam(0.05), loss=PaperBound(), progress=False,
                seeds=[0, 1, 2], block_size=2, **kw)
    fits = {d: fit_batch(dp.models.dgpirl, PaperGuide(dp.models.dgpirl), problems, devices=d,
                         **opts) for d in (None, "all")}
    assert [r.info["batch"]["devices"] for r in fits["all"]] == [2, 2, 2]
    import os
    from dgpirl_ppl.inference.engine.batch import default_lanes
    assert default_lanes("all") == max(1, len(os.sched_getaffinity(0)) // 2)  # shared out
    assert [r.info["batch"]["blocks"] for r in fits[None]] == [2, 2, 2]
    for a, b in zip(fits["all"], fits[None]):
        for site in a.params:
            np.testing.assert_array_equal(a.params[site], b.params[site])
        np.testing.assert_array_equal(a.losses, b.losses)
    # a block failing on device 1 stops device 0's at its next chunk, and the
    # failure itself is what fit_batch raises
    from dgpirl_ppl.inference.engine import scheduling as batch
    run = batch._run_block
    def failing(block, *args, **kw):
        if block.device.id == 1:
            raise ValueError("boom on device 1")
        return run(block, *args, **kw)
    batch._run_block = failing
    try:
        fit_batch(dp.models.dgpirl, PaperGuide(dp.models.dgpirl), problems, devices="all", **opts)
    except ValueError as err:
        assert "boom on device 1" in str(err)
    else:
        raise AssertionError("no failure")
    print("ok")
    """
)


def test_blocks_on_two_cpu_devices_give_the_one_device_bits():
    """DGP-IRL, three problems in blocks of two: the block on the second device
    runs the one-device program, so every parameter and loss is the one-device
    run's to the bit (a DGP-IRL fit amplifies any roundoff, so this is what
    makes a sweep's EVDs independent of the device count); a failure on one
    device is raised as itself."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    out = subprocess.run([sys.executable, "-c", _SHARDED], env=env, capture_output=True,
                         text=True, timeout=600)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


def test_inert_inducing_points_leave_the_model_as_it_was(world):
    """inducing_size pads W, Z and v~ with points no state's kernel reaches: at the
    start every bound term but f's prior is the unpadded one, f's differs by the
    padded points' normaliser, and no gradient reaches a padded entry."""
    from numpyro.infer import SVI

    (args,) = _problems(world, [6])
    kw = dict(layers=(2,), input_connected=True)
    terms, grads = [], []
    for extra in ({}, {"inducing_size": 40}):
        g = PaperGuide(dp.models.dgpirl)
        svi = SVI(dp.models.dgpirl, g, optax.adam(0.05), loss=PaperBound())
        p = svi.get_params(svi.init(jax.random.PRNGKey(0), *args, **kw, **extra))
        terms.append(PaperBound(sum_sites=False).loss(jax.random.PRNGKey(0), p, dp.models.dgpirl,
                                                      g, *args, **kw, **extra))  # fmt: skip
        grads.append(jax.grad(lambda p, g=g, e=extra: PaperBound().loss(
            jax.random.PRNGKey(0), p, dp.models.dgpirl, g, *args, **kw, **e))(p))  # fmt: skip
    K = grads[0]["Z"].shape[0]
    assert grads[1]["Z"].shape[0] == 40 > K
    for site in ("V", "B", "D", "demos"):
        assert_allclose(terms[1][site], terms[0][site], rtol=1e-10, atol=1e-10)
    var = float(p["reward_kernel_variance_default"]) * (1 + 1e-6)  # with the jitter
    assert_allclose(terms[0]["f"] - terms[1]["f"], -(40 - K) * 0.5 * np.log(2 * np.pi * var),
                    rtol=1e-8)  # fmt: skip
    assert np.all(grads[1]["Z"][K:] == 0) and np.all(grads[1]["paper_f_loc"][K:] == 0)
    assert np.all(grads[1]["paper_V_loc"][:, K:] == 0)
    assert_allclose(grads[1]["paper_f_loc"][:K], grads[0]["paper_f_loc"], rtol=1e-8, atol=1e-10)


def test_run_method_batch_pads_unequal_inducing_sets_into_one_group(world):
    """Demonstration sets that visit different numbers of states: one group of
    three after padding, and the EVDs of run_method's one-at-a-time fits at the
    same padding. (Padded and unpadded fits agree to roundoff at every step's
    objective and gradient -- the test above.) Few steps: on a world this small
    the fit is chaotic in its roundoff from step ~8 on (a difference of 1e-13
    grows ~30-fold per step, even between fit and a batch of one), so longer
    fits agree only as well as any two compilations do (DESIGN-NOTES.md)."""
    problems = _problems(world, [6, 6, 6])
    opts = dict(steps=8, num_inducing=8)  # inducing: the demonstrated states
    size = dp.experiments.common_inducing_size(problems, num_inducing=8)
    sizes = {len(dp.models.deepgp.configure(*p, num_inducing=8).inducing_states) for p in problems}
    assert max(sizes) == size and len(sizes) > 1  # unequal without the padding
    batch = dp.experiments.run_method_batch("dgpirl", problems, seeds=[0, 1, 2], **opts)
    assert {rm.options["batch"]["size"] for rm in batch} == {3}
    for args, s, rm in zip(problems, [0, 1, 2], batch, strict=True):
        one = dp.experiments.run_method("dgpirl", *args, seed=s, inducing_size=size, **opts)
        assert_allclose(rm.reward, one.reward, rtol=1e-6, atol=1e-6)
        evd = [float(dp.expected_value_difference(world.mdp, world.reward, r))
               for r in (rm.reward, one.reward)]  # fmt: skip
        assert abs(evd[0] - evd[1]) < 1e-6


def test_the_batched_program_makes_no_batched_lapack_call(world):
    """vmap would batch every Cholesky and triangular solve, which hangs jaxlib
    0.10's CPU pool (DESIGN-NOTES.md); traced under lapack_unbatched each is a
    loop of unbatched calls, and the batched step gives the unbatched values."""
    from numpyro.infer import SVI

    from dgpirl_ppl._compat import lapack_unbatched

    from .test_bound import _batched_lapack_calls

    problems = _problems(world, [6, 6])
    kw = dict(layers=(3, 2), inducing=np.arange(0, 36, 2))
    g = PaperGuide(dp.models.dgpirl)
    svi = SVI(dp.models.dgpirl, g, optax.adam(0.05), loss=PaperBound())
    params = [svi.get_params(svi.init(jax.random.PRNGKey(0), *a, **kw)) for a in problems]

    def value(p, args):
        return PaperBound().loss(jax.random.PRNGKey(0), p, dp.models.dgpirl, g, *args, **kw)

    def batched():  # a fresh function each time: JAX caches a trace by function
        return jax.vmap(jax.value_and_grad(lambda p, a: value(p, a)))

    stack = lambda xs: jax.tree.map(lambda *x: jax.numpy.stack(x), *xs)  # noqa: E731
    P, A = stack(params), stack(problems)
    assert _batched_lapack_calls(jax.make_jaxpr(batched())(P, A).jaxpr) != []  # plain vmap
    with lapack_unbatched():
        closed = jax.make_jaxpr(batched())(P, A)
        values, _ = jax.jit(batched())(P, A)
    assert _batched_lapack_calls(closed.jaxpr) == []
    assert "triangular_solve" in str(closed.jaxpr)
    for b in range(2):
        assert_allclose(values[b], value(params[b], problems[b]), rtol=1e-10)
    # and the context leaves JAX's own batching as it was
    assert _batched_lapack_calls(jax.make_jaxpr(batched())(P, A).jaxpr) != []


def test_tail_averaged_batch_is_the_one_at_a_time_fits(world):
    """average_from in a batch: each problem's mean of its tail's iterates, as fit gives it."""
    problems = _problems(world, [4, 4])
    opts = dict(steps=30, optimizer=optax.adam(0.2), progress=False, average_from=10)
    batch = fit_batch(dp.models.maxent, AutoDelta(dp.models.maxent), problems, seeds=[0, 1],
                      **opts)  # fmt: skip
    for args, s, res in zip(problems, [0, 1], batch, strict=True):
        one = fit(dp.models.maxent, AutoDelta(dp.models.maxent), *args, seed=s, **opts)
        last = fit(dp.models.maxent, AutoDelta(dp.models.maxent), *args, seed=s,
                   **dict(opts, average_from=None))  # fmt: skip
        assert_allclose(res.params["w_auto_loc"], one.params["w_auto_loc"], rtol=1e-10, atol=1e-12)
        assert_allclose(res.final_losses, one.final_losses, rtol=1e-10)
        assert_allclose(one.losses, last.losses, rtol=1e-10)  # the same steps
        assert not np.allclose(one.params["w_auto_loc"], last.params["w_auto_loc"])
        assert res.info["average_from"] == 10
