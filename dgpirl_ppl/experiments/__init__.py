"""The evaluation protocol: fit any method, score it, sweep settings, report."""

from __future__ import annotations

from .methods import GUIDES, METHODS, RewardModel, run_method

__all__ = ["GUIDES", "METHODS", "RewardModel", "run_method"]
