"""The design document is the project's own: every ``docs/<file>.md §<section>`` that the code
cites exists, and nothing cites a file outside the repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("model", "phy", "frontend", "factors", "backend", "slam5g", "examples", "benchmarks")
CITATION = re.compile(r"docs/([a-z_]+\.md)(?:\s+§([^\s,;.)`\"]+(?:[ \n]+[^\s,;.)`\"§]+)*))?")


def sources() -> list[Path]:
    return [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]


def headings(name: str) -> list[str]:
    text = (ROOT / "docs" / name).read_text()
    return [line[3:].strip() for line in text.splitlines() if line.startswith("## ")]


def test_every_cited_section_exists():
    cited = 0
    unsectioned: list[str] = []
    for path in sources():
        for match in CITATION.finditer(path.read_text()):
            name, section = match.groups()
            assert (ROOT / "docs" / name).is_file(), f"{path}: cites docs/{name}"
            if section:
                words = " ".join(section.split())
                assert any(words.startswith(h) for h in headings(name)), (
                    f"{path}: cites docs/{name} §{words}; its sections: {headings(name)}"
                )
            else:
                unsectioned.append(f"{path.relative_to(ROOT)}: docs/{name}")
            cited += 1
    # a package's overview may cite a whole file; everything else names the section it rests on
    assert [u for u in unsectioned if "__init__.py" not in u] == [], unsectioned
    assert cited >= 40


def test_nothing_cites_the_spec_outside_the_repository():
    for path in sources():
        assert "SPEC §" not in path.read_text(), path


def test_the_index_lists_every_file():
    index = (ROOT / "docs" / "README.md").read_text()
    for page in (ROOT / "docs").glob("*.md"):
        assert page.name == "README.md" or page.name in index, page.name
