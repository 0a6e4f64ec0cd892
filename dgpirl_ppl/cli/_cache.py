"""The command line's persistent compilation cache (on by default, ``--no-cache`` off).

Most of a small fit's seconds are XLA compiling its programs. JAX's persistent
compilation cache keeps the compiled programs on disk, so a second process
that compiles the same program (the same command again, the same world and
seed) loads it instead: the command line turns it on, in a user cache folder
(:func:`default_cache_dir`), unless ``JAX_COMPILATION_CACHE_DIR`` names
another (that one is used) or ``--no-cache`` is given (then no persistent
cache is used at all). The library itself never turns it on: a program that
imports it decides (``jax.config.update("jax_compilation_cache_dir", ...)``).

The folder may be deleted at any time; JAX does not bound its size here
(``JAX_COMPILATION_CACHE_MAX_SIZE``, in bytes, does, where the ``filelock``
package is installed).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

#: The smallest compile time (seconds) of a program the command line caches,
#: where ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` is not set (JAX's own
#: default is 1 s): all of them. Besides its steps a fit compiles about a hundred
#: small programs (eager operations, initialisation, evaluation) of tens of
#: milliseconds each; with 0.1 s they still took 6 of a warm demo's 20 s to
#: compile, with 0 1.2 s of 10 s, for a 1.3 MB folder (DESIGN-NOTES.md).
MIN_COMPILE_SECONDS = 0.0


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/dgpirl_ppl/jax``, by default ``~/.cache/dgpirl_ppl/jax``."""
    base = os.environ.get("XDG_CACHE_HOME") or ""
    root = Path(base) if os.path.isabs(base) else Path.home() / ".cache"
    return root / "dgpirl_ppl" / "jax"


def add_cache_flag(p: argparse.ArgumentParser) -> None:
    """``--no-cache``, for a command that compiles fits."""
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="do not keep compiled programs between runs (default: JAX's persistent "
        "compilation cache in $JAX_COMPILATION_CACHE_DIR where set, else in "
        f"{_shown(default_cache_dir())})",
    )


def _shown(path: Path) -> str:
    home = str(Path.home())
    text = str(path)
    return "~" + text[len(home) :] if text.startswith(home + os.sep) else text


def use_compilation_cache(enabled: bool) -> str | None:
    """Turn JAX's persistent compilation cache on (``enabled``) or off for this
    process, before its first compilation; return the folder in use (None: off).

    On: the folder ``JAX_COMPILATION_CACHE_DIR`` names (JAX reads it itself)
    or else :func:`default_cache_dir`, created, with
    :data:`MIN_COMPILE_SECONDS` as the smallest compile time kept unless
    ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` is set. Off: no
    persistent cache, whatever the environment says.
    """
    import jax

    if not enabled:
        jax.config.update("jax_enable_compilation_cache", False)
        _reset()
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # the user's (JAX reads it itself)
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    path = default_cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # e.g. a read-only home: run without the cache
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    _reset()
    return str(path)


def _reset() -> None:
    """Make JAX read the cache settings afresh (it does so once, at its first
    compilation: a no-op in a fresh process)."""
    try:
        from jax.experimental.compilation_cache import compilation_cache
    except ImportError:  # pragma: no cover
        return
    compilation_cache.reset_cache()
