"""The user documentation: links that resolve, a short front page, no dead references.

README.md and docs/*.md link to each other and into the tree with relative
links, optionally with a ``#fragment``; a fragment names a heading by GitHub's
anchor rule (lower case, punctuation dropped, spaces to hyphens, ``-1``, ``-2``
for repeats). Every such link must reach an existing file and, where given, an
existing heading. The front page stays at most 200 lines. No file of the
repository may point at the notes that were never part of it.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

README_MAX_LINES = 200
"""The front page's budget [lines]."""

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# Spelled in pieces so that this file does not match its own check.
DEAD_REFERENCES = tuple(
    "".join(parts)
    for parts in (
        ("anchors", ".md"),
        ("rtde-", "reference"),
        ("peer-", "benchmark"),
        ("house-", "style"),
        ("../", "shared"),
        ("/work/", "shared"),
    )
)

# Directories that are not the repository's content: environments, caches,
# run outputs, build artefacts. Hidden directories are tools' own (.git, .venv,
# caches), except the CI script's.
SKIP_DIRS = frozenset({"runs", "bench-results", "build", "dist", "__pycache__"})
KEPT_HIDDEN_DIRS = frozenset({".ci", ".github"})

_LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^\s*(```|~~~)")
_HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$")
_INLINE_CODE = re.compile(r"`([^`]*)`")


def _prose_lines(path: Path) -> Iterator[tuple[int, str]]:
    """Numbered lines of a Markdown file outside fenced code blocks."""
    fenced = False
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield number, line


def github_anchor(heading: str) -> str:
    """The fragment GitHub gives a heading (before de-duplication).

    Args:
        heading: The heading's text, without the leading ``#`` marks.

    Returns:
        Lower case, inline-code backticks and link syntax removed, every
        character other than a word character, a space or a hyphen dropped,
        spaces turned into hyphens.
    """
    text = _INLINE_CODE.sub(r"\1", heading)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading fragment of a Markdown file, repeats numbered as GitHub does."""
    seen: dict[str, int] = {}
    result: set[str] = set()
    for _, line in _prose_lines(path):
        match = _HEADING.match(line)
        if match is None:
            continue
        slug = github_anchor(match.group(1))
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        result.add(slug if count == 0 else f"{slug}-{count}")
    return result


def relative_links(path: Path) -> Iterator[tuple[int, str]]:
    """``(line, target)`` of every relative link in a Markdown file's prose."""
    for number, line in _prose_lines(path):
        for target in _LINK.findall(line):
            if not re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, mailto: …
                yield number, target


def test_github_anchor_follows_githubs_rule() -> None:
    assert github_anchor("The main job and `summary.json`") == (
        "the-main-job-and-summaryjson"
    )
    assert github_anchor("Zenoh's low-latency transport is off") == (
        "zenohs-low-latency-transport-is-off"
    )
    assert github_anchor("Reproducing the paper (Table 2)") == (
        "reproducing-the-paper-table-2"
    )
    assert github_anchor("obstacle_feed and scenarios") == "obstacle_feed-and-scenarios"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(doc: Path) -> None:
    broken = []
    for number, target in relative_links(doc):
        file_part, _, fragment = target.partition("#")
        linked = (doc.parent / file_part).resolve() if file_part else doc
        if not linked.exists():
            broken.append(f"{doc.name}:{number}: {target}: no such file")
        elif fragment and linked.suffix == ".md" and fragment not in anchors(linked):
            broken.append(f"{doc.name}:{number}: {target}: no such heading")
    assert not broken, "\n".join(broken)


def test_docs_exist_and_link_checker_sees_links() -> None:
    # The index links every page; an empty result would mean the checker is blind.
    index = ROOT / "docs" / "README.md"
    targets = {target for _, target in relative_links(index)}
    assert {"protocol.md", "strategies.md", "real-robot.md"} <= targets


def test_front_page_fits_its_budget() -> None:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines"


def _repository_files() -> Iterator[Path]:
    for path in ROOT.rglob("*"):
        folders = path.relative_to(ROOT).parts[:-1]
        if any(
            part in SKIP_DIRS
            or part.endswith(".egg-info")
            or (part.startswith(".") and part not in KEPT_HIDDEN_DIRS)
            for part in folders
        ):
            continue
        if path.is_file():
            yield path


def test_no_file_points_at_notes_outside_the_repository() -> None:
    hits = []
    for path in _repository_files():
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue  # binary files (plots, logs as npz) carry no references
        for number, line in enumerate(text.splitlines(), 1):
            for dead in DEAD_REFERENCES:
                if dead in line:
                    hits.append(f"{path.relative_to(ROOT)}:{number}: {dead}")
    assert not hits, "\n".join(hits)
