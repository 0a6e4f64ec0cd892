"""Every repository file the README and the docs name exists (they must stand on their own)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "DESIGN-NOTES.md", "REPRODUCTION.md", *sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")
)]  # fmt: skip
#: A path into one of the repository's folders, e.g. ``bench/reproduce.py``.
PATH = re.compile(r"(?<![\w/.-])((?:dgpirl_ppl|bench|notebooks|tests|docs|\.ci)/[\w./*-]*\w)")


def _named(text: str) -> set[str]:
    names = set()
    for match in PATH.findall(text):
        if "*" in match or "NN_" in match or match.endswith("_"):
            continue  # a pattern (tests/data/hw32_*), not a file
        names.add(match.rstrip("."))
    return names


@pytest.mark.parametrize("doc", DOCS)
def test_every_named_file_exists(doc):
    missing = sorted(p for p in _named((ROOT / doc).read_text()) if not (ROOT / p).exists())
    assert not missing, f"{doc} names files that are not in the repository: {missing}"


def test_the_check_sees_paths():
    text = "see `bench/reproduce.py`, tests/data/hw32_*, notebooks/NN_name.py and dgpirl_ppl/gp/."
    assert _named(text) == {"bench/reproduce.py", "dgpirl_ppl/gp"}
