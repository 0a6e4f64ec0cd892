"""Non-probabilistic IRL baselines: MMP, MWAL and LEARCH (Levine's toolkit's formulations).

Each baseline is ``method(features, mdp, demos, *, seed=0, iterations=..., ...)``
and returns a :class:`LinearRewardModel`: the reward on the training states
(``.reward``, (S,)) and the weights that transfer it to new features
(``.predict(new_features)``). Only :mod:`dgpirl_ppl.mdp` is used.
"""

from __future__ import annotations

from .common import LinearRewardModel
from .learch import learch
from .mmp import mmp
from .mwal import mwal

__all__ = ["BASELINES", "LinearRewardModel", "learch", "mmp", "mwal"]

#: The baselines by name.
BASELINES = {"mmp": mmp, "mwal": mwal, "learch": learch}
