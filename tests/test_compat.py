"""The private JAX / NumPyro / gymnasium names the library uses: all in ``_compat``, all present.

When a JAX or NumPyro upgrade fails here, :data:`dgpirl_ppl._compat.PRIVATE_NAMES`
says what each name is for and what to check.
"""

from __future__ import annotations

import importlib
import re
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from dgpirl_ppl import _compat

PACKAGE = Path(__file__).resolve().parents[1] / "dgpirl_ppl"

#: What a use of a private name looks like in the source.
PRIVATE_USE = re.compile(
    r"jax\._src|numpyro\.[a-z_.]*\._[a-z]|\._mask\b|\._cliff\b|_NumPyroOptim"
    r"|\b\w+\._unpack_and_constrain\b"
)


def test_private_names_are_used_only_in_compat():
    uses = [
        f"{path.relative_to(PACKAGE)}:{n}: {line.strip()}"
        for path in sorted(PACKAGE.rglob("*.py"))
        if path.name != "_compat.py"
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if PRIVATE_USE.search(line)
    ]
    assert not uses, "private names outside dgpirl_ppl/_compat.py:\n" + "\n".join(uses)


def _resolve(dotted: str):
    """A module or a class inside one, from its dotted path."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(dotted)


@pytest.mark.parametrize(
    "entry", _compat.PRIVATE_NAMES, ids=[f"{e.module}:{e.name}" for e in _compat.PRIVATE_NAMES]
)
def test_every_private_name_exists_in_the_installed_versions(entry):
    if entry.module.startswith("gymnasium"):
        pytest.importorskip("gymnasium")
    owner = _resolve(entry.module)
    if entry.name == "_cliff":  # an instance attribute, set in __init__
        import gymnasium

        owner = gymnasium.make("CliffWalking-v1").unwrapped
    if entry.name == "_mask":
        owner = dist.Normal(0.0, 1.0).mask(jnp.array(True))
        assert isinstance(owner, dist.MaskedDistribution)
    names = [n.strip() for n in entry.name.split(",")]
    for name in names:
        obj = owner
        for attr in name.split("."):
            assert hasattr(obj, attr), f"{entry.module}.{name} is gone: {entry.why}"
            obj = getattr(obj, attr)
    assert entry.used_by in _compat.__all__
    assert entry.why and entry.tracks


def test_lapack_unbatched_restores_jax_batching_rules():
    from jax._src.interpreters import batching
    from jax._src.lax import linalg

    before = batching.fancy_primitive_batchers.get(linalg.cholesky_p)
    a = jnp.eye(3)[None].repeat(2, 0) * jnp.array([2.0, 3.0])[:, None, None]
    with _compat.lapack_unbatched():
        assert batching.fancy_primitive_batchers[linalg.cholesky_p] is not before
        inside = jax.vmap(jnp.linalg.cholesky)(a)
    assert batching.fancy_primitive_batchers.get(linalg.cholesky_p) is before
    np.testing.assert_allclose(inside, jax.vmap(jnp.linalg.cholesky)(a))


def test_lapack_unbatched_warns_when_the_batching_table_is_missing(monkeypatch):
    from jax._src.interpreters import batching

    monkeypatch.delattr(batching, "fancy_primitive_batchers")
    _compat._batching_internals.cache_clear()
    try:
        with pytest.warns(_compat.CompatibilityWarning, match="fancy_primitive_batchers"):
            with _compat.lapack_unbatched():
                pass
    finally:
        monkeypatch.undo()
        _compat._batching_internals.cache_clear()


def test_the_numpyro_fences_answer():
    import numpyro.optim
    import optax

    assert _compat.is_numpyro_optimizer(numpyro.optim.Adam(1e-2))
    assert not _compat.is_numpyro_optimizer(optax.adam(1e-2))
    mask = jnp.array([True, False])
    masked = dist.Normal(jnp.zeros(2), 1.0).mask(mask)
    np.testing.assert_array_equal(_compat.masked_distribution_mask(masked), mask)
    with pytest.raises(_compat.CompatibilityError, match="_mask"):
        _compat.masked_distribution_mask(object())
    with pytest.raises(_compat.CompatibilityError, match="_unpack_and_constrain"):
        _compat.autoguide_unpack_and_constrain(object(), None, {})


def test_coordination_client_outside_a_distributed_run_says_so():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(RuntimeError, match="jax.distributed.initialize"):
            _compat.coordination_client()
