"""NUTS and Laplace on the same reward-model programs, for small worlds.

Both run any model of the library's convention,
``model(features, mdp, demos=None, **options)``, unchanged. They are exact
(NUTS, asymptotically) or local (Laplace) references for the variational fits,
practical up to a few hundred states: each NUTS leapfrog step solves the soft
Bellman equation and its tangent system once.

Chains: ``chain_method="auto"`` picks ``"parallel"`` (one chain per device,
``pmap``) when ``jax.local_device_count() >= num_chains``; otherwise
``"sequential"`` (one chain after another) on CPU and ``"vectorized"``
(``vmap`` over chains on one device) on an accelerator. The likelihood's
``while_loop`` solver vectorises (every chain iterates until the slowest has
converged), but on CPU vectorising buys little: compiling the vectorised
sampler takes about twice as long, and it turns every Cholesky factorisation
and triangular solve into a batched LAPACK call, which jaxlib 0.10 can
deadlock on (DESIGN-NOTES.md). Ask for ``"vectorized"`` explicitly to get it.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
import numpyro
import optax
from numpyro.infer import MCMC, NUTS, Predictive, Trace_ELBO, init_to_median
from numpyro.infer.autoguide import AutoLaplaceApproximation

from ..._compat import autoguide_unpack_and_constrain
from ...models.starts import starts_run
from ...models.structure import structure_of
from ..engine.fit import FitResult, fit
from ..engine.initialization import has_declared_starts
from .posterior import model_sites

__all__ = ["LaplaceResult", "MCMCResult", "init_to_gaussian", "laplace", "run_nuts"]

CHAIN_METHODS = ("auto", "parallel", "vectorized", "sequential")
#: NUTS diagnostics collected with every run (``MCMC.get_extra_fields``).
EXTRA_FIELDS = (
    "diverging",
    "energy",
    "num_steps",
    "accept_prob",
    "potential_energy",
    "adapt_state.step_size",
)


@dataclasses.dataclass(eq=False)
class MCMCResult:
    """The outcome of :func:`run_nuts`.

    Attributes:
        mcmc: the :class:`numpyro.infer.MCMC` object (``print_summary`` ...).
        samples: ``{site: (chains, draws, ...) array}``, latent and
            deterministic sites (``"reward"``: (chains, draws, S)).
        extra_fields: ``{name: (chains, draws) array}``, see ``EXTRA_FIELDS``.
        seconds: wall-clock seconds (compilation included).
        chain_method: the method the chains ran with (``"auto"`` resolved;
            ``"parallel"`` becomes ``"sequential"`` when NumPyro finds too few devices).
        model, args, kwargs: the model and its arguments.
    """

    mcmc: MCMC
    samples: dict[str, np.ndarray]
    extra_fields: dict[str, np.ndarray]
    seconds: float
    chain_method: str
    model: Callable
    args: tuple
    kwargs: dict[str, Any]

    @property
    def num_chains(self) -> int:
        """The number of chains."""
        return int(next(iter(self.samples.values())).shape[0])

    @property
    def num_samples(self) -> int:
        """Draws per chain."""
        return int(next(iter(self.samples.values())).shape[1])

    def get_samples(self, group_by_chain: bool = False) -> dict[str, np.ndarray]:
        """``{site: array}`` as :meth:`numpyro.infer.MCMC.get_samples` gives it.

        Args:
            group_by_chain: keep the chain axis, ``(chains, draws, ...)``;
                by default the chains are concatenated, ``(chains * draws, ...)``.
        """
        if group_by_chain:
            return dict(self.samples)
        return {k: v.reshape((-1,) + v.shape[2:]) for k, v in self.samples.items()}

    def __getitem__(self, site: str) -> np.ndarray:
        """``result["reward"]``: the chains-concatenated draws of one site."""
        if site not in self.samples:
            raise KeyError(f"no site {site!r}; the sites are {sorted(self.samples)}")
        v = self.samples[site]
        return v.reshape((-1,) + v.shape[2:])

    def print_summary(self, prob: float = 0.9, exclude_deterministic: bool = True) -> None:
        """NumPyro's table: mean, std, median, ``prob`` interval, n_eff and r_hat per site."""
        self.mcmc.print_summary(prob=prob, exclude_deterministic=exclude_deterministic)


@dataclasses.dataclass(eq=False)
class LaplaceResult:
    """The outcome of :func:`laplace`.

    Attributes:
        fit: the :class:`~dgpirl_ppl.inference.engine.fit.FitResult` of the MAP fit
            (``fit.params``, ``fit.guide``; usable with ``sample_posterior``).
        guide: the fitted :class:`~numpyro.infer.autoguide.AutoLaplaceApproximation`.
        posterior: the Gaussian over the flattened unconstrained latents,
            a :class:`numpyro.distributions.MultivariateNormal` (``loc`` the
            MAP point, ``covariance_matrix`` the inverse Hessian).
        samples: ``{site: (num_samples, ...) array}``, latent and deterministic sites.
        seconds: wall-clock seconds of fit, Hessian and draws.
        model, args, kwargs: the model and its arguments.
    """

    fit: FitResult
    guide: AutoLaplaceApproximation
    posterior: Any
    samples: dict[str, np.ndarray]
    seconds: float
    model: Callable
    args: tuple
    kwargs: dict[str, Any]


def _count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}; got {value!r}")
    return int(value)


def init_to_gaussian(
    site: dict | None = None,
    loc: dict[str, Any] | None = None,
    scale_tril: dict[str, Any] | None = None,
    fallback: Callable | None = None,
) -> Any:
    """A NumPyro init strategy: each named site starts at a draw of its own Gaussian.

    ``init_to_gaussian(loc={"V": m}, scale_tril={"V": L})`` starts site ``V``
    at ``m + L z``, z ~ N(0, I), flattened in row-major order; every chain
    gets its own draw (the site's init key). Sites without a ``loc`` use
    ``fallback`` (default ``init_to_median``). The value is taken as the
    site's value, so name only sites with real support (as ``V``, ``f``,
    ``u``, ``w`` are).

    Args:
        site: the site (NumPyro calls the strategy with it).
        loc: ``{site: mean}``.
        scale_tril: ``{site: (d, d) lower Cholesky factor}`` of the flattened
            site's covariance (d its size); a site without one starts at its mean.
        fallback: the strategy for every other site.

    Returns:
        Without ``site``, the strategy (for ``init_strategy=`` or
        ``init_loc_fn=``); with one, that site's initial value.
    """
    if site is None:
        return functools.partial(
            init_to_gaussian, loc=loc, scale_tril=scale_tril, fallback=fallback
        )
    loc, scale_tril = loc or {}, scale_tril or {}
    name = site.get("name")
    if site["type"] != "sample" or site.get("is_observed") or name not in loc:
        return (fallback or init_to_median)(site)
    mean = jax.numpy.asarray(loc[name])
    key = site["kwargs"].get("rng_key")
    if name not in scale_tril or key is None:
        return mean
    z = jax.random.normal(key, (mean.size,), mean.dtype)
    return mean + jax.numpy.reshape(jax.numpy.asarray(scale_tril[name]) @ z, mean.shape)


def resolve_chain_method(chain_method: str, num_chains: int) -> str:
    """``"auto"`` -> ``"parallel"`` with a device per chain, else ``"sequential"`` on
    CPU and ``"vectorized"`` on an accelerator (see the module docstring)."""
    if chain_method not in CHAIN_METHODS:
        raise ValueError(f"chain_method must be one of {CHAIN_METHODS}; got {chain_method!r}")
    if chain_method != "auto":
        return chain_method
    if jax.local_device_count() >= num_chains:
        return "parallel"
    return "sequential" if jax.default_backend() == "cpu" else "vectorized"


def run_nuts(
    model: Callable,
    *args: Any,
    num_warmup: int = 500,
    num_samples: int = 500,
    num_chains: int = 2,
    seed: int = 0,
    progress: bool = True,
    chain_method: str = "auto",
    target_accept: float = 0.8,
    init_strategy: Callable | None = None,
    max_tree_depth: int = 10,
    dense_mass: bool | list = False,
    inverse_mass_matrix: Any = None,
    adapt_mass_matrix: bool = True,
    reparam: Any = "auto",
    **kwargs: Any,
) -> MCMCResult:
    """Sample a reward model's posterior with NUTS (NumPyro's ``MCMC``).

    Args:
        model: the NumPyro program.
        *args: the model's positional arguments (e.g. ``features, mdp, demos``).
        num_warmup: adaptation steps per chain (>= 0).
        num_samples: kept draws per chain (>= 1).
        num_chains: chains (>= 1).
        seed: the seed (chains get independent keys).
        progress: NumPyro's progress bar.
        chain_method: ``"auto"`` (see the module docstring), ``"parallel"``,
            ``"vectorized"`` or ``"sequential"``.
        target_accept: NUTS's target acceptance probability, in (0, 1).
        init_strategy: a ``numpyro.infer.init_to_*`` strategy (default
            ``init_to_uniform``).
        max_tree_depth: NUTS's tree depth limit.
        dense_mass: adapt a dense mass matrix: ``True`` over every latent,
            or a list of site-name tuples, each a dense block (NumPyro's
            convention; the other sites get a diagonal one).
        inverse_mass_matrix: the warm-up's initial inverse mass matrix
            (NumPyro's ``NUTS(inverse_mass_matrix=...)``; e.g.
            ``{("V", "f"): covariance}``); adaptation updates it.
        adapt_mass_matrix: adapt the mass matrix during warm-up (else keep
            ``inverse_mass_matrix``, identity where it gives none).
        reparam: a ``numpyro.handlers.reparam`` config, ``None``, or
            ``"auto"``: the latent layers' B and D sites that the model's
            :class:`~dgpirl_ppl.models.Structure` names (those of
            :func:`~dgpirl_ppl.models.dgpirl`) are non-centred (``LocScaleReparam(0)``),
            which turns the narrow D | B conditional (precision lambda) into a
            unit Gaussian; on a 4x4 grid this cut NUTS's leapfrog steps per
            draw from ~540 to ~64. The samples then also hold ``B_decentered``
            etc.; ``B`` and ``D`` are kept as deterministic sites.
        **kwargs: the model's keyword arguments.

    Returns:
        :class:`MCMCResult`.
    """
    if not callable(model):
        raise TypeError(f"model must be callable; got {type(model).__name__}")
    num_warmup = _count("num_warmup", num_warmup, 0)
    num_samples = _count("num_samples", num_samples, 1)
    num_chains = _count("num_chains", num_chains, 1)
    max_tree_depth = _count("max_tree_depth", max_tree_depth, 1)
    if not 0.0 < float(target_accept) < 1.0:
        raise ValueError(f"target_accept must lie in (0, 1); got {target_accept!r}")
    method = resolve_chain_method(chain_method, num_chains)
    model = _at_starts(model, args, kwargs)
    model = _reparameterized(model, reparam, args, kwargs)
    options = {} if init_strategy is None else {"init_strategy": init_strategy}
    if inverse_mass_matrix is not None:
        options["inverse_mass_matrix"] = inverse_mass_matrix
    kernel = NUTS(
        model,
        target_accept_prob=float(target_accept),
        max_tree_depth=max_tree_depth,
        dense_mass=dense_mass,
        adapt_mass_matrix=bool(adapt_mass_matrix),
        **options,
    )
    mcmc = MCMC(
        kernel,
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method=method,
        progress_bar=progress,
    )
    t0 = time.perf_counter()
    mcmc.run(jax.random.PRNGKey(int(seed)), *args, extra_fields=EXTRA_FIELDS, **kwargs)
    samples = jax.device_get(mcmc.get_samples(group_by_chain=True))
    extra = jax.device_get(mcmc.get_extra_fields(group_by_chain=True))
    return MCMCResult(
        mcmc=mcmc,
        samples={k: np.asarray(v) for k, v in samples.items()},
        extra_fields={k: np.asarray(v) for k, v in extra.items()},
        seconds=time.perf_counter() - t0,
        chain_method=mcmc.chain_method,  # NumPyro falls back to sequential without devices
        model=model,
        args=tuple(args),
        kwargs=dict(kwargs),
    )


def _at_starts(model: Callable, args: tuple, kwargs: dict) -> Callable:
    """``model`` with its parameters fixed where a fit would create them (at its
    starts, :func:`~dgpirl_ppl.models.starts_run`), for a program whose blocks
    compute them from their inputs (which move from draw to draw)."""
    if not has_declared_starts(model, args, kwargs):
        return model
    params = starts_run(model, *args, **kwargs).params
    return numpyro.handlers.substitute(model, data=params) if params else model


def _reparameterized(model: Callable, reparam: Any, args: tuple, options: dict) -> Callable:
    if reparam is None:
        return model
    if isinstance(reparam, str):
        if reparam != "auto":
            raise ValueError(f"reparam must be a config, None or 'auto'; got {reparam!r}")
        reparam = structure_of(model, *args, **options).noncentred()
        if not reparam:
            return model
    return numpyro.handlers.reparam(model, config=reparam)


def laplace(
    model: Callable,
    *args: Any,
    steps: int = 500,
    seed: int = 0,
    num_samples: int = 1000,
    optimizer: Any = None,
    tol: float | None = 1e-10,
    restarts: int = 1,
    progress: bool = True,
    init_loc_fn: Callable | None = None,
    hessian_fn: Callable | None = None,
    **kwargs: Any,
) -> LaplaceResult:
    """A Laplace approximation: the MAP point and the inverse Hessian there.

    Fits :class:`~numpyro.infer.autoguide.AutoLaplaceApproximation` with
    :func:`~dgpirl_ppl.inference.engine.fit.fit` (its loss, ``Trace_ELBO`` with a
    point-mass guide, is deterministic, so L-BFGS is the default optimiser),
    then draws from the Gaussian in the unconstrained latent space and runs
    the model on the draws for its deterministic sites (``"reward"``).

    Args:
        model: the NumPyro program.
        *args: the model's positional arguments (e.g. ``features, mdp, demos``).
        steps: maximum optimisation steps.
        seed: the seed of the fit (restart ``r`` uses ``seed + r``) and draws.
        num_samples: posterior draws (>= 1).
        optimizer: default ``optax.lbfgs()``.
        tol: early-stopping tolerance of the fit: the relative change of the
            loss between successive two-step windows (see :func:`fit`).
        restarts: fit restarts (the best MAP is kept).
        progress: progress bar.
        init_loc_fn: the guide's initialisation strategy (default ``init_to_uniform``).
        hessian_fn: the guide's Hessian function, e.g. to add jitter.
        **kwargs: the model's keyword arguments.

    Returns:
        :class:`LaplaceResult`.
    """
    num_samples = _count("num_samples", num_samples, 1)
    options = {}
    if init_loc_fn is not None:
        options["init_loc_fn"] = init_loc_fn
    if hessian_fn is not None:
        options["hessian_fn"] = hessian_fn
    guide = AutoLaplaceApproximation(model, **options)
    t0 = time.perf_counter()
    result = fit(
        model,
        guide,
        *args,
        steps=steps,
        optimizer=optax.lbfgs() if optimizer is None else optimizer,
        loss=Trace_ELBO(),
        seed=seed,
        restarts=restarts,
        progress=progress,
        tol=tol,
        window=2,
        **kwargs,
    )
    params = {k: jax.numpy.asarray(v) for k, v in result.params.items()}
    key = jax.random.PRNGKey(int(seed))

    @jax.jit
    def draw(params, key):
        # guide.sample_posterior, keeping the Gaussian: one Hessian, one compilation.
        posterior = guide.get_posterior(params)
        z = posterior.sample(key, (num_samples,))
        return posterior, autoguide_unpack_and_constrain(guide, z, params)

    posterior, latents = draw(params, key)
    sites = model_sites(model, args, kwargs)
    keep = [n for n, s in sites.items() if s["type"] == "deterministic"]
    predictive = Predictive(model, posterior_samples=latents, params=params, return_sites=keep)
    derived = predictive(key, *args, **kwargs)
    samples = {k: np.asarray(v) for k, v in {**latents, **derived}.items()}
    return LaplaceResult(
        fit=result,
        guide=guide,
        posterior=posterior,
        samples=samples,
        seconds=time.perf_counter() - t0,
        model=model,
        args=tuple(args),
        kwargs=dict(kwargs),
    )
