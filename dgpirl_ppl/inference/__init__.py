"""Inference for the reward models: the paper's guide and bound, fitting, prediction.

* :class:`PaperGuide` and :class:`PaperBound`: the paper's variational family
  and its exact lower bound, as a NumPyro guide and SVI loss.
* :func:`predict_reward`: the fitted reward on a (new) world, through the
  model and the guide.
"""

from __future__ import annotations

from .bound import PaperBound, bound_terms
from .guides import PaperGuide
from .predict import point_values, predict_reward

__all__ = ["PaperBound", "PaperGuide", "bound_terms", "point_values", "predict_reward"]
