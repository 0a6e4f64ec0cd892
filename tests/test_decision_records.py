"""DESIGN-NOTES.md is a file of decision records, and what cites it finds its entries.

Every ``###`` entry carries a ``**Status:**`` line (adopted, option, rejected,
or superseded by an entry that exists); no heading carries a date, a machine or
a clock time; and every ``DESIGN-NOTES.md, "..."`` citation in the README, the
reproduction record, the docs and the package names a phrase of some heading.
Plain text only: no JAX import.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTES = ROOT / "DESIGN-NOTES.md"
STATUSES = ("adopted", "option", "rejected", "superseded")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
STATUS = re.compile(r"^\*\*Status:\*\*\s*(.*)$")
LINK = re.compile(r"\[([^\]]+)\]\(#([^)\s]+)\)")
#: A citation: ``DESIGN-NOTES.md, "Title"`` or ``DESIGN-NOTES.md, "One", "Two"``.
CITATION = re.compile(r'DESIGN-NOTES\.md,\s*((?:"[^"]+"(?:,\s*)?)+)')
CITING = ["README.md", "REPRODUCTION.md", "docs/*.md", "dgpirl_ppl/**/*.py"]


def _lines(text: str) -> list[str]:
    """The lines of a markdown text outside fenced code blocks."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not fenced:
            out.append(line)
    return out


def _headings(text: str) -> list[tuple[int, str]]:
    return [(len(m[1]), m[2]) for line in _lines(text) if (m := HEADING.match(line))]


def _entries(text: str) -> list[tuple[str, list[str]]]:
    """Each ``###`` entry's title and the lines up to the next heading."""
    entries: list[tuple[str, list[str]]] = []
    body: list[str] | None = None
    for line in _lines(text):
        m = HEADING.match(line)
        if m:
            body = None
            if len(m[1]) == 3:
                body = []
                entries.append((m[2], body))
        elif body is not None:
            body.append(line)
    return entries


def _status(body: list[str]) -> str | None:
    for line in body:
        if m := STATUS.match(line.strip()):
            return m[1].strip()
    return None


def _slug(title: str) -> str:
    """GitHub's anchor for a heading."""
    return re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")


def _plain(text: str) -> str:
    return " ".join(text.replace("`", "").lower().split())


@pytest.fixture(scope="module")
def notes() -> str:
    return NOTES.read_text()


def test_the_notes_are_decision_records(notes):
    entries = _entries(notes)
    assert len(entries) > 20, "DESIGN-NOTES.md has too few ### entries to be the decision records"
    titles = [title for _, title in _headings(notes)]
    assert len(titles) == len(set(titles)), "two headings share a title (and an anchor)"


def test_every_entry_has_a_status(notes):
    bad = []
    for title, body in _entries(notes):
        status = _status(body)
        if status is None or not status.lower().startswith(STATUSES):
            bad.append(f"{title}: {status!r}")
    assert not bad, f"entries without a status of {STATUSES}: {bad}"


def test_no_heading_carries_a_date_machine_or_time(notes):
    bad = [
        title
        for _, title in _headings(notes)
        if re.search(r"20\d\d-\d\d", title)
        or "VM" in title
        or re.search("session", title, re.IGNORECASE)
        or re.search(r"\d\d:\d\d", title)
    ]
    assert not bad, f"headings with a date, a machine, 'session' or a clock time: {bad}"


def test_superseded_entries_name_an_existing_entry(notes):
    titles = {title for _, title in _headings(notes)}
    slugs = {_slug(title) for title in titles}
    bad = []
    for title, body in _entries(notes):
        status = _status(body) or ""
        if not status.lower().startswith("superseded"):
            continue
        links = LINK.findall(status)
        if not links or any(text not in titles or anchor not in slugs for text, anchor in links):
            bad.append(f"{title}: {status}")
    assert not bad, f"'superseded by' naming no existing heading: {bad}"


def test_every_anchor_link_resolves(notes):
    slugs = {_slug(title) for _, title in _headings(notes)}
    bad = sorted({anchor for _, anchor in LINK.findall(notes) if anchor not in slugs})
    assert not bad, f"links to anchors that no heading has: {bad}"


def test_the_slug_is_githubs():
    assert _slug("DGP-IRL's recommended settings") == "dgp-irls-recommended-settings"
    assert _slug("`SVI.init` under `jit`: faster once") == "sviinit-under-jit-faster-once"


def _cited(path: Path) -> list[str]:
    text = path.read_text()
    if path.suffix == ".py":
        text = re.sub(r"\n[ \t]*#:?[ \t]?", "\n", text)  # comments continued over lines
    flat = " ".join(text.split())
    return [q for m in CITATION.finditer(flat) for q in re.findall(r'"([^"]+)"', m[1])]


def _citing_files() -> list[Path]:
    paths = {p for pattern in CITING for p in ROOT.glob(pattern) if p.is_file()}
    return sorted(p for p in paths if "DESIGN-NOTES" in p.read_text())


def test_the_citation_check_sees_citations(tmp_path):
    py = tmp_path / "x.py"
    py.write_text('#: as measured (DESIGN-NOTES.md, "One BLAS\n#: thread during fits").\nx = 1\n')
    md = tmp_path / "x.md"
    md.write_text('(DESIGN-NOTES.md, "Where the planner\'s time went", "Anderson\'s Gram\nmatrix")')
    assert _cited(py) == ["One BLAS thread during fits"]
    assert _cited(md) == ["Where the planner's time went", "Anderson's Gram matrix"]


@pytest.mark.parametrize("path", _citing_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_citations_name_a_heading(path, notes):
    headings = [_plain(title) for _, title in _headings(notes)]
    bad = [q for q in _cited(path) if not any(_plain(q) in h for h in headings)]
    assert not bad, (
        f"{path.relative_to(ROOT)} cites DESIGN-NOTES.md entries no heading names: {bad}"
    )
