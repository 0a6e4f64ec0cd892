"""The evaluation protocol, sweeps and the paper's figures.

* :func:`run_method`: fit any method (MaxEnt, GPIRL, DGP-IRL, MMP, MWAL,
  LEARCH or a user's NumPyro model and guide) with its recommended settings;
  :func:`run_method_batch`: the same over many problems, fitted together.
* :func:`run_setting`, :func:`sweep`, :func:`aggregate`, :func:`load_results`:
  the protocol (training and transfer EVD, speeding probability, seconds),
  streamed to a JSONL file row by row and resumable, and its mean ± std tables.
* :func:`report`: the EVD curves, reward maps, speeding box plot and markdown
  table of a results file; :func:`latent_figure`: the paper's Figure 5.
* :class:`ConvergenceWarning`: what run_method warns of a fit that is probably
  not the answer (:func:`loss_still_falling`, :func:`policy_agreement`,
  :func:`terminal_reach`: checks that need no true reward).
"""

from __future__ import annotations

from .batched import batchable, common_inducing_size, run_method_batch
from .diagnostics import ConvergenceWarning, loss_still_falling, policy_agreement, terminal_reach
from .latent import latent_figure, latent_points
from .methods import (
    BINARY_FEATURES_DGPIRL,
    GUIDES,
    METHODS,
    RewardModel,
    binary_features,
    recommended_options,
    run_method,
)
from .protocol import (
    DEFAULT_SIZES,
    TRANSFER_SEED,
    WORLDS,
    SettingResult,
    evaluate_setting,
    make_world,
    run_setting,
)
from .report import aggregate, markdown_table, report
from .results import load_results, row_key
from .sweeps import sweep

__all__ = [
    "BINARY_FEATURES_DGPIRL",
    "ConvergenceWarning",
    "loss_still_falling",
    "policy_agreement",
    "terminal_reach",
    "DEFAULT_SIZES",
    "GUIDES",
    "METHODS",
    "RewardModel",
    "SettingResult",
    "TRANSFER_SEED",
    "WORLDS",
    "aggregate",
    "batchable",
    "binary_features",
    "evaluate_setting",
    "latent_figure",
    "latent_points",
    "load_results",
    "make_world",
    "markdown_table",
    "report",
    "recommended_options",
    "row_key",
    "run_method",
    "run_method_batch",
    "common_inducing_size",
    "run_setting",
    "sweep",
]
