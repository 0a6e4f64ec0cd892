"""The ARD squared-exponential kernel of GPIRL and DGP-IRL, its defaults, and a Matérn-5/2.

Convention (Levine's IRL toolkit, ``gpirlkernel.m``, reused unchanged by the
DGP-IRL authors' ``dgpUpdateStats.m``): the kernel is parameterised by its
variance ``beta`` (the toolkit's ``rbf_var``) and per-dimension *inverse squared
lengthscales* ``Lambda`` (the toolkit's ``inv_widths``), with the factor 1/2
outside the weighted distance::

    k(x, x') = beta * exp(-0.5 * sum_d Lambda_d (x_d - x'_d)^2)

so ``Lambda_d = 1 / ell_d^2`` for the usual lengthscale ``ell_d``.

The toolkit's *uniform-noise* variant (its default, ``warp_x = 0``) treats each
input as carrying a little noise: every pair of *different* inputs (different
indices, even if equal in value) gets the extra factor ``c = exp(-0.5 * s * sum_d Lambda_d)``, where ``s`` is the
toolkit's ``noise_var`` (its comment calls it ``2 sigma^2``)::

    K(X, X)[i, j] = beta * exp(-0.5 * sum_d Lambda_d (x_id - x_jd)^2) * (c if i != j else 1)
    K(X, X')[i, j] = c * beta * exp(-0.5 * sum_d Lambda_d (x_id - x'_jd)^2)

A cross-covariance between two different sets (``K_uf``, ``K_WX``, ``K_ZD``)
is scaled by ``c`` everywhere, even where two inputs coincide; only the Gram
matrix of a set with itself keeps ``beta`` on its diagonal. Equivalently
``K(X, X) = c K_0(X, X) + (1 - c) beta I``: the noise acts as a jitter
proportional to the variance. ``noise_var = 0`` gives the plain kernel.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "ARDMatern52",
    "ARDSquaredExponential",
    "KernelDefaults",
    "ard_se",
    "ard_se_diag",
    "ard_se_gram",
    "default_hyperparameters",
    "noise_factor",
    "scaled_squared_distance",
]

#: Pairwise tensors of at most this many elements are formed as explicit
#: differences (exact); larger ones use the expansion |a|^2 + |b|^2 - 2 a.b,
#: clipped at zero.
DIRECT_DIFFERENCE_MAX_ELEMENTS = 1 << 22


def _as_inputs(x: Any, name: str) -> jax.Array:
    x = jnp.asarray(x)
    if x.ndim != 2:
        raise ValueError(f"{name} must be a 2-d (N, D) array of inputs, got shape {x.shape}")
    return x


def _check_dims(x: jax.Array, inv_lengthscales: jax.Array, name: str) -> None:
    if inv_lengthscales.ndim > 1 or (
        inv_lengthscales.ndim == 1 and inv_lengthscales.shape[0] not in (1, x.shape[1])
    ):
        raise ValueError(
            f"inv_lengthscales must be a scalar or a ({x.shape[1]},) array matching "
            f"{name}'s {x.shape[1]} input dimensions, got shape {inv_lengthscales.shape}"
        )


def _per_dimension(inv_lengthscales: Any, num_dims: int) -> jax.Array:
    return jnp.broadcast_to(jnp.asarray(inv_lengthscales), (num_dims,))


@partial(jax.jit, static_argnames=("method",))
def scaled_squared_distance(
    x1: Any, x2: Any, inv_lengthscales: Any, *, method: str = "auto"
) -> jax.Array:
    """Weighted squared distances ``sum_d Lambda_d (x1_id - x2_jd)^2``.

    Args:
        x1: (N, D) array of inputs.
        x2: (M, D) array of inputs.
        inv_lengthscales: (D,) array or scalar, the inverse squared
            lengthscales ``Lambda`` (non-negative).
        method: ``"direct"`` forms the (N, M, D) differences (exact, memory
            N*M*D); ``"expand"`` uses ``|a|^2 + |b|^2 - 2 a.b`` on the scaled
            inputs (memory N*M) after centring both sets on a common point, and
            clips the cancellation error at zero; ``"auto"`` picks ``"direct"``
            when N*M*D <= 2^22. The choice is made from static shapes, so it is
            jit-safe.

    Returns:
        (N, M) array, never negative.
    """
    x1 = _as_inputs(x1, "x1")
    x2 = _as_inputs(x2, "x2")
    if x1.shape[1] != x2.shape[1]:
        raise ValueError(
            f"x1 and x2 must have the same number of columns, got {x1.shape[1]} and {x2.shape[1]}"
        )
    lam = jnp.asarray(inv_lengthscales)
    _check_dims(x1, lam, "x1")
    if method == "auto":
        n_elements = x1.shape[0] * x2.shape[0] * x1.shape[1]
        method = "direct" if n_elements <= DIRECT_DIFFERENCE_MAX_ELEMENTS else "expand"
    if method == "direct":
        diff = x1[:, None, :] - x2[None, :, :]
        return jnp.sum(lam * diff * diff, axis=-1)
    if method == "expand":
        # Centring on a shared point keeps |a|^2 small relative to the
        # distances; the clip removes what cancellation error remains.
        centre = jax.lax.stop_gradient(0.5 * (jnp.mean(x1, axis=0) + jnp.mean(x2, axis=0)))
        # No sqrt(Lambda): its derivative is infinite at Lambda_d = 0.
        a = x1 - centre
        b = x2 - centre
        lam = jnp.broadcast_to(lam, (x1.shape[1],))
        sq = ((a * a) @ lam)[:, None] + ((b * b) @ lam)[None, :] - 2.0 * ((a * lam) @ b.T)
        return jnp.maximum(sq, 0.0)
    raise ValueError(f"method must be 'auto', 'direct' or 'expand', got {method!r}")


@jax.jit
def noise_factor(inv_lengthscales: Any, noise_var: Any) -> jax.Array:
    """The toolkit's uniform-noise factor ``c = exp(-0.5 * noise_var * sum_d Lambda_d)``.

    Args:
        inv_lengthscales: (D,) array ``Lambda`` (the kernel functions broadcast
            a scalar to (D,) before calling this).
        noise_var: scalar, the toolkit's ``noise_var`` (``2 sigma^2``).

    Returns:
        scalar in (0, 1]; exactly 1 when ``noise_var`` is 0.
    """
    return jnp.exp(-0.5 * noise_var * jnp.sum(jnp.asarray(inv_lengthscales)))


@partial(jax.jit, static_argnames=("method",))
def ard_se(
    x1: Any,
    x2: Any,
    variance: Any,
    inv_lengthscales: Any,
    *,
    noise_var: Any = 0.0,
    method: str = "auto",
) -> jax.Array:
    """Cross-covariance ``K(X1, X2)`` of the ARD squared-exponential kernel.

    .. math::

        K_{ij} = c \\, \\beta \\exp\\big(-\\tfrac12 \\sum_d \\Lambda_d (x_{1,id} - x_{2,jd})^2\\big),
        \\qquad c = \\exp(-\\tfrac12 s \\sum_d \\Lambda_d)

    with ``c = 1`` for the plain kernel (``noise_var = s = 0``). Use this for
    two different sets (``K_XW``, ``K_DZ``, ``K_{X*W}``); for the covariance
    of one set with itself use :func:`ard_se_gram`, which keeps ``beta`` on the
    diagonal under the uniform-noise variant.

    Args:
        x1: (N, D) array of inputs.
        x2: (M, D) array of inputs.
        variance: scalar ``beta`` > 0.
        inv_lengthscales: (D,) array (or scalar) of inverse squared
            lengthscales ``Lambda`` >= 0.
        noise_var: scalar ``s`` >= 0, the toolkit's uniform input noise.
        method: distance computation, see :func:`scaled_squared_distance`.

    Returns:
        (N, M) array.
    """
    sq = scaled_squared_distance(x1, x2, inv_lengthscales, method=method)
    c = noise_factor(_per_dimension(inv_lengthscales, jnp.shape(x1)[1]), noise_var)
    return (c * variance) * jnp.exp(-0.5 * sq)


@partial(jax.jit, static_argnames=("method",))
def ard_se_gram(
    x: Any,
    variance: Any,
    inv_lengthscales: Any,
    *,
    noise_var: Any = 0.0,
    method: str = "auto",
) -> jax.Array:
    """Covariance ``K(X, X)`` of one set of inputs with itself.

    .. math::

        K_{ij} = \\beta \\exp\\big(-\\tfrac12 \\sum_d \\Lambda_d (x_{id} - x_{jd})^2\\big)
                 \\cdot (c \\text{ if } i \\ne j \\text{ else } 1)

    The diagonal is exactly ``beta`` and the matrix exactly symmetric.

    Args:
        x: (N, D) array of inputs.
        variance: scalar ``beta`` > 0.
        inv_lengthscales: (D,) array (or scalar) ``Lambda`` >= 0.
        noise_var: scalar ``s`` >= 0 (toolkit's uniform noise; 0 = plain kernel).
        method: distance computation, see :func:`scaled_squared_distance`.

    Returns:
        (N, N) symmetric array (positive semi-definite up to rounding; add
        :func:`dgpirl_ppl.gp.add_jitter` before factorising).
    """
    x = _as_inputs(x, "x")
    sq = scaled_squared_distance(x, x, inv_lengthscales, method=method)
    sq = 0.5 * (sq + sq.T)
    c = noise_factor(_per_dimension(inv_lengthscales, x.shape[1]), noise_var)
    off_diagonal = (c * variance) * jnp.exp(-0.5 * sq)
    eye = jnp.eye(x.shape[0], dtype=bool)
    return jnp.where(eye, jnp.asarray(variance, off_diagonal.dtype), off_diagonal)


@jax.jit
def ard_se_diag(x: Any, variance: Any, inv_lengthscales: Any = None) -> jax.Array:
    """Diagonal of :func:`ard_se_gram`: ``k(x_i, x_i) = beta`` for every input.

    Args:
        x: (N, D) array of inputs.
        variance: scalar ``beta``.
        inv_lengthscales: unused (accepted for a uniform call signature).

    Returns:
        (N,) array filled with ``variance``, in the dtype of ``x`` and
        ``variance`` combined.
    """
    del inv_lengthscales
    x = _as_inputs(x, "x")
    variance = jnp.asarray(variance)
    return jnp.broadcast_to(variance, (x.shape[0],)).astype(jnp.result_type(x, variance))


@jax.tree_util.register_pytree_node_class
class ARDSquaredExponential:
    """The ARD squared-exponential kernel as a small pytree.

    ``kernel(x1, x2)`` is :func:`ard_se`, ``kernel(x)`` or ``kernel.gram(x)``
    is :func:`ard_se_gram`, ``kernel.diag(x)`` is :func:`ard_se_diag`. All
    three parameters are pytree leaves, so a kernel passes through ``jit``,
    ``grad`` and ``vmap``.

    Args:
        variance: scalar ``beta``.
        inv_lengthscales: (D,) array ``Lambda`` of inverse squared lengthscales.
        noise_var: scalar ``s``, the toolkit's uniform input noise (0 = plain).
    """

    def __init__(self, variance: Any, inv_lengthscales: Any, noise_var: Any = 0.0):
        self.variance = variance
        self.inv_lengthscales = inv_lengthscales
        self.noise_var = noise_var

    def tree_flatten(self):
        """The pytree leaves ``(variance, inv_lengthscales, noise_var)`` and no aux data."""
        return (self.variance, self.inv_lengthscales, self.noise_var), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        """The kernel rebuilt from :meth:`tree_flatten`'s leaves (``aux`` is unused)."""
        del aux
        return cls(*children)

    def __call__(self, x1: Any, x2: Any = None) -> jax.Array:
        """(N, M) cross-covariance, or the (N, N) Gram matrix when ``x2`` is None."""
        if x2 is None:
            return self.gram(x1)
        return ard_se(x1, x2, self.variance, self.inv_lengthscales, noise_var=self.noise_var)

    def gram(self, x: Any) -> jax.Array:
        """(N, N) covariance of ``x`` with itself (see :func:`ard_se_gram`)."""
        return ard_se_gram(x, self.variance, self.inv_lengthscales, noise_var=self.noise_var)

    def diag(self, x: Any) -> jax.Array:
        """(N,) prior variances ``k(x_i, x_i)``."""
        return ard_se_diag(x, self.variance)

    def __repr__(self) -> str:
        return (
            f"ARDSquaredExponential(variance={self.variance!r}, "
            f"inv_lengthscales={self.inv_lengthscales!r}, noise_var={self.noise_var!r})"
        )


@jax.tree_util.register_pytree_node_class
class ARDMatern52:
    """The ARD Matérn-5/2 kernel, in the same parameterisation, as a small pytree.

    .. math::

        k(x, x') = \\beta (1 + \\sqrt5 \\rho + 5 \\rho^2 / 3) e^{-\\sqrt5 \\rho},
        \\quad \\rho^2 = \\sum_d \\Lambda_d (x_d - x'_d)^2

    (``Lambda`` inverse squared lengthscales, as for the squared exponential).
    Rougher than the squared exponential (twice differentiable), for latent
    layers or reward GPs of a model built from
    :func:`~dgpirl_ppl.models.latent_layer` and :func:`~dgpirl_ppl.models.reward_gp`.
    The gradient at coinciding inputs is the limit (zero), not NaN.

    Args:
        variance: scalar ``beta``.
        inv_lengthscales: (D,) or scalar ``Lambda``.
    """

    def __init__(self, variance: Any, inv_lengthscales: Any):
        self.variance = variance
        self.inv_lengthscales = inv_lengthscales

    def tree_flatten(self):
        """The pytree leaves ``(variance, inv_lengthscales)`` and no aux data."""
        return (self.variance, self.inv_lengthscales), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        """The kernel rebuilt from :meth:`tree_flatten`'s leaves (``aux`` is unused)."""
        del aux
        return cls(*children)

    def __call__(self, x1: Any, x2: Any = None) -> jax.Array:
        """(N, M) cross-covariance, or the (N, N) Gram matrix when ``x2`` is None."""
        x1 = _as_inputs(x1, "x1")
        x2 = x1 if x2 is None else _as_inputs(x2, "x2")
        d2 = scaled_squared_distance(x1, x2, self.inv_lengthscales)
        positive = d2 > 0
        # sqrt with a finite gradient at 0 (where the kernel's slope in rho^2 is finite)
        s = jnp.sqrt(5.0) * jnp.where(positive, jnp.sqrt(jnp.where(positive, d2, 1.0)), 0.0)
        return self.variance * (1.0 + s + s**2 / 3.0) * jnp.exp(-s)

    def gram(self, x: Any) -> jax.Array:
        """(N, N) covariance of ``x`` with itself."""
        return self(x, x)

    def diag(self, x: Any) -> jax.Array:
        """(N,) prior variances ``k(x_i, x_i) = beta``."""
        return ard_se_diag(x, self.variance)

    def __repr__(self) -> str:
        return (
            f"ARDMatern52(variance={self.variance!r}, inv_lengthscales={self.inv_lengthscales!r})"
        )


class KernelDefaults(NamedTuple):
    """Data-driven kernel hyperparameters (see :func:`default_hyperparameters`).

    Attributes:
        variance: scalar ``beta``.
        inv_lengthscales: (D,) ``Lambda``.
        noise_var: scalar ``s`` for the uniform-noise variant.
    """

    variance: jax.Array
    inv_lengthscales: jax.Array
    noise_var: jax.Array


@jax.jit
def default_hyperparameters(
    x: Any,
    *,
    lengthscale_factor: float = 10.0,
    variance_factor: float = 1.0,
    noise_scale: float = 1e-3,
) -> KernelDefaults:
    """The DGP-IRL authors' data-driven kernel initialisation.

    From their ``dgpInitModel.m`` (applied to the state features and, for the
    upper layer, to the latent inputs)::

        Lambda_d = lengthscale_factor / (max_n x_nd - min_n x_nd)^2    (10 / range^2)
        beta     = variance_factor * max_d var(x_:d)                   (ddof = 1, as MATLAB)
        s        = noise_scale / sum_d Lambda_d

    so that the uniform-noise factor is ``c = exp(-0.5 * noise_scale)``
    (about 0.9995: a relative jitter of 5e-4). The authors' code multiplies the
    noise by a further ``sigma_init`` whose default we could not read; we take
    it as 1. Pass ``noise_var=0`` to the kernel to use the plain kernel instead.

    Guards (the authors drop zero-variance feature columns before fitting):

    * a constant column (zero range) gets ``Lambda_d = 0``: it is ignored by
      the kernel, exactly as if it had been dropped;
    * if every column is constant, ``beta = variance_factor`` (variance 1) and
      ``s = 0``, so the kernel stays finite.

    Args:
        x: (N, D) array of inputs with N >= 2; dtype is kept.
        lengthscale_factor: the ``10`` in ``10 / range^2``.
        variance_factor: multiplies the largest column variance.
        noise_scale: the ``1e-3`` in ``s = 1e-3 / sum(Lambda)``.

    Returns:
        :class:`KernelDefaults` of ``variance`` (scalar), ``inv_lengthscales``
        (D,) and ``noise_var`` (scalar), all in the dtype of ``x``.
    """
    x = _as_inputs(x, "x")
    if x.shape[0] < 2:
        raise ValueError(f"x needs at least 2 rows to estimate ranges and variances, got {x.shape}")
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    span = jnp.max(x, axis=0) - jnp.min(x, axis=0)
    constant = span <= 0
    inv_ls = jnp.where(constant, 0.0, lengthscale_factor / jnp.where(constant, 1.0, span) ** 2)
    max_var = jnp.max(jnp.var(x, axis=0, ddof=1))
    variance = jnp.where(max_var > 0, variance_factor * max_var, variance_factor)
    total = jnp.sum(inv_ls)
    noise_var = jnp.where(total > 0, noise_scale / jnp.where(total > 0, total, 1.0), 0.0)
    dtype = x.dtype
    return KernelDefaults(
        variance.astype(dtype), inv_ls.astype(dtype), jnp.asarray(noise_var).astype(dtype)
    )
