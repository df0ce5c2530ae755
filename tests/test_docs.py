"""The documentation is self-contained: every section the code cites exists in docs/theory.md,
the documents link nothing outside the repository, and no internal issue numbers are cited."""

from __future__ import annotations

import re
from pathlib import Path

from tests.helpers import ROOT

SRC = ROOT / "src" / "forklift_ftc"
THEORY = ROOT / "docs" / "theory.md"

#: a section citation: "§4", "§4.3", "§ 10.9" (the "step 6" of "§4.3 step 6" is not a section)
CITATION = re.compile(r"§ ?(\d+(?:\.\d+)*)")
#: a numbered heading of theory.md: "## 4. Adaptive ...", "### 4.3 Gain design"
HEADING = re.compile(r"^#{1,6}\s+(\d+(?:\.\d+)*)\.?\s", re.MULTILINE)
ISSUE = re.compile(r"issue #\d", re.IGNORECASE)


def _doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _cited_sections() -> dict[str, list[str]]:
    """Section number -> the places ("path:line") that cite it, over src/forklift_ftc/**/*.py."""
    cited: dict[str, list[str]] = {}
    for path in sorted(SRC.rglob("*.py")):
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for m in CITATION.finditer(line):
                cited.setdefault(m.group(1), []).append(f"{path.relative_to(ROOT)}:{lineno}")
    return cited


def test_theory_headings_are_unique_and_numbered():
    headings = HEADING.findall(THEORY.read_text(encoding="utf-8"))
    assert headings, "docs/theory.md has no numbered headings"
    dupes = sorted({h for h in headings if headings.count(h) > 1})
    assert not dupes, f"docs/theory.md numbers these headings twice: {dupes}"


def test_every_cited_section_exists_in_theory():
    cited = _cited_sections()
    assert cited, "no section citation found in src/ (is the regex or the path wrong?)"
    headings = set(HEADING.findall(THEORY.read_text(encoding="utf-8")))
    missing = {sec: places for sec, places in cited.items() if sec not in headings}
    report = "\n".join(f"  §{sec}: cited at {', '.join(places[:5])}" + (" ..." if len(places) > 5 else "")
                       for sec, places in sorted(missing.items()))
    assert not missing, f"sections cited in src/ but missing as headings in docs/theory.md:\n{report}"


def test_docs_reference_nothing_outside_the_repository():
    bad = []
    for path in _doc_files():
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if "../shared" in line or "shared/" in line:
                bad.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert not bad, "documents refer to files outside the repository:\n" + "\n".join(bad)


def test_relative_links_in_docs_resolve():
    link = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
    bad = []
    for path in _doc_files():
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for m in link.finditer(line):
                target = m.group(1)
                if re.match(r"^[a-z]+:", target):           # http:, https:, mailto:
                    continue
                resolved = (path.parent / target).resolve()
                if not resolved.is_relative_to(ROOT) or not resolved.exists():
                    bad.append(f"{path.relative_to(ROOT)}:{lineno}: {target}")
    assert not bad, "links that do not resolve to a file in the repository:\n" + "\n".join(bad)


def test_no_internal_issue_numbers():
    files = sorted(SRC.rglob("*.py")) + sorted((ROOT / "docs").glob("*.md"))
    bad = []
    for path in files:
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if ISSUE.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert not bad, "internal issue numbers cited (rewrite the sentence without them):\n" + "\n".join(bad)
