"""The default point fit of a program, for the posteriors that start from one."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import optax
from numpyro.infer import Trace_ELBO
from numpyro.infer.autoguide import AutoDelta

from ...models.structure import structure_of
from ..engine.fit import fit
from ..engine.result import FitResult
from ..variational.bound import PaperBound
from ..variational.guides import PaperGuide

__all__ = ["point_fit", "as_fit"]


def point_fit(
    model: Callable, *args: Any, steps: int = 500, seed: int = 0, progress: bool = False, **kwargs
) -> FitResult:
    """Fit a program as ``run_method`` fits a user's model: PaperGuide + PaperBound
    (Adam at 0.05) where it has latent layers, AutoDelta (Adam at 0.02) otherwise.

    Args:
        model: the program.
        *args: the program's positional arguments (features, mdp, demos).
        steps: Adam steps.
        seed: the fit's seed.
        progress: a progress bar.
        **kwargs: the program's keyword arguments (passed to :func:`fit` as
            model keyword arguments).
    """
    if structure_of(model, *args, **kwargs).deep_gp:
        guide, loss, lr = PaperGuide(model), PaperBound(), 0.05
    else:
        guide, loss, lr = AutoDelta(model), Trace_ELBO(), 0.02
    return fit(model, guide, *args, steps=steps, optimizer=optax.adam(lr), loss=loss, seed=seed,
               progress=progress, **kwargs)  # fmt: skip


def as_fit(fit_or_model: Any, args: tuple, model_kwargs: dict | None, name: str) -> Any:
    """``fit_or_model`` itself if it is a fit, else :func:`point_fit` of the model on ``args``."""
    if hasattr(fit_or_model, "params") and hasattr(fit_or_model, "model"):
        if args or model_kwargs:
            raise TypeError(f"{name}: a fit carries its own arguments; pass the fit alone")
        return fit_or_model
    if not callable(fit_or_model):
        raise TypeError(
            f"{name} takes a fit (FitResult) or a model and its data (model, features, mdp, "
            f"demos); got {type(fit_or_model).__name__}"
        )
    if not args:
        raise TypeError(f"{name}(model, ...) needs the model's data: (model, features, mdp, demos)")
    return point_fit(fit_or_model, *args, **(model_kwargs or {}))
