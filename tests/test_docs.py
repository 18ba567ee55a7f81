"""The docs stay true to the repository: every path they cite exists, the README stays short."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Top-level folders of the repository a cited path can start with.
TOPS = ("simify_scene", "simify_gym", "simify", "optim", "real2sim", "robot", "examples",
        "benchmarks", "tests", "docs", ".ci")  # fmt: skip
#: Folders that commands write, cited as outputs: not in a fresh clone.
OUTPUTS = ("results/", "benchmarks/results/", "examples/results/", "execution/")


def cited_paths(doc: Path) -> list[str]:
    """Repository paths the doc cites: in backticks (`simify_scene/files.py`) or as links."""
    text = doc.read_text(encoding="utf-8")
    quoted = re.findall(r"`([A-Za-z0-9_./-]+)`", text)
    paths = [t for t in quoted if "/" in t and t.split("/")[0] in TOPS]
    for target in re.findall(r"\]\(([^)#\s]+)", text):
        if "://" not in target:
            paths.append(str((doc.parent / target).resolve().relative_to(ROOT)))
    return paths


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_cited_path_exists(doc):
    paths = cited_paths(doc)
    assert paths, f"{doc.name} cites no repository path: the check found nothing to check"
    missing = [p for p in paths if not p.startswith(OUTPUTS) and not (ROOT / p).exists()]
    assert not missing, f"{doc.name} cites paths that do not exist: {sorted(set(missing))}"


def test_the_readme_is_for_users():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= 350, f"README.md has {lines} lines; measurements belong in docs/results.md"


def anchors(doc: Path) -> set[str]:
    """GitHub's anchors of a Markdown file's headings."""
    headings = re.findall(r"^#+ (.+)$", doc.read_text(encoding="utf-8"), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_link_into_a_doc_finds_its_heading(doc):
    text = doc.read_text(encoding="utf-8")
    broken = []
    for target, anchor in re.findall(r"\]\(([^)#\s]*\.md)#([^)\s]+)\)", text):
        linked = (doc.parent / target).resolve()
        if anchor not in anchors(linked):
            broken.append(f"{target}#{anchor}")
    assert not broken, f"{doc.name} links to headings that do not exist: {broken}"
