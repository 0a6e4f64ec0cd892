"""Reward models as NumPyro programs: ``maxent`` (linear), ``gpirl``, ``dgpirl`` (any depth).

Every model has the signature ``model(features, mdp, demos=None, **options)``,
records ``numpyro.deterministic("reward", r)`` with r of shape (S,), and
observes (or, with ``demos=None``, simulates) the demonstrations at the site
``"demos"`` in the plate ``"demonstrations"``.
"""

from __future__ import annotations

from .deepgp import dgpirl
from .gpirl import gpirl
from .maxent import maxent

__all__ = ["dgpirl", "gpirl", "maxent"]
