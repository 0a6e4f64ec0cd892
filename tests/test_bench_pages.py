"""The pages' generated tables: each ``<!-- bench:NAME -->`` section is filled by
the bench it names, and the mechanism that writes them keeps the rest of a page."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "REPRODUCTION.md", *sorted((ROOT / "docs").glob("*.md"))]
SECTION = re.compile(r"<!-- bench:(\w+) -->\n(.*?)<!-- /bench:\1 -->", re.S)


@pytest.fixture(scope="module")
def common():
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        import _common

        yield _common
    finally:
        sys.path.remove(str(ROOT / "bench"))


def _sections():
    for page in PAGES:
        for m in SECTION.finditer(page.read_text()):
            yield page, m.group(1), m.group(2)


def test_every_generated_section_is_filled_by_the_bench_it_names():
    seen = list(_sections())
    assert len(seen) >= 8
    for page, name, body in seen:
        where = f"{page.relative_to(ROOT)} <!-- bench:{name} -->"
        first = re.match(r"`python (bench/\w+\.py)[^`]*` \(([^)]*)\):", body)
        assert first, f"{where} does not open with its command and machine line: {body[:80]!r}"
        script = ROOT / first.group(1)
        assert script.exists(), f"{where} names {first.group(1)}, which is not in bench/"
        assert "--page" in script.read_text() or "add_page_argument" in script.read_text(), where
        assert "|---" in body, f"{where} holds no table"
        assert not re.search(r"\b20\d\d-\d\d-\d\d\b", body), f"{where} carries a date"


def test_write_section_replaces_only_between_its_markers(common, tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# Title\n\n<!-- bench:x -->\nold\n<!-- /bench:x -->\n\nafter\n")
    assert common.write_section(page, "x", "new table\n")
    assert (
        page.read_text() == "# Title\n\n<!-- bench:x -->\nnew table\n<!-- /bench:x -->\n\nafter\n"
    )
    assert not common.write_section(page, "y", "nothing")


def test_the_command_a_page_shows_leaves_out_where_it_wrote(common, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["bench/planning.py"])
    argv = ["--sizes", "32", "--page", "docs/benchmarks.md", "--out=x.jsonl", "--dtype", "float64"]
    assert common.command_line(argv) == "python bench/planning.py --sizes 32 --dtype float64"


def test_write_pages_stamps_the_command_and_an_undated_machine_line(common, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["bench/fit_speed.py"])
    page = tmp_path / "page.md"
    page.write_text("<!-- bench:fit_speed -->\n<!-- /bench:fit_speed -->\n")
    machine = "# 2026-12-24 10:00 | vm CPU, 2 cores, cpu | python 3.11.7 | dtype float64"
    common.write_pages([page], "fit_speed", machine, ["| a |", "|---|", "| 1 |"], "one fit", [])
    body = page.read_text()
    assert body.startswith(
        "<!-- bench:fit_speed -->\n`python bench/fit_speed.py` (vm CPU, 2 cores, cpu | "
        "python 3.11.7 | dtype float64):\n\nOne fit:\n\n| a |\n|---|\n| 1 |\n"
    )
    assert "2026" not in body
