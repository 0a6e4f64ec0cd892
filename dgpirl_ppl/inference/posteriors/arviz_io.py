"""ArviZ ``InferenceData`` from NUTS, Laplace, SVI fits or plain posterior samples.

The library's conversion to ArviZ (written against ArviZ 0.23, the release
that installs on Python 3.11; ArviZ itself is imported on first use, by
:mod:`._arviz`). Groups and dimensions:

* ``posterior``: every latent site and deterministic site; ``reward`` has dims
  ``("chain", "draw", "state")`` (``"action"`` added for an (S, A) reward).
* ``log_likelihood``: ``demos`` of dims ``("chain", "draw", "demonstration")``,
  one MaxEnt-IRL log-likelihood per demonstration and draw
  (``numpyro.infer.log_likelihood``), so ``az.loo``/``az.waic`` work;
  ``numpyro.factor`` terms (e.g. hyperparameter penalties) are not data and
  are left out.
* ``sample_stats``: for NUTS ``diverging``, ``energy``, ``n_steps``,
  ``tree_depth`` (``ceil(log2(n_steps + 1))``), ``acceptance_rate``,
  ``step_size`` and ``lp`` (minus the potential energy: the log joint in the
  unconstrained space). For SVI, Laplace and plain samples only ``lp``, the
  log joint density ``log p(demos, latents)`` of each draw in the constrained
  space -- there is no sampler to report on.
* ``observed_data`` and ``constant_data``: the demonstrations as an
  (N, T, 2) array of (state, action) pairs, dims ``("demonstration", "step",
  "pair")`` (-1 marks padding); ``constant_data`` also holds the ``features``
  (dims ``("state", "feature")``).

Chains: NUTS gives its chains. A single SVI fit (a
:class:`~dgpirl_ppl.inference.engine.fit.FitResult`) and a Laplace fit give one
chain, for which ``r_hat`` is undefined (NaN). A *restart set* -- a list of
FitResults of the same model on the same data from different seeds -- gives
one chain per fit, and ``r_hat`` across them is a between-starts diagnostic
(see :func:`to_inference_data`; the checks that the fits are restarts of one
another are in :mod:`.restart_sets`). R-hat and ESS of what the
demonstrations identify are :mod:`.identified`'s.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from numpyro import handlers
from numpyro.infer import Predictive
from numpyro.infer import log_likelihood as numpyro_log_likelihood
from numpyro.infer.util import log_density

from ...mdp import Demonstrations
from ..engine.restart_sets import _check_restart_set, _check_site_shapes, _restart_set
from ._arviz import _arviz
from .identified import identified_diagnostics as identified_diagnostics
from .mcmc import LaplaceResult, MCMCResult
from .posterior import call_arguments, model_sites, sample_posterior

if TYPE_CHECKING:
    import arviz

__all__ = ["identified_diagnostics", "to_inference_data"]


def _split_args(args: tuple, kwargs: Mapping[str, Any]) -> tuple[Any, Any, Any]:
    """features, mdp, demos from a model call ``model(features, mdp, demos=None, ...)``."""
    features = args[0] if len(args) > 0 else kwargs.get("features")
    mdp = args[1] if len(args) > 1 else kwargs.get("mdp")
    demos = args[2] if len(args) > 2 else kwargs.get("demos")
    return features, mdp, demos


def _pairs(demos: Any) -> np.ndarray | None:
    if demos is None:
        return None
    if isinstance(demos, Demonstrations):
        return np.asarray(demos.as_array())
    return np.asarray(demos)


def _flatten(samples: Mapping[str, Any]) -> tuple[dict[str, jax.Array], tuple[int, int]]:
    first = next(iter(samples.values()))
    chains, draws = np.shape(first)[:2]
    flat = {
        k: jnp.reshape(jnp.asarray(v), (chains * draws, *np.shape(v)[2:]))
        for k, v in samples.items()
    }
    return flat, (chains, draws)


def _nuts_stats(extra: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    names = {
        "diverging": "diverging",
        "energy": "energy",
        "num_steps": "n_steps",
        "accept_prob": "acceptance_rate",
        "adapt_state.step_size": "step_size",
    }
    stats = {new: np.asarray(extra[old]) for old, new in names.items() if old in extra}
    if "num_steps" in extra:
        stats["tree_depth"] = np.ceil(np.log2(np.asarray(extra["num_steps"]) + 1)).astype(np.int64)
    if "potential_energy" in extra:
        stats["lp"] = -np.asarray(extra["potential_energy"])
    return stats


def _substituted(model: Callable, params: Mapping[str, Any] | None) -> Callable:
    """``model`` with its fitted param sites fixed at ``params`` (none: as it is)."""
    return handlers.substitute(model, data=params) if params else model


def _by_chain(fn, flat, shape, chain_params):
    """``fn(params, latents)`` of each chain's draws, reshaped to (chains, draws, ...).

    ``flat``: ``{site: (chains * draws, ...)}``. ``chain_params``: ``None`` (no
    fitted params: one call on every draw), one dict for every chain, or a
    list with one dict per chain (a restart set: each chain's model has its own
    fitted params). ``fn`` returns an array or a dict of arrays with a leading
    draw axis.
    """
    chains, draws = shape
    if chain_params is None or isinstance(chain_params, Mapping):
        out = fn(chain_params or {}, flat)
        return jax.tree.map(lambda v: np.asarray(v).reshape(chains, draws, *np.shape(v)[1:]), out)
    parts = [
        fn(p, {k: v[c * draws : (c + 1) * draws] for k, v in flat.items()})
        for c, p in enumerate(chain_params)
    ]
    return jax.tree.map(lambda *vs: np.stack([np.asarray(v) for v in vs]), *parts)


def _log_joint_fn(model, args, kwargs):
    """``(params, latents (n, ...)) -> (n,)`` log joint density of each draw
    (constrained space), compiled once for every chain's params."""

    @jax.jit
    def run(params, flat):
        m = _substituted(model, params)
        return jax.lax.map(lambda z: log_density(m, args, kwargs, z)[0], flat)

    return run


_ONE_CHAIN = (
    "to_inference_data: a single fit gives one chain of draws from its guide, so R-hat is "
    "undefined (ArviZ reports NaN and logs 'Shape validation failed ... minimum_shape: "
    "(chains=2, ...)'). For a between-starts R-hat pass a list of fits of the same model and "
    "data from different starts, e.g. [fit(model, make_guide(), ..., seed=s) for s in "
    "range(4)] with a new guide object for each (one chain each), or run NUTS with several "
    "chains (run_nuts(..., num_chains=4))."
)


def to_inference_data(
    result: Any,
    *,
    num_samples: int = 500,
    seed: int = 0,
    features: Any = None,
    mdp: Any = None,
    demos: Any = None,
    model: Callable | None = None,
    model_args: tuple | None = None,
    model_kwargs: dict[str, Any] | None = None,
    group_by_chain: bool = True,
    dims: Mapping[str, list[str]] | None = None,
) -> arviz.InferenceData:
    """Convert an inference result into an ArviZ ``InferenceData``.

    Chains and R-hat:

    * NUTS (:class:`~dgpirl_ppl.inference.posteriors.mcmc.MCMCResult`): its chains.
    * One :class:`~dgpirl_ppl.inference.engine.fit.FitResult`: one chain of
      ``num_samples`` draws from its guide. R-hat compares chains, so with one
      it is undefined: ``az.rhat`` gives NaN (and ArviZ's logger reports
      "Shape validation failed" when it is computed, after this call). A
      ``UserWarning`` from this call says so. A ``fit(..., restarts=k)`` is one
      fit here: :class:`FitResult` keeps only the best restart's params
      (``params``; the others' losses and convergence flags, not their
      params), so its restarts cannot be split into chains.
    * A *restart set*: a list or tuple of FitResults of the same model on the
      same data from different starts, e.g. ``[fit(model, make_guide(), X,
      mdp, demos, steps=..., seed=s) for s in range(4)]`` (``fit``'s restart
      ``r`` is ``fit(..., seed=seed + r, restarts=1)`` with a fresh guide).
      The fits must start from different points: an AutoGuide fixes its
      initial values on first use, so give each fit a new guide object; a
      PaperGuide starts from the data alone and, under a deterministic loss,
      needs its own ``init_params`` per fit -- fits from one start are one
      run repeated, and an R-hat near 1 across them means nothing.
      Fit ``c`` gives chain ``c``: ``sample_posterior(fits[c], features,
      mdp, num_samples, seed + c, demos=demos)``, so the posterior is
      (chains = len(fits), draws = num_samples, ...), and each chain's
      log-likelihoods and ``lp`` are computed with that fit's own params. The
      fits must share the model, the guide's type, the param sites' names and
      shapes, the training arguments (equal values) and the posterior sites'
      shapes (``ValueError`` naming the first difference from ``fits[0]``).
      ``az.rhat``/``az.summary`` across them is then a *between-starts*
      diagnostic: R-hat near 1 says the restarts found the same posterior
      (their draws agree in location and, by ArviZ's rank-normalised folded
      R-hat, in spread); well above 1, they found different optima (or one
      optimum up to a symmetry, e.g. swapped labels). It says nothing of
      whether that variational posterior is close to the true one. A guide's
      draws within a chain are independent, so the ESS is about the number of
      draws (``len(fits) * num_samples`` in all) and says nothing of mixing,
      and the two halves of a chain that split R-hat compares agree by
      construction: only the differences between fits count.
    * A Laplace fit: one chain (R-hat undefined, no warning).

    Args:
        result: an :class:`~dgpirl_ppl.inference.posteriors.mcmc.MCMCResult`, a
            :class:`~dgpirl_ppl.inference.posteriors.mcmc.LaplaceResult`, a
            :class:`~dgpirl_ppl.inference.engine.fit.FitResult` (``num_samples`` draws
            are taken from its guide on the training world), a list or tuple
            of FitResults (a restart set, one chain each), or a dict
            ``{site: array}`` of posterior samples (then ``model`` and
            ``model_args`` are needed).
        num_samples: draws from each FitResult's guide.
        seed: seed of those draws (``seed + c`` for fit ``c`` of a restart set).
        features: (S, F) state features overriding the training world's,
            taken from the result's model arguments (``fits[0]``'s for a
            restart set) when ``None``.
        mdp: the MDP overriding the one taken from the result's model
            arguments, likewise.
        demos: the demonstrations overriding those taken from the result's
            model arguments, likewise, as
            :class:`~dgpirl_ppl.mdp.Demonstrations` or (N, T, 2).
        model: the model of a dict of samples (for other results it
            overrides the stored one).
        model_args: the model's positional arguments for a dict of samples
            (for other results they override the stored ones).
        model_kwargs: the model's keyword arguments for a dict of samples
            (for other results they override the stored ones).
        group_by_chain: whether dict samples are (chains, draws, ...) rather
            than (draws, ...).
        dims: extra ``{site: [dim names]}`` for the posterior (e.g.
            ``{"w": ["feature"]}``).

    Returns:
        ``arviz.InferenceData`` with the groups described in the module docstring.

    Warns:
        UserWarning: for one FitResult (or a list of one): one chain, R-hat undefined.
    """
    az = _arviz()
    stats: dict[str, np.ndarray] = {}
    # fitted param sites (SVI/Laplace) to substitute into the model: one dict for
    # every chain, or a list with one per chain (a restart set)
    chain_params: Mapping[str, Any] | list[Mapping[str, Any]] | None = None
    fits = _restart_set(result)
    if isinstance(result, MCMCResult):
        kind, samples = "nuts", dict(result.samples)
        stats = _nuts_stats(result.extra_fields)
        stored = (result.model, result.args, result.kwargs)
    elif isinstance(result, LaplaceResult):
        kind, samples = "laplace", {k: np.asarray(v)[None] for k, v in result.samples.items()}
        stored, chain_params = (result.model, result.args, result.kwargs), result.fit.params
    elif fits is not None:
        first = fits[0]
        if len(fits) == 1:
            warnings.warn(_ONE_CHAIN, UserWarning, stacklevel=2)
        else:
            _check_restart_set(fits)
        kind, stored = "svi", (first.model, first.model_args, first.model_kwargs)
        f0, m0, d0 = _split_args(tuple(first.model_args or ()), first.model_kwargs or {})
        world = (f0 if features is None else features, m0 if mdp is None else mdp)
        chains = [
            {
                k: np.asarray(v)
                for k, v in sample_posterior(
                    f, *world, num_samples, int(seed) + c, demos=d0 if demos is None else demos
                ).items()
            }
            for c, f in enumerate(fits)
        ]
        _check_site_shapes(chains)
        samples = {k: np.stack([d[k] for d in chains]) for k in chains[0]}
        chain_params = [f.params for f in fits] if len(fits) > 1 else first.params
    elif isinstance(result, Mapping):
        kind, stored = "samples", (None, (), {})
        samples = {
            k: np.asarray(v) if group_by_chain else np.asarray(v)[None] for k, v in result.items()
        }
        if not samples:
            raise ValueError("result: the dict of samples is empty")
    else:
        raise TypeError(
            "result must be an MCMCResult, LaplaceResult, FitResult, a list of FitResults "
            f"or a dict of samples; got {type(result).__name__}"
        )
    model = stored[0] if model is None else model
    args = tuple(stored[1] or ()) if model_args is None else tuple(model_args)
    kwargs = dict(stored[2] or {}) if model_kwargs is None else dict(model_kwargs)
    if model is None:
        raise ValueError("model is needed to convert a dict of samples (pass model=, model_args=)")
    f0, m0, d0 = _split_args(args, kwargs)
    features = f0 if features is None else features
    mdp = m0 if mdp is None else mdp
    demos = d0 if demos is None else demos
    if features is None or mdp is None:
        raise ValueError("features and mdp must be given or be the model's first two arguments")
    args, kwargs = call_arguments(args, kwargs, features, mdp, demos, {})

    if isinstance(chain_params, list):
        chain_params = [{k: jnp.asarray(v) for k, v in p.items()} for p in chain_params]
        params0 = chain_params[0]
    else:
        chain_params = {k: jnp.asarray(v) for k, v in (chain_params or {}).items()} or None
        params0 = chain_params
    sites = model_sites(_substituted(model, params0), args, kwargs)
    latent_names = [n for n, s in sites.items() if s["type"] == "sample" and not s["observed"]]
    missing = [n for n in latent_names if n not in samples]
    if missing:
        raise ValueError(f"result has no samples of the model's latent site(s) {missing}")
    flat, shape = _flatten({n: samples[n] for n in latent_names})
    derived = [n for n, s in sites.items() if s["type"] == "deterministic" and n not in samples]
    if derived:  # e.g. samples of the latents only: recompute the reward

        def recompute(params, latents):
            predictive = Predictive(
                _substituted(model, params), posterior_samples=latents, return_sites=derived
            )
            return predictive(jax.random.PRNGKey(0), *args, **kwargs)

        samples.update(_by_chain(recompute, flat, shape, chain_params))
    loglik: dict[str, np.ndarray] = {}
    if demos is not None:
        ll_fn = jax.jit(
            lambda p, z: numpyro_log_likelihood(_substituted(model, p), z, *args, **kwargs)
        )
        ll = _by_chain(ll_fn, flat, shape, chain_params)
        loglik = {
            k: v
            for k, v in ll.items()
            if not sites.get(k, {}).get("factor", False)  # factors are not data
        }
    if kind in ("svi", "laplace", "samples") and demos is not None:
        lp = _by_chain(_log_joint_fn(model, args, kwargs), flat, shape, chain_params)
        stats = {"lp": lp}

    post_dims = dict(dims or {})
    reward = samples.get("reward")
    if reward is not None and "reward" not in post_dims:
        post_dims["reward"] = ["state", "action"][: np.ndim(reward) - 2]
    coords: dict[str, Any] = {"state": np.arange(mdp.num_states)}
    if reward is not None and np.ndim(reward) == 4:
        coords["action"] = np.arange(mdp.num_actions)
    features_np = np.asarray(features)
    constant = {"features": features_np}
    const_dims = {"features": ["state", "feature"]}
    coords["feature"] = np.arange(features_np.shape[-1])
    groups: dict[str, Any] = {}
    attrs = {"inference": kind, "inference_library": "numpyro"}
    pairs = _pairs(demos)
    if pairs is not None:
        coords.update(
            demonstration=np.arange(pairs.shape[0]),
            step=np.arange(pairs.shape[1]),
            pair=["state", "action"],
        )
        pair_dims = {"demos": ["demonstration", "step", "pair"]}
        groups["observed_data"] = az.dict_to_dataset(
            {"demos": pairs}, coords=coords, dims=pair_dims, default_dims=[], attrs=attrs
        )
        constant["demos"] = pairs
        const_dims.update(pair_dims)
    groups["posterior"] = az.dict_to_dataset(samples, coords=coords, dims=post_dims, attrs=attrs)
    if loglik:
        ll_dims = {k: ["demonstration"] for k, v in loglik.items() if np.ndim(v) == 3}
        groups["log_likelihood"] = az.dict_to_dataset(
            loglik, coords=coords, dims=ll_dims, attrs=attrs
        )
    if stats:
        groups["sample_stats"] = az.dict_to_dataset(stats, attrs=attrs)
    groups["constant_data"] = az.dict_to_dataset(
        constant, coords=coords, dims=const_dims, default_dims=[], attrs=attrs
    )
    return az.InferenceData(**groups)
