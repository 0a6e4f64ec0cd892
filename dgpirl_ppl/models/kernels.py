"""A block's kernel: a kernel instance as given, or a kernel class built with
:func:`~dgpirl_ppl.models.dgpirl`'s data-driven defaults for the block's inputs."""

from __future__ import annotations

import inspect
from typing import Any

from .. import gp
from .common import concrete, se_kernel

__all__ = ["make_kernel"]


def make_kernel(
    prefix: str,
    kernel: Any,
    inputs: Any,
    dtype: Any,
    *,
    learn: bool = False,
    noise: bool = True,
    lengthscale_factor: float = 10.0,
    variance_factor: float = 1.0,
) -> Any:
    """A block's kernel: an instance as given, or a class (default the squared
    exponential) built with the data-driven defaults of ``inputs`` (see
    :func:`~dgpirl_ppl.models.common.se_kernel`; a class without a ``noise_var``
    argument gets no noise term), fixed or with ``learn`` log-normal sites."""
    if kernel is not None and not isinstance(kernel, type):
        if not callable(kernel) or not hasattr(kernel, "variance"):
            raise TypeError(
                "kernel must be a kernel instance (kernel(x1, x2), .gram, .diag, .variance) or "
                f"a kernel class such as dgpirl_ppl.gp.ARDMatern52; got {kernel!r}"
            )
        return kernel

    def start_inputs():
        x = concrete(inputs)
        return inputs if x is None else x

    se = se_kernel(
        prefix, start_inputs, dtype, learn=learn, noise=noise,
        lengthscale_factor=lengthscale_factor, variance_factor=variance_factor,
    )  # fmt: skip
    if kernel is None or kernel is gp.ARDSquaredExponential:
        return se
    if "noise_var" in inspect.signature(kernel).parameters:
        return kernel(se.variance, se.inv_lengthscales, se.noise_var)
    return kernel(se.variance, se.inv_lengthscales)
