"""Sphinx configuration of the dgpirl_ppl documentation.

Build (from the repository root, after ``pip install ".[docs]"``)::

    sphinx-build -W --keep-going -b html docs docs/_build/html

Nothing is executed: the notebooks are rendered from the outputs stored in
``notebooks/NN_name.ipynb``, copied into ``docs/_notebooks/`` when the build
starts. The API reference (``docs/api/``) is generated from each public
package's ``__all__`` by the local extension ``docs/_ext/public_api.py``, which
also fails the build on a public name without a docstring, an ``Args:`` or a
``Returns:`` section.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(ROOT))  # the checkout's dgpirl_ppl, installed or not

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import dgpirl_ppl  # noqa: E402

project = "dgpirl_ppl"
author = "dgpirl_ppl contributors"
copyright = "dgpirl_ppl contributors, MIT licence"
release = dgpirl_ppl.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "myst_nb",
    "public_api",
]

# -- sources ---------------------------------------------------------------

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "**.ipynb_checkpoints", "_ext"]


def _copy_notebooks() -> None:
    """``notebooks/*.ipynb`` -> ``docs/_notebooks/``, rewriting only what changed."""
    target = DOCS / "_notebooks"
    target.mkdir(exist_ok=True)
    wanted = {p.name: p for p in sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))}
    for stale in target.glob("*.ipynb"):
        if stale.name not in wanted:
            stale.unlink()
    for name, source in wanted.items():
        dest = target / name
        if dest.exists() and dest.read_bytes() == source.read_bytes():
            continue
        tmp = dest.with_suffix(f".tmp{os.getpid()}")
        shutil.copyfile(source, tmp)
        os.replace(tmp, dest)  # atomic: a concurrent build never reads half a file


_copy_notebooks()

# -- MyST and notebooks ----------------------------------------------------

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 6
nb_execution_mode = "off"  # render the stored outputs; never run a notebook
nb_merge_streams = True
nb_output_stderr = "show"

# -- autodoc and napoleon --------------------------------------------------

autodoc_typehints = "signature"
autodoc_member_order = "bysource"
autodoc_preserve_defaults = True
autodoc_default_options = {"member-order": "bysource"}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = False
napoleon_attr_annotations = False

# A reference that resolves to nothing is a warning (an error under -W). The
# local extension resolves a name the way the docstring's module sees it
# (``public_api._resolve_by_object``): to its entry in the reference, or, for an
# object without one (a private helper, a name of numpy or JAX), to plain code.
nitpicky = True
# The libraries this one builds on are not documented here (no intersphinx: the
# build is offline), so a reference into them, which the extension cannot
# import (an annotation's ``jax.jaxlib._jax.Array``), is not an error.
nitpick_ignore_regex = [
    (r"py:.*", r"(jax|jaxlib|numpy|numpyro|optax|arviz|matplotlib|gymnasium|scipy|pandas)\..*"),
    (r"py:class", r"ArrayLike"),  # jax.typing's, in annotations
]

# -- HTML ------------------------------------------------------------------

html_theme = "furo"
html_title = f"dgpirl_ppl {release}"
html_static_path = []
html_show_sourcelink = False
