"""Reward models as NumPyro programs: ``maxent`` (linear), ``gpirl``, ``dgpirl`` (any depth),
and the blocks to write your own.

Every model has the signature ``model(features, mdp, demos=None, **options)``,
records ``numpyro.deterministic("reward", r)`` with r of shape (S,) for (S, F)
state features, (S, A) for (S, A, F) state-action features (a GP model is
then a GP over the S * A state-action points, its per-point sites in the
plate ``"states"`` with S * A rows), and
observes (or, with ``demos=None``, simulates) the demonstrations at the site
``"demos"`` in the plate ``"demonstrations"``. ``dgpirl`` is written from
the public blocks (``models/blocks.py``) -- :func:`latent_layer`,
:func:`reward_gp`, :func:`observe_demonstrations`, :func:`inducing_states`,
:func:`frozen_param` -- which a variant reuses with other kernels, inputs,
layers or sites, with ``dgpirl``'s defaults. The blocks mark their sites, so
the inference code reads a program's :class:`Structure` (its latent layers,
reward GP, plate over states) from a trace (:func:`structure_of`); a model may
also declare one (``model.structure``), which wins.
"""

from __future__ import annotations

from .blocks import (
    InducingStates,
    inducing_prior,
    inducing_states,
    latent_layer,
    reward_gp,
)
from .common import frozen_param, observe_demonstrations
from .deepgp import dgpirl
from .gpirl import gpirl
from .maxent import maxent
from .starts import starts_run
from .structure import STATE_PLATE, LatentLayer, Structure, structure_of

__all__ = [
    "dgpirl",
    "gpirl",
    "maxent",
    "latent_layer",
    "reward_gp",
    "observe_demonstrations",
    "inducing_states",
    "InducingStates",
    "frozen_param",
    "inducing_prior",
    "starts_run",
    "LatentLayer",
    "Structure",
    "STATE_PLATE",
    "structure_of",
]
