"""ArviZ ``InferenceData`` from NUTS, Laplace, SVI fits or plain posterior samples.

The one place the library talks to ArviZ (written against ArviZ 0.23, the
release that installs on Python 3.11). Groups and dimensions:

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

SVI and Laplace draws form one chain, so ``r_hat`` is undefined for them.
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

from ..mdp import Demonstrations, soft_value_iteration
from .fit import FitResult
from .mcmc import LaplaceResult, MCMCResult
from .posterior import call_arguments, model_sites, sample_posterior

if TYPE_CHECKING:
    import arviz

__all__ = ["identified_diagnostics", "to_inference_data"]


def _arviz():
    """ArviZ, imported on first use: it takes about 1.7 s, a third of importing
    ``dgpirl_ppl.inference``, and only these converters need it."""
    with warnings.catch_warnings():  # ArviZ 0.23 announces its 1.0 refactor on import
        warnings.simplefilter("ignore", FutureWarning)
        import arviz

    return arviz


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


def _log_joint(model, latents, args, kwargs, shape) -> np.ndarray:
    """(chains, draws) log joint density of each draw (constrained space)."""

    @jax.jit
    def run(flat):
        return jax.lax.map(lambda z: log_density(model, args, kwargs, z)[0], flat)

    return np.asarray(run(latents)).reshape(shape)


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

    Args:
        result: an :class:`~dgpirl_ppl.inference.mcmc.MCMCResult`, a
            :class:`~dgpirl_ppl.inference.mcmc.LaplaceResult`, a
            :class:`~dgpirl_ppl.inference.fit.FitResult` (``num_samples`` draws
            are taken from its guide on the training world), or a dict
            ``{site: array}`` of posterior samples (then ``model`` and
            ``model_args`` are needed).
        num_samples: draws from a FitResult's guide.
        seed: seed of those draws.
        features, mdp, demos: override the training world's features (S, F),
            MDP and demonstrations taken from the result's model arguments
            (``demos`` as :class:`~dgpirl_ppl.mdp.Demonstrations` or (N, T, 2)).
        model, model_args, model_kwargs: the model for a dict of samples
            (for other results they override the stored ones).
        group_by_chain: whether dict samples are (chains, draws, ...) rather
            than (draws, ...).
        dims: extra ``{site: [dim names]}`` for the posterior (e.g.
            ``{"w": ["feature"]}``).

    Returns:
        ``arviz.InferenceData`` with the groups described in the module docstring.
    """
    az = _arviz()
    stats: dict[str, np.ndarray] = {}
    params = None  # fitted param sites (SVI/Laplace) to substitute into the model
    if isinstance(result, MCMCResult):
        kind, samples = "nuts", dict(result.samples)
        stats = _nuts_stats(result.extra_fields)
        stored = (result.model, result.args, result.kwargs)
    elif isinstance(result, LaplaceResult):
        kind, samples = "laplace", {k: np.asarray(v)[None] for k, v in result.samples.items()}
        stored, params = (result.model, result.args, result.kwargs), result.fit.params
    elif isinstance(result, FitResult):
        kind, stored = "svi", (result.model, result.model_args, result.model_kwargs)
        params = result.params
        f0, m0, d0 = _split_args(tuple(result.model_args or ()), result.model_kwargs or {})
        draws = sample_posterior(
            result,
            f0 if features is None else features,
            m0 if mdp is None else mdp,
            num_samples,
            seed,
            demos=d0 if demos is None else demos,
        )
        samples = {k: np.asarray(v)[None] for k, v in draws.items()}
    elif isinstance(result, Mapping):
        kind, stored = "samples", (None, (), {})
        samples = {
            k: np.asarray(v) if group_by_chain else np.asarray(v)[None] for k, v in result.items()
        }
        if not samples:
            raise ValueError("result: the dict of samples is empty")
    else:
        raise TypeError(
            "result must be an MCMCResult, LaplaceResult, FitResult or a dict of samples; "
            f"got {type(result).__name__}"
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

    if params:
        model = handlers.substitute(model, data={k: jnp.asarray(v) for k, v in params.items()})
    sites = model_sites(model, args, kwargs)
    latent_names = [n for n, s in sites.items() if s["type"] == "sample" and not s["observed"]]
    missing = [n for n in latent_names if n not in samples]
    if missing:
        raise ValueError(f"result has no samples of the model's latent site(s) {missing}")
    flat, shape = _flatten({n: samples[n] for n in latent_names})
    derived = [n for n, s in sites.items() if s["type"] == "deterministic" and n not in samples]
    if derived:  # e.g. samples of the latents only: recompute the reward
        more = Predictive(model, posterior_samples=flat, return_sites=derived)(
            jax.random.PRNGKey(0), *args, **kwargs
        )
        samples.update(
            {k: np.asarray(v).reshape(*shape, *np.shape(v)[1:]) for k, v in more.items()}
        )
    loglik: dict[str, np.ndarray] = {}
    if demos is not None:
        ll = jax.jit(lambda z: numpyro_log_likelihood(model, z, *args, **kwargs))(flat)
        loglik = {
            k: np.asarray(v).reshape(*shape, *np.shape(v)[1:])
            for k, v in ll.items()
            if not sites.get(k, {}).get("factor", False)  # factors are not data
        }
    if kind in ("svi", "laplace", "samples") and demos is not None:
        stats = {"lp": _log_joint(model, flat, args, kwargs, shape)}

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


@jax.jit
def _soft_policies(mdp: Any, rewards: jax.Array) -> jax.Array:
    """(chains, draws, S, A) soft-optimal policies of (chains, draws, S) rewards."""
    one = jax.vmap(lambda r: soft_value_iteration(mdp, r).policy)
    return jax.vmap(one)(rewards)


def identified_diagnostics(result: MCMCResult, mdp: Any = None, reward: str = "reward") -> Any:
    """R-hat and effective sample sizes of what the demonstrations identify.

    A reward model's latents are often weakly identified (DGP-IRL's V, B and D
    reach the reward only through a kernel with long lengthscales) and the
    MaxEnt likelihood does not see a constant added to the reward, so chains
    are judged on the reward, the centred reward ``r - mean_s r`` and, given
    the MDP, the soft-optimal policy of each draw.

    Args:
        result: an :class:`MCMCResult` with a ``reward`` site of shape
            (chains, draws, S).
        mdp: the training MDP; the soft-policy row is left out without it.
        reward: the name of the reward site.

    Returns:
        A :class:`pandas.DataFrame` with a row per quantity (``"reward"``,
        ``"centred reward"``, ``"soft policy"``) and columns ``max_r_hat``,
        ``min_ess_bulk`` and ``min_ess_tail``, each over every state (and
        action), by ArviZ's rank-normalised split R-hat and ESS.
    """
    import pandas as pd  # ArviZ's dependency

    az = _arviz()

    if not isinstance(result, MCMCResult):
        raise TypeError(f"result must be an MCMCResult; got {type(result).__name__}")
    if reward not in result.samples:
        raise ValueError(f"result has no {reward!r} site; its sites are {sorted(result.samples)}")
    r = np.asarray(result.samples[reward], np.float64)  # (chains, draws, S)
    quantities = {"reward": r, "centred reward": r - r.mean(-1, keepdims=True)}
    if mdp is not None:
        quantities["soft policy"] = np.asarray(_soft_policies(mdp, jnp.asarray(r)))
    rows = {}
    for name, x in quantities.items():
        data = az.convert_to_dataset(x)
        rows[name] = {
            "max_r_hat": float(az.rhat(data)["x"].max()),
            "min_ess_bulk": float(az.ess(data, method="bulk")["x"].min()),
            "min_ess_tail": float(az.ess(data, method="tail")["x"].min()),
        }
    return pd.DataFrame(rows).T
