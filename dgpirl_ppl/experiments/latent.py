"""The paper's Figure 5: states in the input space X and in DGP-IRL's latent space D.

From a fit folder written by ``dgpirl-ppl fit --method dgpirl`` (``result.json``
and ``fit.npz``): rebuild the world, reload the fit, take the guide's point
value of the first latent layer, D~ = A v~ (the paper's q(D)), and draw the
states along two input dimensions (the two highest-variance features) and two
latent dimensions (the first two principal components of D~), coloured by the
true reward.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .. import models, plotting
from ..inference import point_values
from .methods import GUIDES
from .protocol import make_world

__all__ = ["latent_figure", "latent_points", "load_fit"]

_GUIDE_CLASSES = {cls.__name__: cls for cls in GUIDES.values()}


def load_fit(fit_dir: str | os.PathLike) -> tuple[dict[str, Any], Any, Any]:
    """Read a fit folder: its ``result.json``, the reloaded fit and its world.

    Returns:
        ``(result, fit_result, world)``.
    """
    from ..inference.engine.fit import FitResult

    fit_dir = Path(fit_dir)
    result_file, fit_file = fit_dir / "result.json", fit_dir / "fit.npz"
    if not result_file.exists():
        raise ValueError(f"fit: no result.json in {fit_dir}")
    result = json.loads(result_file.read_text(encoding="utf-8"))
    if not fit_file.exists():
        raise ValueError(f"fit: no fit.npz in {fit_dir} (a baseline's fit has no latent space)")
    algorithm = result.get("algorithm", result.get("method"))
    model = getattr(models, str(algorithm), None)
    if model is None:
        raise ValueError(f"fit: cannot rebuild the model of method {algorithm!r}")
    guide_name = (result.get("settings") or {}).get("guide", "PaperGuide")
    if guide_name not in _GUIDE_CLASSES:
        raise ValueError(
            f"fit: unknown guide {guide_name!r}; expected one of {sorted(_GUIDE_CLASSES)}"
        )
    guide = _GUIDE_CLASSES[guide_name](model)
    fit_result = FitResult.load(fit_file, model=model, guide=guide)
    world = make_world(
        result["world"], result["size"], result["seed"], **(result.get("world_options") or {})
    )
    return result, fit_result, world


def _pca(x: np.ndarray, k: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The first ``k`` principal-component scores of ``x`` (zero-padded) and their shares."""
    centred = x - x.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    scores = centred @ vt[:k].T
    share = s[:k] ** 2 / max(float(np.sum(s**2)), 1e-300)
    if scores.shape[1] < k:
        pad = k - scores.shape[1]
        scores = np.pad(scores, ((0, 0), (0, pad)))
        share = np.pad(share, (0, pad))
    return scores, share


def latent_points(fit_dir: str | os.PathLike, *, jitter: float = 0.15, seed: int = 0) -> dict:
    """The coordinates Figure 5 draws.

    Args:
        fit_dir: a folder written by ``dgpirl-ppl fit`` for a DGP-IRL method.
        jitter: for a feature with three or fewer distinct values (binary
            world), add uniform noise of this fraction of its spread so that
            coinciding states stay visible.
        seed: the jitter's seed.

    Returns:
        ``{"inputs": (S, 2), "latent": (S, 2), "reward": (S,), "input_labels",
        "latent_labels", "D": (S, m1) the latent point values, "world"}``.
    """
    result, fit_result, world = load_fit(fit_dir)
    args = fit_result.model_args
    if not args:
        args = (world.features, world.mdp, None)
    values = point_values(
        fit_result.guide, fit_result.params, *args, **(fit_result.model_kwargs or {})
    )
    if "D" not in values:
        values = fit_result.guide.median(fit_result.params)
    if "D" not in values:
        raise ValueError(f"fit: {fit_dir} holds no latent layer 'D' (is it a DGP-IRL fit?)")
    D = np.asarray(values["D"], dtype=np.float64)
    X = np.asarray(world.features, dtype=np.float64)
    cols = np.argsort(-X.var(axis=0), kind="stable")[:2]
    inputs = X[:, cols].copy()
    rng = np.random.default_rng(seed)
    for j in range(inputs.shape[1]):
        col = inputs[:, j]
        if np.unique(col).size <= 3:
            spread = float(np.ptp(col)) or 1.0
            inputs[:, j] = col + jitter * spread * rng.uniform(-1, 1, size=col.shape)
    latent, share = _pca(D)
    return dict(
        inputs=inputs,
        latent=latent,
        reward=np.asarray(world.reward, dtype=np.float64),
        input_labels=[f"feature {int(c)}" for c in cols],
        latent_labels=[f"D PC{i + 1} ({100 * s:.0f}%)" for i, s in enumerate(share)],
        D=D,
        world=world,
        result=result,
    )


def latent_figure(fit_dir: str | os.PathLike, **kwargs: Any):
    """Figure 5 for a DGP-IRL fit folder (see :func:`latent_points`).

    Args:
        fit_dir: a folder written by ``dgpirl-ppl fit`` for a DGP-IRL method.
        **kwargs: passed to :func:`latent_points` (``jitter``, ``seed``).

    Returns:
        The :class:`~matplotlib.figure.Figure`.
    """
    pts = latent_points(fit_dir, **kwargs)
    world = pts["result"]["world"]
    fig = plotting.plot_latent(
        pts["inputs"],
        pts["latent"],
        pts["reward"],
        input_labels=pts["input_labels"],
        latent_labels=pts["latent_labels"],
        titles=(f"input space X ({world})", f"latent space D (m1 = {pts['D'].shape[1]})"),
    )
    return fig
