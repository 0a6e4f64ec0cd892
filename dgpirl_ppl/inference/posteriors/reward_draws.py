"""Draws of rewards from a posterior at a fit: the Laplace one, or NUTS on the fitted model."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.handlers import condition, substitute
from numpyro.infer import Predictive

from ...models.common import check_features
from ...models.structure import structure_of
from .mcmc import MCMCResult, init_to_gaussian, run_nuts
from .point import as_fit
from .posterior import sample_posterior
from .predict import global_latents
from .reward_posterior import LaplaceGuide, _laplace_at, _split

__all__ = ["NUTS_INITS", "nuts_posterior", "posterior_rewards"]


#: nuts_posterior's ``init`` choices.
NUTS_INITS = ("laplace", "fit", "uniform")


def nuts_posterior(
    fit_result: Any,
    *args: Any,
    init: str = "laplace",
    model_kwargs: dict | None = None,
    **nuts_options: Any,
) -> MCMCResult:
    """NUTS on the fitted model, with the fit's params and fixed sites held (empirical Bayes).

    The model is run with the fit's params (``W``, ``Z``, ``Xu``, ...)
    substituted and every global latent that :func:`laplace_posterior` would
    hold fixed (learned kernel hyperparameters) conditioned on its fitted
    value, so that NUTS and the Laplace approximation target the same
    posterior; ``**nuts_options`` go to :func:`~dgpirl_ppl.inference.run_nuts`.

    The sampler is set up from the fit unless ``nuts_options`` say otherwise:
    4 chains (R-hat compares them); the mass matrix dense over the Gaussian
    sites (``V`` and ``f`` for DGP-IRL: their posterior is strongly
    correlated) and diagonal over the per-state ones; and, with
    ``init="laplace"``, each chain started at its own draw of each Gaussian
    site's Laplace marginal (chains that start apart make R-hat meaningful)
    with the Laplace covariance as the warm-up's first mass matrix. On
    notebook 04's world this cut the leapfrog steps per draw from 255 (a
    uniform start, a diagonal mass) to 62; judge the chains with
    :func:`~dgpirl_ppl.inference.identified_diagnostics`.

    ``nuts_posterior(model, features, mdp, demos)`` fits the model first
    (:func:`~dgpirl_ppl.inference.posteriors.point.point_fit`; ``model_kwargs`` its options).

    Args:
        fit_result: a point fit with its model, guide and arguments attached,
            or a model (then ``*args`` are its data).
        *args: the model's positional arguments, when ``fit_result`` is a model.
        model_kwargs: the model's options, when ``fit_result`` is a model.
        init: ``"laplace"`` (above), ``"fit"`` (every chain at the fitted
            point) or ``"uniform"`` (NumPyro's ``init_to_uniform``, as
            :func:`run_nuts`).
        **nuts_options: :func:`run_nuts`'s options, and ``sites`` (which
            sites are Gaussian, as :func:`laplace_posterior`'s).

    Returns:
        The :class:`MCMCResult` of :func:`run_nuts` (4 chains unless
        ``num_chains`` says otherwise); :func:`posterior_rewards` draws its
        rewards, on the training world or a transfer world.
    """
    if init not in NUTS_INITS:
        raise ValueError(f"init must be one of {NUTS_INITS}; got {init!r}")
    fit_result = as_fit(fit_result, args, model_kwargs, "nuts_posterior")
    sites = nuts_options.pop("sites", None)
    split = _split(fit_result, sites)
    model = condition(substitute(fit_result.model, data=split.params), data=split.fixed)
    options = {"dense_mass": [tuple(split.gaussian)], "num_chains": 4, **nuts_options}
    if init == "fit":
        options.setdefault(
            "init_strategy", init_to_gaussian(loc={k: split.start[k] for k in split.gaussian})
        )
    elif init == "laplace":
        guide = _laplace_at(fit_result, split).guide
        marginals = guide.marginals()
        real = {k: v for k, v in marginals.items() if k not in guide.transforms}
        mode = guide.median()  # a site off the reals (a scale) starts at the mode
        options.setdefault(
            "init_strategy",
            init_to_gaussian(
                loc={
                    **{k: mode[k] for k in guide.transforms},
                    **{k: m for k, (m, _) in real.items()},
                },
                scale_tril={k: jnp.linalg.cholesky(cov) for k, (_, cov) in real.items()},
            ),
        )
        if options["dense_mass"] == [tuple(guide.shapes)]:
            options.setdefault("inverse_mass_matrix", {tuple(guide.shapes): guide.covariance})
    return run_nuts(model, *split.args, **{**split.kwargs, **options})


def posterior_rewards(
    posterior: Any, num: int, seed: int = 0, features: Any = None, mdp: Any = None
) -> np.ndarray:
    """(num, S') reward draws from a posterior: a :func:`laplace_posterior` fit or an :class:`MCMCResult`.

    Args:
        posterior: what :func:`laplace_posterior` or :func:`nuts_posterior` returned.
        num: draws (NUTS: drawn from the chains without replacement while
            there are enough, else with).
        seed: the draws' seed.
        features: (S', F) features of a transfer world (default the training
            world's). NUTS's own reward draws are returned on the training
            world; on a transfer world its global draws (``V``, ``f``, ``u``,
            ``w``) are pushed through the model, whose per-state sites are
            drawn from their conditionals given them.
        mdp: the transfer world's MDP (only its state count is checked).

    Returns:
        (num, S') float64 numpy array, S' the rows of ``features`` (the
        training world's S by default).
    """
    if isinstance(num, bool) or int(num) != num or num < 1:
        raise ValueError(f"num must be a positive integer; got {num!r}")
    num = int(num)
    if isinstance(posterior, MCMCResult):
        return _nuts_rewards(posterior, num, seed, features, mdp)
    if not isinstance(getattr(posterior, "guide", None), LaplaceGuide):
        raise TypeError(
            "posterior must come from laplace_posterior or nuts_posterior; got "
            f"{type(posterior).__name__}"
        )
    if features is None:
        features, mdp = posterior.model_args[0], posterior.model_args[1]
    draws = sample_posterior(posterior, features, mdp, num_samples=num, seed=seed)
    return np.asarray(draws[structure_of(posterior.model).reward], np.float64)


def _nuts_rewards(result: MCMCResult, num: int, seed: int, features: Any, mdp: Any):
    sites = structure_of(result.model, *result.args, **result.kwargs)
    flat = result.get_samples(group_by_chain=False)
    total = next(iter(flat.values())).shape[0]
    key = jax.random.PRNGKey(int(seed))
    if num <= total:
        idx = np.asarray(jax.random.permutation(key, total)[:num])
    else:
        idx = np.asarray(jax.random.randint(key, (num,), 0, total))
    if features is None:
        return np.asarray(flat[sites.reward][idx], np.float64)
    if mdp is not None:
        check_features(features, mdp)
    kwargs = {k: v for k, v in result.kwargs.items() if k not in sites.init_options}
    names = global_latents(result.model, {}, result.args, result.kwargs)
    samples = {k: jnp.asarray(flat[k][idx]) for k in names if k in flat}
    predictive = Predictive(result.model, posterior_samples=samples, return_sites=[sites.reward])
    run_mdp = None if sites.predicts_without_mdp else mdp
    out = predictive(jax.random.fold_in(key, 1), features, run_mdp, None, **kwargs)
    return np.asarray(out[sites.reward], np.float64)
