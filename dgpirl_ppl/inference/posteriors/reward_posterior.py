"""A Laplace approximation of the reward's posterior at a fitted point, for any fit.

:func:`laplace_posterior` turns a point fit (PaperGuide, AutoDelta, the
toolkit's GPIRL scheme, ...) into a posterior over rewards in seconds:

1. **The global latents.** The Gaussian is over the latent sites that do not
   live on the states: the latent layers' inducing outputs ``V`` and the
   reward GP's ``f`` (``u`` for GPIRL) as the model's
   :class:`~dgpirl_ppl.models.Structure` names them, or every non-state
   latent (MaxEnt's ``w``) when it names none. Every other latent site the
   fit holds (learned kernel hyperparameters) stays at its fitted value, and
   so do the fitted params (``W``, ``Z``): an empirical-Bayes posterior.
2. **The log density it approximates** is the model's log joint with every
   per-state latent (``B``, ``D``) at its conditional mean given the global
   ones -- the paper's q(D) = delta(A v~) -- so that for DGP-IRL it is, up to
   a constant, PaperBound as a function of (v~, f~); for MaxEnt and GPIRL it
   is the exact log joint.
3. **The mode** is refined from the fitted point by damped Newton steps
   (a few; a PaperGuide fit is already close), and the **precision** is the
   exact negative Hessian there (Hessian-vector products through the implicit
   planner), **bounded below by the prior's** (``floor="prior"``, the
   default): in the coordinates where the Gaussian sites' prior precision P
   is the identity, every eigenvalue of the precision below 1 is raised to 1.
   A direction in which the likelihood's curvature is negative (the reward
   is not linear in ``V``: a saddle, or a mode not reached) then keeps the
   prior's width instead of a wider one, so no interval is wider than the
   prior's along any direction of the Gaussian. ``info["clipped"]`` counts
   the directions raised by more than :data:`RAISED_TOL` (those the
   likelihood does not inform sit at 1 up to roundoff and are not counted).
   The bound needs every Gaussian site's prior to be
   a Gaussian on the reals (``V``, ``f``, ``u``, ``w``: then P is the prior's
   own precision); with a number as ``floor``, or a prior of another kind
   (a horseshoe's half-Cauchy scales, whose curvature at the mode says
   nothing of their width), the precision takes each eigenvalue's absolute
   value, raised to at least ``floor`` x the largest.

Draws are made the NumPyro way: :class:`LaplaceGuide` is a guide (one
multivariate normal over the flattened global sites, the rest as point
masses), and the fit it returns carries a model to run it with --
:class:`LinearizedReward` (the default ``predictive="linear"``: the reward
linearised at the mode) or the model itself (``"mean"``: per-state sites at
their conditional means, ``"sample"``: drawn from p(B | V, X) and p(D | B))
-- so :func:`~dgpirl_ppl.inference.sample_posterior` and
:class:`numpyro.infer.Predictive` give reward draws on the training world or
on a transfer world of any size. Both programs live in :mod:`.laplace_guide`.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jax.flatten_util import ravel_pytree
from numpyro.distributions import constraints
from numpyro.distributions.transforms import biject_to
from numpyro.handlers import block, seed, substitute, trace

from ...mdp.reports import ConvergenceWarning
from ...models.structure import Structure, structure_of
from ..engine._programs import Reusing, is_array, program_inputs
from .laplace_guide import LaplaceGuide as LaplaceGuide
from .laplace_guide import LinearizedReward as LinearizedReward
from .point import as_fit
from .predict import _LocalMeans, at_point, global_latents, point_values

#: laplace_posterior's ``predictive`` choices.
PREDICTIVES = ("linear", "mean", "sample")
#: laplace_posterior's default cap on the damped Newton steps that refine the mode.
NEWTON_STEPS = 10
#: laplace_posterior's default floor on the precision's eigenvalues, relative to the largest.
EIGEN_FLOOR = 1e-8
#: How far below the prior's (1, whitened) an eigenvalue of the precision must lie for
#: ``info["clipped"]`` to count it as raised: directions the likelihood does not
#: inform are 1 up to roundoff, on either side.
RAISED_TOL = 1e-6
#: laplace_posterior warns (:class:`~dgpirl_ppl.mdp.ConvergenceWarning`) when its
#: Newton steps end with a gradient entry above this times ``1 + abs(log joint)``.
MODE_TOL = 1e-3

__all__ = ["LaplaceGuide", "LinearizedReward", "laplace_posterior"]


def _gaussian_sites(st: Structure, latent: Sequence[str]) -> list[str]:
    """The global sites the Gaussian is over (see the module docstring)."""
    named = [layer.inducing for layer in st.layers] + (
        [st.reward_inducing] if st.reward_inducing else []
    )
    named = [n for n in named if n in latent]
    return named or list(latent)


def laplace_posterior(
    fit_result: Any,
    *args: Any,
    sites: Sequence[str] | None = None,
    newton_steps: int = NEWTON_STEPS,
    floor: float | str = "prior",
    predictive: str = "linear",
    model_kwargs: dict | None = None,
) -> Any:
    """The fit's Laplace posterior, as a copy of ``fit_result`` with a :class:`LaplaceGuide`.

    ``laplace_posterior(model, features, mdp, demos)`` fits the model first
    (:func:`~dgpirl_ppl.inference.posteriors.point.point_fit`: PaperGuide where it has
    latent layers, AutoDelta otherwise; ``model_kwargs`` its options).

    Args:
        fit_result: a :class:`~dgpirl_ppl.inference.FitResult` with its model,
            guide and training arguments ``(features, mdp, demos)`` attached,
            or a model (then ``*args`` are its data).
        *args: the model's positional arguments, when ``fit_result`` is a model.
        sites: the latent sites to make Gaussian (default: see the module
            docstring); every other global latent stays at its fitted value.
        newton_steps: at most this many damped Newton steps refine the mode
            from the fitted point (0: the fitted point itself). Where they end
            with the gradient's largest entry above :data:`MODE_TOL` x
            ``(1 + abs(log joint))``, a :class:`~dgpirl_ppl.mdp.ConvergenceWarning` says
            the Gaussian is not at a mode.
        floor: ``"prior"`` (default): the precision is bounded below by the
            Gaussian sites' prior precision (no direction wider than the
            prior; see the module docstring); a number in (0, 1): the
            precision's eigenvalues are replaced by their absolute values,
            raised to at least ``floor`` x the largest (a saddle or a flat
            direction stays finite; the rule, with :data:`EIGEN_FLOOR`, for
            priors that are not Gaussian on the reals).
        predictive: how a draw of the Gaussian sites becomes a reward:
            ``"linear"`` (default, :class:`LinearizedReward`: the reward
            linearised at the mode), ``"mean"`` (the model, its per-state
            sites at their conditional means) or ``"sample"`` (the model,
            its per-state sites drawn from p(B | V, X) and p(D | B)).
        model_kwargs: the model's options, when ``fit_result`` is a model.

    Returns:
        A :class:`~dgpirl_ppl.inference.FitResult` whose ``guide`` is the
        :class:`LaplaceGuide` and whose ``params`` are the fit's; use it with
        :func:`~dgpirl_ppl.inference.sample_posterior` (``["reward"]``:
        (num, S') draws on any world) and
        :func:`~dgpirl_ppl.inference.predict_reward` (the reward at the mode).
        ``info["laplace"]`` holds ``sites``, ``newton_steps`` run,
        ``clipped`` eigenvalues, ``floor`` (the rule used: ``"prior"`` or
        the number), the log joint before and after refining,
        the gradient's largest entry at the mode, and ``seconds``.
    """
    if isinstance(newton_steps, bool) or int(newton_steps) != newton_steps or newton_steps < 0:
        raise ValueError(f"newton_steps must be a non-negative integer; got {newton_steps!r}")
    if predictive not in PREDICTIVES:
        raise ValueError(f"predictive must be one of {PREDICTIVES}; got {predictive!r}")
    if floor != "prior" and (isinstance(floor, (str, bool)) or not 0.0 < float(floor) < 1.0):
        raise ValueError(f'floor must be "prior" or lie in (0, 1); got {floor!r}')
    fit_result = as_fit(fit_result, args, model_kwargs, "laplace_posterior")
    t0 = time.perf_counter()
    return _laplace_at(fit_result, _split(fit_result, sites), newton_steps, floor, predictive, t0)


def _laplace_at(
    fit_result: Any,
    split: _Split,
    newton_steps: int = NEWTON_STEPS,
    floor: float | str = "prior",
    predictive: str = "linear",
    t0: float | None = None,
) -> Any:
    """:func:`laplace_posterior` of ``fit_result`` with its sites already split
    (:func:`nuts_posterior` splits once for both); ``t0`` starts its seconds."""
    t0 = time.perf_counter() if t0 is None else t0
    params, plate = split.params, split.plate
    gaussian, fixed, start = split.gaussian, split.fixed, split.start
    transforms = split.transforms
    theta0, unravel = ravel_pytree(
        {
            k: transforms[k].inv(jnp.asarray(start[k]))
            if k in transforms
            else jnp.asarray(start[k])
            for k in gaussian
        }
    )
    model = fit_result.model
    value_grad_hessian = _value_grad_hessian(model, split, unravel)

    theta = theta0
    lp0, g, H = value_grad_hessian(theta0)
    if not np.isfinite(float(lp0)):
        raise FloatingPointError(
            "laplace_posterior: the log joint is not finite at the fitted point"
        )
    lp, steps, H = lp0, 0, -H
    for steps in range(1, int(newton_steps) + 1):
        if float(jnp.max(jnp.abs(g))) <= 1e-8 * (1.0 + abs(float(lp))):
            steps -= 1
            break
        evals, evecs, _ = _saddle_free(H, EIGEN_FLOOR if floor == "prior" else floor)
        step = (evecs / evals) @ (evecs.T @ g)
        for _ in range(30):  # backtrack until the log joint does not fall
            new = theta + step
            new_lp, new_g, new_H = value_grad_hessian(new)
            if np.isfinite(float(new_lp)) and float(new_lp) >= float(lp):
                break
            step = 0.5 * step
        else:
            steps -= 1
            break
        theta, lp, g, H = new, new_lp, new_g, -new_H
    grad = float(jnp.max(jnp.abs(g)))
    if grad > MODE_TOL * (1.0 + abs(float(lp))):
        warnings.warn(
            ConvergenceWarning(
                f"laplace_posterior: {steps} damped Newton steps did not reach a mode of "
                f"the log joint (its largest gradient entry is {grad:.3g}, the log joint "
                f"{float(lp):.6g}): the Gaussian is centred where the fit and the steps "
                "ended, not at a mode, and roundoff can move that point; fit longer "
                "(steps=) or pass more newton_steps"
            ),
            stacklevel=3,
        )
    cov, clipped, floor = _covariance(H, floor, model, split, unravel, theta)
    scale_tril = jnp.linalg.cholesky(0.5 * (cov + cov.T))
    if not bool(jnp.all(jnp.isfinite(scale_tril))):
        raise FloatingPointError("laplace_posterior: the covariance has no Cholesky factor")
    shapes = {k: tuple(np.shape(start[k])) for k in gaussian}
    lg = LaplaceGuide(model, theta, scale_tril, shapes, fixed, transforms)
    if predictive == "linear":
        model = LinearizedReward(model, lg, params, split.structure)
    elif predictive == "mean":
        model = _LocalMeans(model, plate)  # the density that was approximated
    lg.model = model
    info = dict(fit_result.info or {})
    info["laplace"] = {
        "sites": gaussian,
        "fixed": sorted(fixed),
        "dimension": int(theta.shape[0]),
        "newton_steps": int(steps),
        "clipped": clipped,
        "floor": floor,
        "log_joint_fitted": float(lp0),
        "log_joint_mode": float(lp),
        "max_abs_grad": grad,
        "seconds": time.perf_counter() - t0,
    }
    return dataclasses.replace(fit_result, model=model, guide=lg, info=info)


@dataclasses.dataclass
class _Split:
    """A fit's training call and its global latent sites, split into Gaussian and fixed."""

    args: tuple
    kwargs: dict
    params: dict
    plate: str
    start: dict  # the fit's point value of every global latent site
    gaussian: list
    fixed: dict
    structure: Structure
    transforms: dict  # Gaussian sites not on the reals: their bijection from it
    gaussian_prior: bool  # every Gaussian site's prior a Gaussian on the reals


def _split(fit_result: Any, sites: Sequence[str] | None) -> _Split:
    model, guide = fit_result.model, fit_result.guide
    if model is None or guide is None or not fit_result.model_args:
        raise ValueError(
            "a posterior at a fit needs the fit's model, guide and training arguments attached"
        )
    args, kwargs = tuple(fit_result.model_args), dict(fit_result.model_kwargs or {})
    params = {k: jnp.asarray(v) for k, v in fit_result.params.items()}
    sites_of = structure_of(model, *args, params=params, **kwargs)
    plate = sites_of.state_plate
    start = point_values(guide, params, *args, **kwargs)
    latent = global_latents(model, params, args, kwargs)
    missing = sorted(set(latent) - set(start))
    if missing:
        raise ValueError(f"the fitted guide gives no point for the sites {missing}")
    gaussian = list(sites) if sites is not None else _gaussian_sites(sites_of, latent)
    unknown = sorted(set(gaussian) - set(latent))
    if unknown:
        raise ValueError(
            f"sites {unknown} are not global latent sites of the model; choose from {latent}"
        )
    fixed = {k: start[k] for k in latent if k not in gaussian}
    transforms, gaussian_prior = _site_priors(model, params, args, kwargs, gaussian)
    return _Split(
        args, kwargs, params, plate, start, gaussian, fixed, sites_of, transforms, gaussian_prior
    )


def _site_priors(model, params, args, kwargs, names) -> tuple[dict[str, Any], bool]:
    """``{site: biject_to(support)}`` of the named sites whose support is not the reals,
    and whether every named site's prior is a Gaussian on the reals (a ``Normal`` or
    ``MultivariateNormal``, maybe made independent: its Hessian is its precision)."""
    with block():
        tr = trace(seed(substitute(model, data=params), 0)).get_trace(*args, **kwargs)
    out, gaussian = {}, True
    for name in names:
        fn = tr[name]["fn"]
        support = fn.support
        if support is not constraints.real and not (
            isinstance(support, constraints.independent)
            and support.base_constraint is constraints.real
        ):
            out[name] = biject_to(support)
        while isinstance(fn, (dist.Independent, dist.ExpandedDistribution)):
            fn = fn.base_dist
        gaussian &= name not in out and isinstance(fn, (dist.Normal, dist.MultivariateNormal))
    return out, gaussian


def _collapsed_log_joint(
    model, params, fixed, plate, unravel, args, kwargs, transforms=None, only=None
):
    """theta -> log joint with the per-state latents at their conditional means; the
    sites in ``transforms`` are ``transform(theta's slice)``, their density in
    theta's space (the log Jacobian added). ``only``: score those sites alone
    (the Gaussian sites' prior)."""
    transforms = transforms or {}

    def log_joint(theta):
        values, total = unravel(theta), 0.0
        for name, transform in transforms.items():
            u = values[name]
            values[name] = transform(u)
            total = total + jnp.sum(transform.log_abs_det_jacobian(u, values[name]))
        run = at_point(model, params, {**fixed, **values}, plate)
        with block():
            tr = trace(seed(run, 0)).get_trace(*args, **kwargs)
        for site in tr.values():
            if site["type"] != "sample" or not site["is_observed"]:
                continue  # the per-state latents: at their means, not scored
            if only is not None and site["name"] not in only:
                continue
            lp = site["fn"].log_prob(site["value"])
            if site.get("mask") is not None:
                lp = jnp.where(site["mask"], lp, 0.0)
            if site.get("scale") is not None:
                lp = site["scale"] * lp
            total = total + jnp.sum(lp)
        return total

    return log_joint


def _value_grad_hessian(model, split: _Split, unravel, only=None):
    """``theta -> (log joint, its gradient, its Hessian)`` at ``split``'s problem (the
    collapsed log joint of :func:`_collapsed_log_joint`; ``only``: of those sites alone).

    One jitted program whose inputs are theta, the arrays among the model's
    arguments (the world's features and MDP, the demonstrations), the params
    and the fixed sites, run through :class:`~dgpirl_ppl.inference.engine._programs.Reusing`:
    a posterior on another world of the same shapes (a sweep's next seed, a
    calibration's next repetition) runs the first one's compiled program.
    The Hessian's rows are Hessian-vector products (forward over reverse, as
    ``jax.hessian``) taken one after another (``lax.map``), which compiles
    in less than half the time of ``jax.hessian``'s batched rows and a
    separate value and gradient (DESIGN-NOTES.md, "The fast posterior is a
    Laplace approximation at the fit"). The rows are ``jax.hessian``'s
    columns; every use here symmetrises the Hessian.
    """
    given, rebuild = program_inputs(split.args, is_array)

    def value_grad_hessian(theta, given, params, fixed):
        args = rebuild(given)
        log_joint = _collapsed_log_joint(
            model, params, fixed, split.plate, unravel, args, split.kwargs, split.transforms, only
        )  # fmt: skip
        (lp, g), tangent = jax.linearize(jax.value_and_grad(log_joint), theta)
        H = jax.lax.map(lambda v: tangent(v)[1], jnp.eye(theta.shape[0], dtype=theta.dtype))
        return lp, g, H

    program = Reusing(jax.jit(value_grad_hessian))
    return lambda theta: program(theta, given, split.params, split.fixed)


def _covariance(H, floor, model, split: _Split, unravel, theta):
    """``(covariance, clipped directions, the floor rule used)`` of precision ``H``."""
    if floor == "prior" and split.gaussian_prior:
        P = -_value_grad_hessian(model, split, unravel, only=set(split.gaussian))(theta)[2]
        L = jnp.linalg.cholesky(0.5 * (P + P.T))
        if bool(jnp.all(jnp.isfinite(L))):
            return (*_bounded_by(H, L), "prior")
    if floor == "prior":  # a prior off the reals or not Gaussian (a horseshoe's scales)
        floor = EIGEN_FLOOR  # its Hessian at the mode is no bound on its width
    evals, evecs, clipped = _saddle_free(H, floor)
    # The covariance U diag(1/e) U^T.
    return (evecs / evals) @ evecs.T, clipped, float(floor)


def _bounded_by(H: jax.Array, L: jax.Array) -> tuple[jax.Array, int]:
    """The covariance of precision H raised to at least L L^T (in L's whitened
    coordinates, eigenvalues below 1 set to 1), and how many were raised by more
    than :data:`RAISED_TOL`."""
    Li_H = jax.scipy.linalg.solve_triangular(L, 0.5 * (H + H.T), lower=True)
    M = jax.scipy.linalg.solve_triangular(L, Li_H.T, lower=True)  # L^-1 H L^-T
    evals, evecs = jnp.linalg.eigh(0.5 * (M + M.T))
    raised = jnp.maximum(evals, 1.0)
    # Sigma = L^-T U diag(1/e) U^T L^-1
    A = jax.scipy.linalg.solve_triangular(L.T, evecs, lower=False)
    return (A / raised) @ A.T, int(jnp.sum(evals < 1.0 - RAISED_TOL))


def _saddle_free(H: jax.Array, floor: float) -> tuple[jax.Array, jax.Array, int]:
    """Eigenvalues of symmetric H as |e| raised to floor x max |e|, its eigenvectors, and
    how many eigenvalues were below that (non-positive curvature among them)."""
    evals, evecs = jnp.linalg.eigh(0.5 * (H + H.T))
    low = floor * jnp.max(jnp.abs(evals))
    return jnp.maximum(jnp.abs(evals), low), evecs, int(jnp.sum(evals < low))
