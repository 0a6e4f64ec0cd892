"""Restart sets: whether a list of fits are restarts of one fit, so that each can be a chain.

:func:`~dgpirl_ppl.inference.to_inference_data` makes one chain of each fit
of a restart set (a list or tuple of FitResults of the same model on the
same data from different starts); these are the checks it runs first, each
``ValueError`` naming the first difference from ``fits[0]``.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from .result import FitResult


def _restart_set(result: Any) -> list[FitResult] | None:
    """The fits of a FitResult or a list/tuple of them; None for any other result."""
    if isinstance(result, FitResult):
        return [result]
    if not isinstance(result, list | tuple):
        return None
    if not result:
        raise ValueError("result: an empty list of fits (a restart set needs at least one)")
    for i, r in enumerate(result):
        if not isinstance(r, FitResult):
            raise TypeError(
                "result must be an MCMCResult, LaplaceResult, FitResult, a list of FitResults "
                f"or a dict of samples; got a {type(result).__name__} whose item {i} is of type "
                f"{type(r).__name__}"
            )
    return list(result)


def _name(obj: Any) -> str:
    return getattr(obj, "__name__", type(obj).__name__)


def _same_leaf(a: Any, b: Any) -> bool:
    if a is b:
        return True
    numeric = (np.ndarray, jax.Array, np.generic, int, float, complex)
    if isinstance(a, numeric) and isinstance(b, numeric):
        return np.shape(a) == np.shape(b) and bool(np.array_equal(np.asarray(a), np.asarray(b)))
    try:
        return bool(a == b)
    except Exception:  # an object without a usable ==
        return False


def _same(a: Any, b: Any) -> bool:
    """Whether two model arguments are equal: the same pytree structure, equal leaves."""
    if a is b:
        return True
    leaves_a, tree_a = jax.tree.flatten(a)
    leaves_b, tree_b = jax.tree.flatten(b)
    if tree_a != tree_b:
        return False
    return all(_same_leaf(x, y) for x, y in zip(leaves_a, leaves_b, strict=True))


def _check_restart_set(fits: list[FitResult]) -> None:
    """The fits share the model, the guide's type, the param sites and the data;
    ``ValueError`` naming the first difference from ``fits[0]``."""
    first = fits[0]
    for i, f in enumerate(fits[1:], start=1):
        where = f"result: fits[{i}] is not a restart of fits[0]"
        if f.model is not first.model:
            raise ValueError(
                f"{where}: it fits another model ({_name(f.model)}, fits[0]: {_name(first.model)})"
            )
        if type(f.guide) is not type(first.guide):
            raise ValueError(
                f"{where}: its guide's type is {type(f.guide).__name__}, "
                f"fits[0]'s {type(first.guide).__name__}"
            )
        if set(f.params) != set(first.params):
            extra, lacks = (
                sorted(set(f.params) - set(first.params)),
                sorted(set(first.params) - set(f.params)),
            )
            raise ValueError(
                f"{where}: its param sites differ (not in fits[0]: {extra}; missing: {lacks})"
            )
        for k, v in first.params.items():
            if np.shape(f.params[k]) != np.shape(v):
                raise ValueError(
                    f"{where}: its param site {k!r} has shape {np.shape(f.params[k])}, "
                    f"fits[0]'s {np.shape(v)}"
                )
        if f.model_args is not None and first.model_args is not None:
            a, b = tuple(f.model_args), tuple(first.model_args)
            if len(a) != len(b):
                raise ValueError(
                    f"{where}: it was fitted with {len(a)} positional argument(s), "
                    f"fits[0] with {len(b)}"
                )
            for j, (x, y) in enumerate(zip(a, b, strict=True)):
                if not _same(x, y):
                    raise ValueError(f"{where}: its model_args[{j}] (the data) differ")
        if f.model_kwargs is not None and first.model_kwargs is not None:
            a, b = dict(f.model_kwargs), dict(first.model_kwargs)
            for k in sorted(set(a) | set(b), key=str):
                if k not in a or k not in b or not _same(a[k], b[k]):
                    raise ValueError(f"{where}: its model_kwargs[{k!r}] differ")


def _check_site_shapes(draws: list[dict[str, np.ndarray]]) -> None:
    """Every fit's posterior draws have the same sites and per-draw shapes."""
    first = draws[0]
    for i, d in enumerate(draws[1:], start=1):
        where = f"result: fits[{i}] is not a restart of fits[0]"
        if set(d) != set(first):
            raise ValueError(
                f"{where}: its posterior sites differ (not in fits[0]: "
                f"{sorted(set(d) - set(first))}; missing: {sorted(set(first) - set(d))})"
            )
        for k, v in first.items():
            if np.shape(d[k])[1:] != np.shape(v)[1:]:
                raise ValueError(
                    f"{where}: its site {k!r} has shape {np.shape(d[k])[1:]}, "
                    f"fits[0]'s {np.shape(v)[1:]}"
                )
