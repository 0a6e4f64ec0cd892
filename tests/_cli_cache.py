"""The command-line tests' shared fixture: no test writes to the user's JAX cache."""

from __future__ import annotations

import os

import pytest

CACHE_SETTINGS = ("jax_compilation_cache_dir", "jax_enable_compilation_cache",
                  "jax_persistent_cache_min_compile_time_secs")  # fmt: skip


@pytest.fixture(autouse=True)
def _no_user_cache(monkeypatch, tmp_path_factory):
    """The commands run here keep their compiled programs in the test run's cache
    (conftest's ``JAX_COMPILATION_CACHE_DIR``) or, without one, in a temporary
    folder, never the user's; JAX's cache settings are put back after each test."""
    import jax

    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg")))
    saved = {k: getattr(jax.config, k) for k in CACHE_SETTINGS}
    yield
    if any(getattr(jax.config, k) != v for k, v in saved.items()):
        from jax.experimental.compilation_cache import compilation_cache

        for k, v in saved.items():
            jax.config.update(k, v)
        compilation_cache.reset_cache()
