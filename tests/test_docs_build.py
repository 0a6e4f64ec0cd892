"""The documentation site builds with warnings as errors.

``sphinx-build -W --keep-going -b html docs OUT`` in a subprocess, into a
temporary folder: a broken cross-reference, a docstring that does not parse,
a page outside every toctree, or a public name (in a package's ``__all__``)
without a docstring, an ``Args:`` or a ``Returns:`` section
(``docs/_ext/public_api.py``) fails it, and the failure shows the warnings.
Nothing is executed: the notebooks are rendered from their stored outputs.
Skipped only where Sphinx is not installed (``pip install ".[docs]"``).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: Seconds the build may take (about 20 s on 2 cores).
TIMEOUT = 600

sphinx = pytest.importorskip("sphinx", reason='sphinx is not installed (pip install ".[docs]")')


def _warnings(text: str) -> str:
    lines = [line for line in text.splitlines() if "WARNING" in line or "ERROR" in line]
    return "\n".join(lines) if lines else text[-6000:]


def test_docs_build_without_warnings(tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONWARNINGS": "ignore::DeprecationWarning"}
    cmd = [
        sys.executable, "-m", "sphinx",
        "-W", "--keep-going", "-q",
        "-b", "html",
        "-d", str(tmp_path / "doctrees"),
        str(DOCS), str(tmp_path / "html"),
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, (
        f"the docs build failed ({' '.join(cmd)}):\n{_warnings(proc.stderr + proc.stdout)}"
    )
    html = tmp_path / "html"
    for page in ("index", "getting_started", "concepts", "inference", "api/inference"):
        assert (html / f"{page}.html").is_file(), f"{page}.html was not built"
    assert list((html / "_notebooks").glob("01_*.html")), "the notebooks were not rendered"


def _checker():
    spec = importlib.util.spec_from_file_location("public_api", DOCS / "_ext" / "public_api.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_check_sees_a_missing_section(monkeypatch):
    checker = _checker()

    def documented(x, y=1):
        """Add.

        Args:
            x: a number.
            y: another.

        Returns:
            their sum.
        """
        return x + y

    def no_returns(x):
        """Add one.

        Args:
            x: a number.
        """
        return x + 1

    def no_args(x) -> None:
        """Print ``x``."""

    def undocumented():
        return 1

    package = types.ModuleType("fake_public_package")
    package.__all__ = ["documented", "no_returns", "no_args", "undocumented"]
    for f in (documented, no_returns, no_args, undocumented):
        setattr(package, f.__name__, f)
    monkeypatch.setitem(sys.modules, package.__name__, package)

    def found(name):
        return checker.problems(package.__name__, name)

    assert found("documented") == []
    assert found("no_returns") == [
        "the function returns a value but its docstring has no Returns: section"
    ]
    assert found("no_args") == [
        "the function takes arguments but its docstring has no Args: section"
    ]
    assert found("undocumented") == ["the function has no docstring"]
