"""Kernels and sparse-GP algebra for GPIRL and DGP-IRL.

* :mod:`~dgpirl_ppl.gp.kernels`: the ARD squared-exponential kernel in the IRL
  toolkit's convention (``k = beta exp(-0.5 sum_d Lambda_d (x_d - x'_d)^2)``,
  ``Lambda`` the inverse squared lengthscales), its uniform-noise variant, and
  the authors' data-driven defaults; an ARD Matérn-5/2 kernel with the same interface.
* :mod:`~dgpirl_ppl.gp.linalg`: jitter, Cholesky solves, log-determinants,
  Gaussian log densities and KL divergences.
* :mod:`~dgpirl_ppl.gp.sparse`: ``A = K_XW K_WW^-1``, the FITC diagonal, the
  moments of a latent layer for any kernel, the DTC mean and the closed-form
  optimal covariance of q(V).
* :mod:`~dgpirl_ppl.gp.inducing`: choosing the inducing states.

Everything except inducing selection is pure ``jax.numpy``: jittable,
differentiable, and dtype-preserving (no global x64 switch is flipped here).
"""

from __future__ import annotations

from dgpirl_ppl.gp.inducing import INDUCING_METHODS, select_inducing
from dgpirl_ppl.gp.kernels import (
    ARDMatern52,
    ARDSquaredExponential,
    KernelDefaults,
    ard_se,
    ard_se_diag,
    ard_se_gram,
    default_hyperparameters,
    noise_factor,
    scaled_squared_distance,
)
from dgpirl_ppl.gp.linalg import (
    JITTER_SCALE,
    add_jitter,
    check_cholesky,
    cho_solve,
    cholesky,
    gaussian_logpdf,
    jitter,
    kl_gaussians,
    kl_gaussians_columns,
    kl_gaussians_sum,
    logdet_from_cholesky,
    solve_lower,
)
from dgpirl_ppl.gp.sparse import (
    LayerMoments,
    OptimalCovariance,
    conditional_mean_matrix,
    dtc_factors,
    dtc_mean,
    fitc_diagonal,
    fitc_scale,
    layer_moments,
    optimal_inducing_covariance,
)

__all__ = [
    "ARDMatern52",
    "ARDSquaredExponential",
    "INDUCING_METHODS",
    "JITTER_SCALE",
    "KernelDefaults",
    "LayerMoments",
    "OptimalCovariance",
    "add_jitter",
    "ard_se",
    "ard_se_diag",
    "ard_se_gram",
    "check_cholesky",
    "cho_solve",
    "cholesky",
    "conditional_mean_matrix",
    "default_hyperparameters",
    "dtc_factors",
    "dtc_mean",
    "fitc_diagonal",
    "fitc_scale",
    "gaussian_logpdf",
    "jitter",
    "kl_gaussians",
    "kl_gaussians_columns",
    "kl_gaussians_sum",
    "layer_moments",
    "logdet_from_cholesky",
    "noise_factor",
    "optimal_inducing_covariance",
    "scaled_squared_distance",
    "select_inducing",
    "solve_lower",
]
