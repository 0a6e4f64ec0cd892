"""ArviZ, imported on first use: the one place the library imports it (for
:mod:`.arviz_io`'s conversion and :mod:`.identified`'s diagnostics)."""

from __future__ import annotations

import warnings


def _arviz():
    """ArviZ, imported on first use: it takes about 1.7 s, a third of importing
    ``dgpirl_ppl.inference``, and only these converters need it."""
    with warnings.catch_warnings():  # ArviZ 0.23 announces its 1.0 refactor on import
        warnings.simplefilter("ignore", FutureWarning)
        import arviz

    return arviz
