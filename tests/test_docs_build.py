"""The documentation builds as a site with ``mkdocs build --strict`` (every
warning fails: a broken link or anchor, a page missing from the nav), and
the strict build does catch a broken link. Skipped where mkdocs is not
installed (``pip install -e ".[docs]"``)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mkdocs")

ROOT = Path(__file__).resolve().parents[1]


def _build(project: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "mkdocs",
            "build",
            "--strict",
            "-f",
            str(project / "mkdocs.yml"),
            "-d",
            str(site),
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_docs_build_strict(tmp_path):
    done = _build(ROOT, tmp_path / "site")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "site" / "index.html").is_file()
    for page in (
        "user-guide",
        "bring-up",
        "api",
        "model",
        "conventions",
        "iteration",
        "safety",
        "formats",
        "monitoring",
        "architecture",
    ):
        assert (tmp_path / "site" / page / "index.html").is_file(), page
    assert (tmp_path / "site" / "img" / "report-overlay.png").is_file()


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        ("[the guide](no-such-page.md)", "no-such-page.md"),
        ("[a section](safety.md#no-such-anchor)", "no-such-anchor"),
    ],
)
def test_the_strict_build_fails_on_a_broken_link(tmp_path, edit, named):
    project = tmp_path / "project"
    shutil.copytree(ROOT / "docs", project / "docs")
    shutil.copy(ROOT / "mkdocs.yml", project / "mkdocs.yml")
    page = project / "docs" / "conventions.md"
    page.write_text(page.read_text(encoding="utf-8") + f"\nSee {edit}.\n", encoding="utf-8")
    done = _build(project, tmp_path / "site")
    assert done.returncode != 0
    assert named in done.stderr
