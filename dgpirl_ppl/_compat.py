"""Every use of a private JAX, NumPyro or gymnasium name, fenced off in one place.

The rest of the library calls the functions here and never reaches into
``jax._src`` or an underscored attribute itself (``tests/test_compat.py``
checks that). Each entry of :data:`PRIVATE_NAMES` says what the library
needs, why no public name does it, and what to check when upgrading. A
missing internal raises :class:`CompatibilityError` (or, where the library
can go on safely, warns with :class:`CompatibilityWarning`): it never changes
behaviour silently.

The versions these were written against and tested on are pyproject's
bounds: jax and jaxlib 0.10, numpyro 0.22, gymnasium 1.x.
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import lax

__all__ = [
    "PRIVATE_NAMES",
    "CompatibilityError",
    "CompatibilityWarning",
    "autoguide_unpack_and_constrain",
    "cliff_cells",
    "coordination_client",
    "is_numpyro_optimizer",
    "lapack_unbatched",
    "masked_distribution_mask",
]


class CompatibilityError(RuntimeError):
    """A private JAX / NumPyro / gymnasium name the library relies on is missing."""


class CompatibilityWarning(RuntimeWarning):
    """A private name is missing and the library goes on without what it gave."""


class PrivateName(NamedTuple):
    """One private name in use: where it lives, what uses it, why, what it tracks."""

    module: str
    name: str
    used_by: str
    why: str
    tracks: str


#: The private names the library uses, one entry each (``tests/test_compat.py``
#: checks that each still exists in the installed versions).
PRIVATE_NAMES: tuple[PrivateName, ...] = (
    PrivateName(
        "jax._src.interpreters.batching",
        "fancy_primitive_batchers",
        "lapack_unbatched",
        "the batching rule of the LAPACK primitives is replaced, only while a batched fit is "
        "traced on CPU, by a loop of unbatched calls: jaxlib 0.10's batched LAPACK on XLA:CPU "
        "blocks the intra-op pool thread that issued it, so two at once on a two-thread pool "
        "hang the process; JAX has no public way to choose a primitive's batching rule",
        "jax 0.10 (the hang: XLA:CPU's batched LAPACK custom calls)",
    ),
    PrivateName(
        "jax._src.interpreters.batching",
        "_batch_jaxpr2",
        "lapack_unbatched",
        "batched inner jaxprs are cached across vmaps; the cache is cleared on entry and exit "
        "so neither batching rule leaks into the other's programs",
        "jax 0.10",
    ),
    PrivateName(
        "jax._src.interpreters.batching",
        "_batch_jaxpr_axes",
        "lapack_unbatched",
        "the second cache of batched inner jaxprs (as above)",
        "jax 0.10",
    ),
    PrivateName(
        "jax._src.lax.linalg",
        "cholesky_p, triangular_solve_p, lu_p, qr_p, geqrf_p, householder_product_p, eigh_p, svd_p",
        "lapack_unbatched",
        "the LAPACK-backed primitives whose batching rule is replaced (those missing from a "
        "JAX version are skipped)",
        "jax 0.10",
    ),
    PrivateName(
        "jax._src.distributed",
        "global_state.client",
        "coordination_client",
        "a multi-process sweep sends each block's results through the coordination "
        "service's key-value store: a device collective (Gloo's on CPU) gives up after 30 s, "
        "and a process may wait longer than that while another fits its blocks",
        "jax 0.10 (jax.distributed has no public key-value API)",
    ),
    PrivateName(
        "numpyro.optim",
        "_NumPyroOptim",
        "is_numpyro_optimizer",
        "the base class of numpyro.optim's optimisers (Adam, Minimize, ...), to tell them "
        "from optax transformations; numpyro exports no public base class",
        "numpyro 0.22",
    ),
    PrivateName(
        "numpyro.distributions.MaskedDistribution",
        "_mask",
        "masked_distribution_mask",
        "PaperBound applies a masked site's mask to its KL term; the mask has no public accessor",
        "numpyro 0.22",
    ),
    PrivateName(
        "numpyro.infer.autoguide.AutoContinuous",
        "_unpack_and_constrain",
        "autoguide_unpack_and_constrain",
        "a Laplace posterior's draws mapped to the model's constrained sites in the same "
        "compiled function that builds its Gaussian (sample_posterior would compute the "
        "Hessian a second time)",
        "numpyro 0.22",
    ),
    PrivateName(
        "gymnasium.envs.toy_text.CliffWalkingEnv",
        "_cliff",
        "cliff_cells",
        "which cells are the cliff, for the default features and pictures of CliffWalking; "
        "the environment has no public attribute for it",
        "gymnasium 1.x",
    ),
)


# ---------------------------------------------------------------- JAX: LAPACK batching

#: The LAPACK-backed primitives whose batched form jaxlib 0.10 runs on XLA:CPU's
#: intra-op pool, blocking the thread that issued it.
_LAPACK_PRIMITIVES = ("cholesky_p", "triangular_solve_p", "lu_p", "qr_p", "geqrf_p",
                      "householder_product_p", "eigh_p", "svd_p")  # fmt: skip


@functools.cache
def _batching_internals() -> tuple[dict, list, list] | None:
    """``(rules table, LAPACK primitives, caches)``, or None (warned) where missing."""
    try:
        from jax._src.interpreters import batching
        from jax._src.lax import linalg
    except ImportError:
        batching = linalg = None
    table = getattr(batching, "fancy_primitive_batchers", None)
    if table is None:
        warnings.warn(
            "dgpirl_ppl: this JAX has no jax._src.interpreters.batching."
            "fancy_primitive_batchers, so batched fits on CPU keep JAX's batched LAPACK "
            "calls, which hung jaxlib 0.10 on a two-thread CPU pool; if fit_batch hangs, "
            "pass lanes=1 or install the jax version pyproject.toml names",
            CompatibilityWarning,
            stacklevel=3,
        )
        return None
    prims = [getattr(linalg, n) for n in _LAPACK_PRIMITIVES if hasattr(linalg, n)]
    caches = [getattr(batching, n, None) for n in ("_batch_jaxpr2", "_batch_jaxpr_axes")]
    return table, prims, [c for c in caches if hasattr(c, "cache_clear")]


@contextlib.contextmanager
def lapack_unbatched():
    """While active, ``vmap`` turns a LAPACK call into a loop of unbatched calls.

    A batched triangular solve (or Cholesky) on XLA:CPU runs in chunks on the
    intra-op pool and blocks the pool thread that issued it, so two of them
    ready at once on a two-thread pool hang the process for ever (jaxlib
    0.10). Traced under this context, a vmapped program calls LAPACK once per
    batch element instead (a ``lax.map``), as an unbatched program calls it,
    so each element gets the unbatched bits. It changes how JAX batches these
    primitives process-wide, so it is entered only around the trace of
    :func:`~dgpirl_ppl.inference.fit_batch`'s compiled program. With a JAX
    that lacks the private batching table it warns
    (:class:`CompatibilityWarning`) and changes nothing.
    """
    internals = _batching_internals()
    if internals is None:
        yield
        return
    table, prims, caches = internals
    saved = {prim: table.get(prim) for prim in prims}
    for c in caches:  # start and end with the batched-jaxpr caches empty
        c.cache_clear()
    for prim in prims:
        table[prim] = functools.partial(_looped, prim)
    try:
        yield
    finally:
        for prim, rule in saved.items():
            if rule is None:
                table.pop(prim, None)
            else:
                table[prim] = rule
        for c in caches:
            c.cache_clear()


def _looped(prim, axis_data, vals, dims, **params):
    """Batching rule: ``prim`` on each element of the batch (a ``lax.map``), stacked.

    A loop rather than a Python unrolling, so the compiled program has one call
    of the primitive whatever the batch size (compilation does not grow with it).
    """
    if all(d is None for d in dims):
        out = prim.bind(*vals, **params)
        return (out, [None] * len(out)) if prim.multiple_results else (out, None)
    batched = [i for i, d in enumerate(dims) if d is not None]

    def one(slices):
        args = list(vals)
        for i, x in zip(batched, slices, strict=True):
            args[i] = x
        return prim.bind(*args, **params)

    out = lax.map(one, [jnp.moveaxis(vals[i], dims[i], 0) for i in batched])
    return (list(out), [0] * len(out)) if prim.multiple_results else (out, 0)


# ---------------------------------------------------------------- JAX: distributed


def coordination_client() -> Any:
    """The ``jax.distributed`` coordination service's client (its key-value store).

    Raises:
        CompatibilityError: this JAX keeps it elsewhere, or ``jax.distributed``
            was not initialised.
    """
    try:
        from jax._src import distributed

        client = distributed.global_state.client
    except (ImportError, AttributeError) as err:
        raise CompatibilityError(
            "dgpirl_ppl: jax._src.distributed.global_state.client is missing in this JAX; "
            "multi-process sweeps (devices='global') need the jax version pyproject.toml names"
        ) from err
    if client is None:
        raise RuntimeError("jax.distributed.initialize() has not been called in this process")
    return client


# ---------------------------------------------------------------- NumPyro


def _numpyro_optim_base() -> type:
    try:
        from numpyro.optim import _NumPyroOptim
    except ImportError as err:
        raise CompatibilityError(
            "dgpirl_ppl: numpyro.optim._NumPyroOptim is missing in this NumPyro, so its "
            "optimisers cannot be told from optax's; pass an optax optimiser or install the "
            "numpyro version pyproject.toml names"
        ) from err
    return _NumPyroOptim


def is_numpyro_optimizer(optimizer: Any) -> bool:
    """Whether ``optimizer`` is one of ``numpyro.optim``'s (Adam, Minimize, ...)."""
    return isinstance(optimizer, _numpyro_optim_base())


def masked_distribution_mask(fn: Any) -> Any:
    """The mask of a ``numpyro.distributions.MaskedDistribution`` (an array or bool)."""
    try:
        return fn._mask
    except AttributeError as err:
        raise CompatibilityError(
            "dgpirl_ppl: numpyro's MaskedDistribution has no _mask in this NumPyro; "
            "PaperBound cannot mask a site's KL term"
        ) from err


def autoguide_unpack_and_constrain(guide: Any, z: Any, params: dict) -> dict:
    """An ``AutoContinuous`` guide's flat latent ``z`` as the model's constrained sites."""
    method = getattr(guide, "_unpack_and_constrain", None)
    if method is None:
        raise CompatibilityError(
            f"dgpirl_ppl: {type(guide).__name__} has no _unpack_and_constrain in this "
            "NumPyro; the Laplace posterior needs the numpyro version pyproject.toml names"
        )
    return method(z, params)


# ---------------------------------------------------------------- gymnasium


def cliff_cells(env: Any) -> Any:
    """CliffWalking's (rows, cols) boolean map of the cliff (``env.unwrapped._cliff``).

    Args:
        env: a ``CliffWalkingEnv``, wrapped or not.
    """
    cliff = getattr(getattr(env, "unwrapped", env), "_cliff", None)
    if cliff is None:
        raise CompatibilityError(
            "dgpirl_ppl: this gymnasium's CliffWalkingEnv has no _cliff; pass features= "
            "of your own for CliffWalking"
        )
    return cliff
