"""Where each restart of a fit starts: ``init_params`` as one start per restart,
checked, and the warning when two restarts would repeat one run."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .result import FitResult


def _same_values(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether two parameter dicts hold the same arrays."""
    return a.keys() == b.keys() and all(
        np.shape(a[k]) == np.shape(b[k]) and np.array_equal(np.asarray(a[k]), np.asarray(b[k]))
        for k in a
    )


def _first_same(start: Mapping[str, Any], earlier: list) -> int | None:
    """The first of the ``earlier`` restarts' starts with the same values as ``start``."""
    return next((j for j, s in enumerate(earlier) if _same_values(start, s)), None)


def _as_init(value: Any, where: str) -> dict[str, jax.Array]:
    if isinstance(value, FitResult):
        value = value.params
    if not isinstance(value, Mapping):
        raise TypeError(
            f"{where} must be a dict of parameter values or a FitResult; got {type(value).__name__}"
        )
    return {k: jnp.asarray(v) for k, v in value.items()}


def _restart_inits(init_params: Any, restarts: int) -> list[dict[str, jax.Array] | None]:
    """``init_params`` as one start (or None) per restart."""
    if init_params is None:
        return [None] * restarts
    if isinstance(init_params, list | tuple):
        if len(init_params) != restarts:
            raise ValueError(
                f"init_params has {len(init_params)} entries but restarts={restarts}: "
                "give one dict (or FitResult) per restart, or a single one for all"
            )
        return [_as_init(v, f"init_params[{i}]") for i, v in enumerate(init_params)]
    if not isinstance(init_params, Mapping | FitResult):
        raise TypeError(
            "init_params must be a dict of parameter values, a FitResult, or a list/tuple of "
            f"them (one per restart); got {type(init_params).__name__}"
        )
    one = _as_init(init_params, "init_params")
    return [one] * restarts


def _check_same_structure(start: Mapping, first: Mapping, r: int) -> None:
    """Restarts share one compiled step function: their parameters must agree in form."""
    if start.keys() != first.keys():
        raise ValueError(
            f"restart {r + 1} has parameters {sorted(start)} but restart 1 has {sorted(first)}; "
            "every restart's init_params must give the same parameters"
        )
    for k in first:
        a, b = start[k], first[k]
        if jnp.shape(a) != jnp.shape(b) or jnp.result_type(a) != jnp.result_type(b):
            raise ValueError(
                f"restart {r + 1}'s parameter {k!r} has shape {jnp.shape(a)} and dtype "
                f"{jnp.result_type(a)}, restart 1's has {jnp.shape(b)} and {jnp.result_type(b)}; "
                "the restarts share one compiled step function, so every restart's "
                "init_params must have the same shapes and dtypes"
            )


def _same_start_message(r: int, same: int, guide: Any, inits: list) -> str:
    head = f"restart {r + 1} starts from the same values as restart {same + 1}: "
    if inits[r] is not None and inits[r] is inits[same]:
        return head + (
            "one init_params dict starts every restart there, so with a deterministic "
            "loss every restart repeats one run; pass a list of starts, one per restart"
        )
    if inits[r] is not None:
        return head + (
            f"init_params[{same}] and init_params[{r}] give the same values, so with a "
            "deterministic loss they repeat one run"
        )
    return head + (
        f"{getattr(guide, '__name__', type(guide).__name__)} initialises without "
        "the random key, so with a deterministic loss (e.g. PaperBound) every "
        "restart repeats one run; give init_params one start per restart, or vary "
        "a model option (e.g. seed) between calls instead"
    )
