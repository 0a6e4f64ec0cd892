"""Inference for the reward models.

* :class:`PaperGuide` and :class:`PaperBound`: the paper's variational family
  and its exact lower bound, as a NumPyro guide and SVI loss.
* :func:`fit`: SVI with restarts, early stopping and rejected non-finite steps.
* :func:`fit_gpirl`: GPIRL as the original toolkit fits it (random restarts,
  its L-BFGS).
* :func:`run_nuts`, :func:`laplace`: NUTS and the Laplace approximation on the
  same model programs.
* :func:`predict_reward`, :func:`sample_posterior`: the fitted reward (point
  or draws) on the training world or a new one.
* :func:`laplace_posterior`, :func:`nuts_posterior`, :func:`posterior_rewards`:
  a posterior over rewards at a fit (Laplace in seconds, or NUTS), and its draws.
* :func:`set_blas_threads` / :func:`get_blas_threads`: BLAS's threads during fits (default 1).
* :func:`init_to_declared`: the blocks' declared starts, as an autoguide's
  ``init_loc_fn`` or NUTS's ``init_strategy``.
* :func:`to_inference_data`: ArviZ; :func:`identified_diagnostics`: R-hat and ESS
  of the reward, the centred reward and the soft policy.
"""

from __future__ import annotations

from .engine._threads import get_blas_threads, set_blas_threads
from .engine.batch import fit_batch
from .engine.fit import FitResult, fit
from .engine.gpirl_scheme import fit_gpirl
from .engine.initialization import init_to_declared
from .posteriors.arviz_io import identified_diagnostics, to_inference_data
from .posteriors.mcmc import LaplaceResult, MCMCResult, init_to_gaussian, laplace, run_nuts
from .posteriors.posterior import sample_posterior
from .posteriors.predict import bound_terms, point_values, predict_reward
from .posteriors.reward_draws import nuts_posterior, posterior_rewards
from .posteriors.reward_posterior import LaplaceGuide, LinearizedReward, laplace_posterior
from .variational.bound import PaperBound
from .variational.guides import PaperGuide

__all__ = [
    "FitResult",
    "LaplaceGuide",
    "LaplaceResult",
    "LinearizedReward",
    "MCMCResult",
    "PaperBound",
    "bound_terms",
    "PaperGuide",
    "fit",
    "fit_batch",
    "fit_gpirl",
    "identified_diagnostics",
    "init_to_declared",
    "init_to_gaussian",
    "laplace",
    "laplace_posterior",
    "nuts_posterior",
    "posterior_rewards",
    "point_values",
    "predict_reward",
    "run_nuts",
    "sample_posterior",
    "get_blas_threads",
    "set_blas_threads",
    "to_inference_data",
]
