"""Test configuration: float64 numerics, a compilation cache shared by the run, slow tests first.

The library never flips ``jax_enable_x64``; the tests do, here, for themselves.
float32 behaviour is tested with explicitly float32 inputs.

Compilation dominates this suite (a fit of a tiny world compiles for seconds
and runs for milliseconds), and many tests compile the same program again in
another process: the command-line and sweep subprocesses, the notebook
kernels, the xdist workers. JAX's persistent compilation cache, in one
temporary folder for the whole run (made by the first process, inherited by
every child through ``JAX_COMPILATION_CACHE_DIR``, removed at the end),
compiles each of them once. Set ``JAX_COMPILATION_CACHE_DIR`` yourself to
keep a cache between runs; ``DGPIRL_TEST_NO_CACHE=1`` turns it off. For the
same reason XLA compiles without its fusion emitters and LLVM optimisation
(``XLA_FLAGS``, inherited by the children too; ``DGPIRL_TEST_DEFAULT_XLA=1``
keeps XLA's defaults): on 2 cores that halves the suite's time.

With ``pytest -n`` (pytest-xdist; the README's command uses a worker per
core, at most four) the tests known to take longest -- the notebook runs,
then those marked ``heavy`` -- are handed out first, so no worker is left
with one of them at the end.
"""

from __future__ import annotations

import os
import shutil
import tempfile

os.environ.setdefault("MPLBACKEND", "Agg")

# Compile fast rather than run fast: the suite's programs run for milliseconds,
# and XLA's fusion emitters and LLVM optimisation double a fit's compile time
# (a 3-step AutoNormal fit of dgpirl: 32 s -> 16 s, the same loss to the digit).
# Flags already in XLA_FLAGS come after ours, so they win.
_FAST_COMPILE = "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=0"
_XLA_FLAGS = os.environ.get("XLA_FLAGS", "")
if not os.environ.get("DGPIRL_TEST_DEFAULT_XLA") and not _XLA_FLAGS.startswith(_FAST_COMPILE):
    # (children inherit the flags already prepended: add them once)
    os.environ["XLA_FLAGS"] = f"{_FAST_COMPILE} {_XLA_FLAGS}".strip()

_OWN_CACHE = None
if not os.environ.get("DGPIRL_TEST_NO_CACHE") and "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_CACHE = tempfile.mkdtemp(prefix="dgpirl-ppl-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_CACHE  # children inherit it
    # cache every compile that takes noticeable time (JAX's default is 1 s)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)


@pytest.fixture
def without_persistent_cache():
    """JAX's persistent compilation cache off for one test, back on after it: the
    tests of one module crashed jaxlib's executable (de)serialisation (a
    segmentation fault in the cache) five times in full runs of the suite, never
    alone (DESIGN-NOTES.md, "One test module of the suite without the persistent
    cache")."""
    from jax.experimental.compilation_cache import compilation_cache

    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()  # JAX decides once whether it uses the cache
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", before)
        compilation_cache.reset_cache()


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "heavy: among the slowest tests (scheduled first under pytest -n)"
    )


def pytest_collection_modifyitems(config, items):
    def rank(item):
        if item.originalname == "test_notebook_runs_small":
            return 0
        return 1 if item.get_closest_marker("heavy") else 2

    items.sort(key=rank)  # stable: the collection order within each rank


def pytest_unconfigure(config):
    # the process that made the cache folder removes it (xdist workers did not make it)
    if _OWN_CACHE is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


def pytest_xdist_auto_num_workers(config):
    # ``-n auto``: one worker per core, at most four (each holds a JAX runtime
    # and, for the notebooks, a kernel: about 2 GB)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(4, cores or 1))
