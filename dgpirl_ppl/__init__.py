"""dgpirl_ppl: Deep Gaussian Process IRL (Jin et al., UAI 2017) as a NumPyro extension.

The flat namespace holds the MDP layer and the likelihood; the submodules
``worlds``, ``gp``, ``models``, ``inference``, ``baselines``, ``experiments``
and ``plotting`` hold the rest.
"""

from __future__ import annotations

from . import mdp
from .likelihood import MaxEntIRL, maxent_irl_factor, maxent_log_likelihood
from .mdp import (
    ConvergenceWarning,
    Demonstrations,
    Solution,
    TabularMDP,
    ValueScore,
    expected_value_difference,
    occupancy,
    policy_return,
    policy_value,
    sample_demonstrations,
    soft_value_iteration,
    state_action_counts,
    value_iteration,
    value_score,
)

__version__ = "0.1.0"

__all__ = [
    "ConvergenceWarning",
    "Demonstrations",
    "MaxEntIRL",
    "Solution",
    "TabularMDP",
    "ValueScore",
    "expected_value_difference",
    "maxent_irl_factor",
    "maxent_log_likelihood",
    "mdp",
    "occupancy",
    "policy_return",
    "policy_value",
    "sample_demonstrations",
    "soft_value_iteration",
    "state_action_counts",
    "value_iteration",
    "value_score",
]


def __getattr__(name):
    # Lazy submodules keep `import dgpirl_ppl` light (no GP/NumPyro model code).
    import importlib

    if name in ("worlds", "gp", "models", "inference", "baselines", "experiments", "plotting"):
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
