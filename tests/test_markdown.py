"""The Markdown of README.md and docs/: tables whole, fences closed, relative links alive.

``mkdocs build --strict`` passes a page whose table a blank line cuts in two (the rows
after it render as a paragraph of pipes), a fence never closed (the rest of the page
becomes code) and a link to a file that was moved. The checks read the pages as
markdown-it-py (CommonMark with tables, as Python-Markdown reads them) parses them.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

markdown_it = pytest.importorskip("markdown_it")

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / "README.md", ROOT / "CHANGELOG.md", *(ROOT / "docs").rglob("*.md")])


def _tokens(text: str):
    return markdown_it.MarkdownIt("commonmark").enable("table").parse(text)


def stray_table_rows(text: str) -> list[int]:
    """Return the lines of paragraphs that look like table rows (``| a | b |``)."""
    out = []
    tokens = _tokens(text)
    for i, tok in enumerate(tokens):
        if tok.type != "inline" or i == 0 or tokens[i - 1].type != "paragraph_open":
            continue
        lines = tok.content.splitlines()
        if lines and all(ln.strip().startswith("|") and ln.strip().endswith("|") for ln in lines):
            out.append(tok.map[0] + 1)
    return out


def open_fence(text: str) -> int | None:
    """Return the line of a code fence that never closes, or None."""
    for tok in _tokens(text):
        if tok.type == "fence":
            first, last = tok.map
            closing = text.splitlines()[last - 1].strip() if last > first + 1 else ""
            if not closing.startswith(tok.markup):
                return first + 1
    return None


def dead_links(page: Path) -> list[str]:
    """Return the relative links (and images) of ``page`` whose file does not exist."""
    out = []
    for tok in _tokens(page.read_text()):
        for child in tok.children or ():
            target = child.attrs.get("href") or child.attrs.get("src")
            if child.type not in ("link_open", "image") or not target:
                continue
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a URL, a mail address, an anchor of the page
            path = target.split("#", 1)[0]
            if path and not (page.parent / path).exists():
                out.append(target)
    return out


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_table_row_is_in_its_table(page):
    assert stray_table_rows(page.read_text()) == [], "a blank line cuts a table"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_code_fence_closes(page):
    assert open_fence(page.read_text()) is None


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_reaches_a_file(page):
    assert dead_links(page) == []


def test_the_checks_see_what_they_guard(tmp_path):
    """Each check on a page that has the fault, and on the same page without it."""
    table = "| a | b |\n|---|---|\n| 1 | 2 |\n"
    assert stray_table_rows(table + "| 3 | 4 |\n") == []
    assert stray_table_rows(table + "\n| 3 | 4 |\n") == [5]
    assert open_fence("text\n\n```python\nx = 1\n```\n") is None
    assert open_fence("text\n\n```python\nx = 1\n") == 3
    (tmp_path / "there.md").write_text("# there\n")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](there.md) [anchor](there.md#there) [web](https://x.org) [x](gone.md)\n"
        "`always[0,1](abs(g) < 1)` is code, not a link\n"
    )
    assert dead_links(page) == ["gone.md"]
