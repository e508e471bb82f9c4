"""The repository stands alone: a user's clone has no developer documents and
no sibling ``shared/`` folder, so no file of the project may point at them,
and every ``docs/...`` page that code, config, tools or docs cite exists.

Tests may read the developers' real data files (``tests/conftest.py`` skips
those tests when the folder is absent), so ``tests/`` is exempt from the
``shared`` rule but not from the others."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Build products, environments and caches: not part of the repository.
SKIP_DIRS = {
    ".git",
    ".venv",
    "venv",
    "site",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    ".hypothesis",
    "build",
    "dist",
}
#: The developers' documents (kept outside the repository).
DEVELOPER_DOCS = ("reference-paper.md", "model-notes.md", "domain.md", "design.md", "style.md")
OUTSIDE = re.compile(r"\.\./shared|shared/(?:docs|data|hooks)|/work/|\bshared\"\s*/|\"shared\"")
ISSUE = re.compile(r"\b[Ii]ssues? \d+")
DOC_CITATION = re.compile(r"docs/([A-Za-z0-9_\-/]+\.(?:md|png))")


def _project_files() -> list[Path]:
    out = []
    for p in ROOT.rglob("*"):
        rel = p.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts):
            continue
        if p.is_file():
            out.append(p)
    return out


def _text(p: Path) -> str | None:
    try:
        return p.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError):
        return None  # binary (MCAP, PNG): no references to read


FILES = [p for p in _project_files() if _text(p) is not None]
THIS = Path(__file__).resolve()


def _hits(pattern: re.Pattern[str], files: list[Path]) -> list[str]:
    found = []
    for p in files:
        if p.resolve() == THIS:
            continue
        for n, line in enumerate(_text(p).splitlines(), 1):  # type: ignore[union-attr]
            if pattern.search(line):
                found.append(f"{p.relative_to(ROOT)}:{n}: {line.strip()}")
    return found


def test_the_scan_sees_the_project():
    names = {p.relative_to(ROOT).as_posix() for p in FILES}
    assert {
        "README.md",
        "rigctl/vehicle/__init__.py",
        "config/rig.toml",
        "docs/model.md",
        "tools/bench/iterate.py",
    } <= names


def test_nothing_outside_tests_points_at_the_shared_folder():
    outside_tests = [p for p in FILES if p.relative_to(ROOT).parts[0] != "tests"]
    assert _hits(OUTSIDE, outside_tests) == []


@pytest.mark.parametrize("name", DEVELOPER_DOCS)
def test_no_file_cites_a_developer_document(name):
    pattern = re.compile(r"(?<![\w/])" + re.escape(name))
    # docs/design.md or the like inside the repository would be fine; none exists
    assert not (ROOT / "docs" / name).exists()
    assert _hits(pattern, FILES) == []


def test_no_file_cites_an_issue_number():
    """An issue number means nothing in a user's clone: say what the issue said."""
    assert _hits(ISSUE, FILES) == []


def test_every_cited_docs_page_exists():
    missing = []
    for p in FILES:
        if p.resolve() == THIS:
            continue
        for m in DOC_CITATION.finditer(_text(p)):  # type: ignore[arg-type]
            if not (ROOT / "docs" / m.group(1)).is_file():
                missing.append(f"{p.relative_to(ROOT)}: docs/{m.group(1)}")
    assert missing == []


LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_relative_links_between_docs_resolve():
    broken = []
    for p in [*sorted((ROOT / "docs").glob("*.md")), ROOT / "README.md"]:
        for m in LINK.finditer(p.read_text(encoding="utf-8")):
            target = m.group(1)
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (p.parent / target).exists():
                broken.append(f"{p.relative_to(ROOT)}: {target}")
    assert broken == []


def test_the_scan_catches_what_it_forbids(tmp_path):
    """The patterns find the references this test exists to keep out."""
    samples = [
        "see ``/work/shared/docs/model-notes.md``",
        'ROOT.parent / "shared" / "data"',
        "../shared/data/rpc3",
        "(issue 12 item 7)",
    ]
    assert all(OUTSIDE.search(s) or ISSUE.search(s) for s in samples)
    assert not OUTSIDE.search("helpers shared by the subcommands")
    assert not ISSUE.search("a known issue with the valve")


def test_the_pictures_are_small_and_shown():
    """Every picture under docs/img is under 200 kB and shown by some page."""
    pages = "".join(p.read_text(encoding="utf-8") for p in (ROOT / "docs").glob("*.md"))
    images = sorted((ROOT / "docs" / "img").glob("*.png"))
    assert images
    for img in images:
        assert img.stat().st_size < 200_000, img.name
        assert f"img/{img.name}" in pages, f"{img.name} is shown by no page"
