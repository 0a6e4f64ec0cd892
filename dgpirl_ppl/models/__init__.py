"""Reward models as NumPyro programs: ``maxent`` (linear), ``gpirl``, ``dgpirl`` (any depth).

Every model has the signature ``model(features, mdp, demos=None, **options)``,
records ``numpyro.deterministic("reward", r)`` with r of shape (S,), and
observes (or, with ``demos=None``, simulates) the demonstrations at the site
``"demos"`` in the plate ``"demonstrations"``. Each declares its sites by
role in a :class:`Structure` (``model.structure``), which the inference code
reads through :func:`structure_of`; a user's program can declare one too.
``dgpirl`` is built from the blocks :func:`latent_layer` and :func:`reward_gp`
(``models/blocks.py``), which a variant can reuse with other kernels, inputs
or priors and keep the paper's variational family
(:class:`~dgpirl_ppl.inference.PaperGuide` reads the layers it builds).
"""

from __future__ import annotations

from .blocks import inducing_prior, latent_layer, reward_gp
from .deepgp import dgpirl
from .gpirl import gpirl
from .maxent import maxent
from .structure import STATE_PLATE, LatentLayer, Structure, structure_of

__all__ = [
    "dgpirl",
    "gpirl",
    "maxent",
    "inducing_prior",
    "latent_layer",
    "reward_gp",
    "LatentLayer",
    "Structure",
    "STATE_PLATE",
    "structure_of",
]
