"""Test configuration: the suite checks numerics in float64.

The library never flips ``jax_enable_x64``; the tests do, here, for themselves.
float32 behaviour is tested with explicitly float32 inputs.
"""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
