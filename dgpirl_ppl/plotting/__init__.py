"""Pictures of benchmark worlds and rewards (numpy and matplotlib only).

Figures are built with :class:`matplotlib.figure.Figure` directly, not through
``pyplot``: nothing global is kept, no display is needed, and ``fig.savefig``
renders with Agg. In a notebook, a returned figure displays itself.

Worlds are duck-typed: a world needs ``name``, ``shape`` (``(n, n)`` for the
grids, ``(length, lanes, speeds)`` for the highway) and optionally ``layout``
(object colours, cell colours, car maps) and ``params``.

The package's modules, each re-exported here:

- :mod:`.maps`: reward maps and posterior uncertainty maps on a world (paper
  Figures 2 and 4) -- :func:`plot_reward`, :func:`plot_rewards`,
  :func:`plot_reward_uncertainty`, :func:`reward_grid`.
- :mod:`.diagnostics`: loss traces and calibration -- :func:`plot_loss_trace`,
  :func:`plot_calibration`.
- :mod:`.experiments`: EVD curves, the speeding box plot and the latent-space
  scatter (paper Figures 3, 5, 6 and 7) -- :func:`plot_evd_curves`,
  :func:`plot_speeding`, :func:`plot_latent`.
- :mod:`._base`: what they share -- the colours (:data:`PALETTE`,
  :data:`CELL_COLOURS`), the panel size (:data:`PANEL_INCHES`) and the map
  drawing primitives.
"""

from __future__ import annotations

# CELL_COLOURS and PANEL_INCHES stay package attributes, outside __all__ as before.
from ._base import CELL_COLOURS as CELL_COLOURS
from ._base import PALETTE
from ._base import PANEL_INCHES as PANEL_INCHES
from .diagnostics import plot_calibration, plot_loss_trace
from .experiments import plot_evd_curves, plot_latent, plot_speeding
from .maps import plot_reward, plot_reward_uncertainty, plot_rewards, reward_grid

__all__ = [
    "PALETTE",
    "plot_calibration",
    "plot_evd_curves",
    "plot_latent",
    "plot_loss_trace",
    "plot_reward",
    "plot_reward_uncertainty",
    "plot_rewards",
    "plot_speeding",
    "reward_grid",
]
