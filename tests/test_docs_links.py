"""Every relative link in the docs points to a file or folder that exists (fast; no imports of the package).

Covers README.md and every Markdown file under docs/ (the reference docs and the lab book) and
benchmarks/results/ (the results index and the folders' READMEs). External links (a scheme such as
https:) and links within the same page (#anchor) are not checked; an anchor after a path is dropped.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# [text](target) and ![alt](target); the text may span lines. Targets with spaces are not used here.
LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
CODE = re.compile(r"```.*?```|`[^`\n]*`", re.S)


def markdown_files() -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")),
             *sorted((ROOT / "benchmarks" / "results").rglob("*.md"))]
    return [f for f in files if f.is_file()]


def relative_links(text: str) -> list[str]:
    """The relative link targets of a Markdown text, outside code spans and fenced blocks."""
    out = []
    for target in LINK.findall(CODE.sub(lambda m: " " * len(m.group(0)), text)):
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith("#"):
            continue
        out.append(target.split("#", 1)[0])
    return out


def test_the_link_pattern_finds_what_it_should() -> None:
    text = ("see [a](docs/a.md#x), ![img](img/b.png), [c\nd](../c.md), `[e](not/a/link.md)`, "
            "[f](https://example.org/f.md), [g](#here)")
    assert relative_links(text) == ["docs/a.md", "img/b.png", "../c.md"]


def test_a_broken_link_is_reported(tmp_path: Path) -> None:
    (tmp_path / "there.md").write_text("x")
    page = tmp_path / "page.md"
    page.write_text("[ok](there.md) [broken](missing.md)")
    assert broken_links(page) == ["missing.md"]


def broken_links(page: Path) -> list[str]:
    return [t for t in relative_links(page.read_text(encoding="utf-8")) if not (page.parent / t).exists()]


@pytest.mark.parametrize("page", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page: Path) -> None:
    assert broken_links(page) == [], f"{page.relative_to(ROOT)} links to files that do not exist"
