"""Benchmark worlds: object world, binary world, highway and a plain grid.

Each constructor returns a :class:`World` (``mdp``, ``features``, ``reward``,
``shape``, ``params``, ``sample_demonstrations``). Construction is numpy only
and deterministic bit for bit given the seed; an explicit placement rebuilds a
given world (e.g. one exported from the original toolkit).
"""

from __future__ import annotations

from dgpirl_ppl.worlds.base import World, transfer_worlds
from dgpirl_ppl.worlds.binaryworld import binaryworld
from dgpirl_ppl.worlds.grid import grid_transitions
from dgpirl_ppl.worlds.gridworld import gridworld
from dgpirl_ppl.worlds.highway import highway, speeding_probability
from dgpirl_ppl.worlds.objectworld import objectworld

__all__ = [
    "World",
    "binaryworld",
    "grid_transitions",
    "gridworld",
    "highway",
    "objectworld",
    "speeding_probability",
    "transfer_worlds",
]
