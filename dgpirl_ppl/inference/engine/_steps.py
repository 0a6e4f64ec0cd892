"""The compiled chunk of safe SVI steps that :func:`~dgpirl_ppl.inference.engine.fit.fit` runs.

:func:`_make_chunk_fn` builds one ``jit``-compiled ``lax.scan`` over a chunk of
steps, shared by every chunk and every restart of a call;
:func:`_make_batched_chunk_fn` the same scan ``vmap``ped over a batch of
problems (:func:`~dgpirl_ppl.inference.fit_batch`). Its carry is a dict
of the current point ``cur`` and the last ``good`` one (optimiser states, see
:mod:`.optimizers`), ``good_loss``, ``has_good``, the step ``scale`` and the
``rejected`` count, the ``frozen`` parameters (stored constants, passed
through untouched and outside the optimiser state), the ``starts`` of the
loss's soft solves (the last finite step's solutions under ``warm_start``,
else empty) and, with ``average_from``, the tail's running ``mean`` and
``mean_count``; each step's mode is
:data:`_SKIP`, :data:`_STEP` or :data:`_EVAL`, the skipped steps (padding)
after the live ones.

Besides the carry, a chunk returns its steps' losses and their soft solves'
convergence (:func:`~dgpirl_ppl.mdp.planning.summarize_reports` per step,
collected in a :func:`~dgpirl_ppl.mdp.planning.convergence_reports` block
around the loss): the caller warns on the host after the chunk
(:func:`_warn_chunk`), and the program holds no host callback, so JAX's
persistent compilation cache can keep it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from dgpirl_ppl.mdp import Demonstrations, TabularMDP
from dgpirl_ppl.mdp.planning import (
    convergence_reports,
    summarize_reports,
    warm_starts,
    warn_unconverged,
)

from ._programs import Reusing, is_array, program_inputs

#: Step modes: padding of the last chunk, an optimisation step, an evaluation only.
_SKIP, _STEP, _EVAL = 0, 1, 2
#: The smallest step scale (2**-64): halving stops there.
_MIN_SCALE = 2.0**-64


@jax.jit
def _split_seed(seed: jax.Array) -> tuple[jax.Array, jax.Array]:
    init_key, run_key = jax.random.split(jax.random.PRNGKey(seed))
    return init_key, run_key


def _restart_keys(seed: int) -> tuple[jax.Array, jax.Array]:
    """``(init_key, run_key)`` of the restart with this seed: ``jax.random.split``
    of ``PRNGKey(seed)``, as one compiled program (eagerly it is three) where
    the seed fits in int32 (a traced seed's type without x64)."""
    if -(2**31) <= seed < 2**31:
        return _split_seed(seed)
    init_key, run_key = jax.random.split(jax.random.PRNGKey(seed))
    return init_key, run_key


def _chunk_inputs(start: int, live: int, chunk: int, mode: int = _STEP) -> tuple:
    """The chunk's ``(idx, mode)``: (chunk,) int32 numpy arrays, step indices from
    ``start`` and ``mode`` for the first ``live`` steps, the rest padding.

    Host-side bookkeeping in numpy: as ``jnp`` operations, each would compile a
    program of its own on a process's first fit (six of them, about 0.3 s).
    """
    idx = np.arange(start, start + chunk, dtype=np.int32)
    return idx, np.where(np.arange(chunk) < live, mode, _SKIP).astype(np.int32)


def _all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


def _select(pred, a, b):
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


#: ``warm_start="auto"`` warm-starts the soft solves of at least this many states:
#: from 64x64 on a DGP-IRL step is mostly the planner, and warm starts took 6-14%
#: off a 128x128 fit; below, the saving was within the noise, and cold fits keep
#: every record of the small worlds to the bit (DESIGN-NOTES.md, "Warm starts").
WARM_START_STATES = 4096


def _warm_start_mode(value) -> bool | int:
    """``warm_start`` checked: True, False, or the least number of states an
    MDP needs to be warm-started where it can be (``"auto"``:
    :data:`WARM_START_STATES`; an integer >= 0 its own)."""
    if isinstance(value, str) and value == "auto":
        return WARM_START_STATES
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer) and value >= 0:
        return int(value)
    raise TypeError(f"warm_start must be True, False, 'auto' or an integer >= 0; got {value!r}")


def _large_mdp(tree, states: int) -> bool:
    """Whether ``tree`` (a model's arguments) holds an MDP of at least ``states`` states."""
    leaves = jax.tree.leaves(tree, is_leaf=lambda x: isinstance(x, TabularMDP))
    return any(isinstance(x, TabularMDP) and x.num_states >= states for x in leaves)


def _warm_starts(opt, loss, model, guide, args, kwargs, constrain_fn, start, key, mode) -> tuple:
    """Zero starts for the soft solves the loss runs at ``start`` (unconstrained
    parameters), found by tracing it once: the carry's ``starts``. Zero is the
    cold start, so the first step is the cold one (but for the last bits: a
    carried zero is not a constant XLA can fold). ``opt`` must be initialised
    (its ``linesearch`` known).

    ``mode`` (:func:`_warm_start_mode`) True: the solves must be
    warm-startable (``ValueError`` otherwise); an integer n: those of at least
    n states, where they can be (else no starts; without such an MDP among
    the arguments, the loss is not traced at all); False: none.
    """
    lenient = mode is not True and mode is not False
    if mode is False or (lenient and not _large_mdp((args, kwargs), mode)):
        return ()
    strict = mode is True
    if opt.linesearch:
        if strict:
            raise ValueError(
                "warm_start=True needs an optimiser without a line search (the line search "
                "evaluates the loss again inside its own loop); use warm_start=False"
            )
        return ()

    def traced(p):
        value = loss.loss(key, constrain_fn(p), model, guide, *args, **kwargs)
        # Combined with the loss, a solution that leaked out of the loss's own
        # transformation raises here, as it would in the step.
        return value, tuple(v + (0 * value).astype(v.dtype) for v in solved)

    with warm_starts() as solved:
        try:
            _, (_, found) = jax.make_jaxpr(traced, return_shape=True)(start)
        except jax.errors.UnexpectedTracerError:
            # a solve inside the loss's own transformation (vectorised particles)
            if strict:
                raise ValueError(
                    "warm_start=True: the loss runs its soft solves inside a transformation "
                    "of its own (e.g. vectorised particles), whose solutions cannot be "
                    "carried; use warm_start=False"
                ) from None
            return ()
    if not found:
        if strict:
            raise ValueError("warm_start=True: the loss runs no soft value iteration to warm-start")
        return ()
    if lenient and min(v.shape[0] for v in found) < mode:
        return ()
    return tuple(jnp.zeros(v.shape, v.dtype) for v in found)


def _check_solved(solved, starts) -> tuple:
    """The solutions a warm-started loss collected, checked against its starts."""
    got = [(tuple(v.shape), v.dtype) for v in solved]
    want = [(tuple(v.shape), v.dtype) for v in starts]
    if got != want:
        raise ValueError(
            "fit(warm_start=True): the loss ran soft solves of shapes "
            f"{got} where its first evaluation ran {want}; a loss must run the same "
            "solves at every step (use warm_start=False)"
        )
    return tuple(solved)


def _warn_chunk(reports, live, stacklevel: int = 2) -> None:
    """Warn, on the host, for the first ``live`` steps of a chunk whose soft solves
    did not converge, as the solver warns: one warning a step and solver, with
    the worst of its unconverged solves. ``reports`` is a chunk's
    ``(unconverged, iterations, residual)``, (chunk, K) each, or (B, chunk, K)
    for a batch, with ``live`` then (B,) (a step's warning takes the worst of
    the elements that ran it)."""
    count, its, res = (np.asarray(x) for x in reports)
    if not count.any():
        return
    if count.ndim == 2:
        count, its, res, live = count[None], its[None], res[None], np.array([live])
    ran = np.arange(count.shape[1])[None, :] < np.asarray(live)[:, None]  # (B, chunk)
    for i in np.flatnonzero((count * ran[..., None]).any(axis=(0, 2))):
        warn_unconverged(count[ran[:, i], i], its[ran[:, i], i], res[ran[:, i], i],
                         stacklevel=stacklevel + 1)  # fmt: skip


def _make_chunk_fn(
    opt, loss, model, guide, args, kwargs, constrain_fn, average_from=None, world_inputs=False
):
    """A ``(carry, key, (idx, mode)) -> (carry, (losses, reports))`` scan over one
    chunk of the problem ``args`` (see :func:`_make_scan`), jitted with the
    problem's :class:`~dgpirl_ppl.mdp.Demonstrations` as inputs and the rest
    of ``args`` closed over (constants of the program). So fits on one world
    with other demonstrations of the same shape (padded to a bucket by
    :func:`~dgpirl_ppl.inference.fit`) are one program, which :class:`Reusing`
    runs compiled once. The world's arrays stay constants: as inputs, XLA
    could no longer fold what depends on them alone, which moves a fit's
    roundoff (DESIGN-NOTES.md, "One program for a world's demonstrations").
    With ``world_inputs`` every array among ``args`` (the features, the MDP's
    arrays) is an input too, so fits on other worlds of the same shapes run
    one program as well (DESIGN-NOTES.md, "MaxEnt: one program per world
    size, warm-started")."""
    scan = _make_scan(opt, loss, model, guide, kwargs, constrain_fn, average_from)
    inputs, rebuild = program_inputs(
        args, lambda x: _is_demonstrations(x) or (world_inputs and is_array(x)), _is_demonstrations
    )

    @jax.jit
    def chunk_fn(carry, base_key, xs, given):
        return scan(carry, base_key, xs, rebuild(given))

    return _ProblemChunk(Reusing(chunk_fn), inputs)


def _is_demonstrations(x) -> bool:
    return isinstance(x, Demonstrations)


class _ProblemChunk:
    """``chunk(carry, key, xs)``: the jitted chunk with one problem's demonstrations as inputs."""

    def __init__(self, program: Reusing, arrays: list):
        self.program, self.arrays = program, arrays

    def __call__(self, carry, base_key, xs):
        # the same program (another problem's of the same shapes) runs compiled
        return self.program(carry, base_key, xs, self.arrays)

    def lower(self, carry, base_key, xs):
        """The program lowered for these inputs (``.as_text()``: its StableHLO)."""
        return self.program.jitted.lower(carry, base_key, xs, self.arrays)


def _make_batched_chunk_fn(opt, loss, model, guide, kwargs, constrain_fn, average_from=None):
    """:func:`_make_chunk_fn` over a batch: every argument has a leading batch
    axis, the model's positional arguments (a pytree) are the fourth."""
    return jax.jit(
        jax.vmap(_make_scan(opt, loss, model, guide, kwargs, constrain_fn, average_from))
    )


def _make_scan(opt, loss, model, guide, kwargs, constrain_fn, average_from=None):
    """The un-jitted ``(carry, key, (idx, mode), args) -> (carry, (losses, reports))`` scan.

    ``mode`` per step: 0 skip (padding of the last chunk), 1 optimisation
    step, 2 evaluate the current point only. A step evaluates the loss and
    gradients at the current point ``cur``. If they are finite, ``cur``
    becomes the ``good`` point and the update, times the step scale, is
    applied -- kept only if the new parameters are finite; otherwise the
    scale halves and the step is retried from ``cur`` (line-search methods
    with their memory reset). If they are not finite, ``cur`` backtracks
    halfway towards ``good`` and the scale halves. Each accepted step doubles
    the scale back towards 1, so no rejected step is ever replayed exactly.

    With ``average_from`` (a step index) the carry also holds the running
    ``mean`` of the points at which the steps from that index on found a
    finite loss and gradient, and their ``mean_count``; an evaluation step
    (mode 2) then evaluates that mean instead of ``cur`` (where there is
    one), so that the fit ends there.

    ``reports``: each step's soft solves' convergence, ``(unconverged,
    iterations, residual)``, (chunk, K) each (:func:`_warn_chunk`; zero for
    padding). The loss's solves report into the step's outputs rather than
    through a host callback, except under a line search, whose own loop
    evaluates the loss again (they call back, as outside ``fit``).
    """

    def run(base_key, carry, idx, mode, args):
        starts = carry["starts"]
        dtype = carry["good_loss"].dtype
        # A line search evaluates the loss inside its own loop: no auxiliary
        # outputs (known once the optimiser is initialised, before the trace).
        collect = not opt.linesearch

        def loss_at(key, uparams, frozen):
            params = constrain_fn({**uparams, **frozen})
            if not collect:
                return loss.loss(key, params, model, guide, *args, **kwargs)
            with convergence_reports() as reports:
                if not starts:
                    value = loss.loss(key, params, model, guide, *args, **kwargs)
                    solved = ()
                else:
                    with warm_starts(starts) as found:
                        value = loss.loss(key, params, model, guide, *args, **kwargs)
                    solved = _check_solved(found, starts)
            return value, (solved, summarize_reports(reports, dtype))

        key = base_key if opt.linesearch else jax.random.fold_in(base_key, idx)
        cur, good, scale = carry["cur"], carry["good"], carry["scale"]
        if average_from is not None:  # the final evaluation lands on the tail's mean
            land = (mode == _EVAL) & (carry["mean_count"] > 0)
            cur = _select(land, opt.moved(cur, carry["mean"]), cur)
        value, grads, new, aux = opt.step(
            lambda p: loss_at(key, p, carry["frozen"]), cur, scale, has_aux=collect
        )
        solved, report = aux if collect else ((), _no_reports(dtype))
        value = value.astype(carry["good_loss"].dtype)
        ok = jnp.isfinite(value) & (_all_finite(grads) if grads is not None else True)
        step = mode == _STEP
        new_ok = _all_finite(opt.params(new)) & step
        accepted = ok & new_ok
        # Rejected at a bad point: halfway back towards the last good one
        # (the same point when there is none yet).
        cur_p, good_p = opt.params(cur), opt.params(good)
        half = jax.tree.map(lambda g, c: g + 0.5 * (c - g), good_p, cur_p)
        back = opt.moved(cur, _select(carry["has_good"], half, cur_p))
        out = {
            "frozen": carry["frozen"],
            "good": _select(ok, cur, good),
            "good_loss": jnp.where(ok, value, carry["good_loss"]),
            "has_good": carry["has_good"] | ok,
            "cur": _select(
                ok, _select(new_ok, new, _select(step, opt.after_bad_update(cur), cur)), back
            ),
            "scale": jnp.where(
                accepted,
                jnp.minimum(2 * scale, 1),
                jnp.where(step, jnp.maximum(scale / 2, _MIN_SCALE), scale),
            ),
            "rejected": carry["rejected"] + (step & ~accepted).astype(jnp.int32),
            # The next step's solves start from this one's, where it was finite.
            "starts": _select(ok, solved, starts) if starts else starts,
        }
        if average_from is not None:  # the points this tail's steps found finite
            take = ok & step & (idx >= average_from)
            count = carry["mean_count"] + take.astype(jnp.int32)
            out["mean_count"] = count
            out["mean"] = jax.tree.map(
                lambda m, x: jnp.where(take, m + (x - m) / jnp.maximum(count, 1), m),
                carry["mean"],
                cur_p,
            )
        nan = jnp.asarray(jnp.nan, carry["good_loss"].dtype)
        return out, jnp.where(ok & (new_ok | ~step), value, nan), report

    def scan(carry, base_key, xs, args):
        # The live steps are a prefix of the chunk (the rest is padding): a loop
        # with that many iterations, not a scan with a branch per step, so
        # padding costs nothing and, with no branch around the loss, XLA hoists
        # what does not change between steps out of the loop (the first latent
        # layer's moments under fixed kernels: half of a 128x128 DGP-IRL step).
        idx, mode = xs
        dtype = carry["good_loss"].dtype
        nan = jnp.asarray(jnp.nan, dtype)

        def body(i, state):
            c, losses, reports = state
            c, value, report = run(base_key, c, idx[i], mode[i], args)
            reports = tuple(r.at[i].set(x) for r, x in zip(reports, report, strict=True))
            return c, losses.at[i].set(value), reports

        live = jnp.sum(mode > _SKIP)
        none = tuple(jnp.zeros(mode.shape + x.shape, x.dtype) for x in _no_reports(dtype))
        carry, losses, reports = lax.fori_loop(
            0, live, body, (carry, jnp.full(mode.shape, nan), none)
        )
        return carry, (losses, reports)

    return scan


def _no_reports(dtype) -> tuple:
    """A step's convergence reports when it ran no solve that reports here."""
    return summarize_reports([], dtype)
