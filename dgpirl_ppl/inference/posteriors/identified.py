"""Convergence diagnostics of NUTS on what the demonstrations identify.

:func:`identified_diagnostics`: R-hat and effective sample sizes of the
reward, the centred reward and the soft-optimal policy, rather than of
weakly identified latents.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ...mdp import soft_value_iteration
from ._arviz import _arviz
from .mcmc import MCMCResult

__all__ = ["identified_diagnostics"]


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
