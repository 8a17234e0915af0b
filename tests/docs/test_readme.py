"""The README stays short, keeps its first commands, and no link of the docs is broken."""
from __future__ import annotations

import re
import urllib.parse
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MAX_LINES = 150

# [text](target) and ![alt](target), not inside inline code; the target up to a space or ')'.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _pages() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def _links(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8")
    text = re.sub(r"(?ms)^```.*?^```", "", text)  # no links in code blocks
    text = re.sub(r"`[^`\n]*`", "", text)  # nor in inline code
    return LINK.findall(text)


def test_readme_is_short():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= MAX_LINES, (
        f"README.md has {len(lines)} lines, at most {MAX_LINES}: move the details into a page of docs/")


def test_readme_starts_with_the_first_commands():
    text = README.read_text(encoding="utf-8")
    assert "make demo" in text and "make test" in text
    first_block = text.split("```", 2)[1]
    assert "make demo" in first_block and "make test" in first_block, "make demo / make test must stay at the top"


def test_readme_keeps_the_cmu_data_credit():
    text = " ".join(README.read_text(encoding="utf-8").split())
    assert "mocap.cs.cmu.edu" in text and "NSF EIA-0196217" in text


def _anchors(path: Path) -> set[str]:
    """The anchors GitHub gives the headings of a markdown file."""
    text = re.sub(r"(?ms)^```.*?^```", "", path.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    out = set()
    for heading in re.findall(r"(?m)^#{1,6} (.+?)\s*#*\s*$", text):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_to_existing_files(page: Path):
    broken = []
    for target in _links(page):
        parsed = urllib.parse.urlsplit(target)
        if parsed.scheme or parsed.netloc:
            continue  # a web address
        path = (page.parent / urllib.parse.unquote(parsed.path)).resolve() if parsed.path else page
        if not path.exists():
            broken.append(target)
        elif parsed.fragment and path.suffix == ".md" and parsed.fragment not in _anchors(path):
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)} links to missing files or headings: {broken}"


def test_readme_links_every_docs_page():
    linked = {(README.parent / urllib.parse.urlsplit(t).path).resolve() for t in _links(README)}
    missing = [p.name for p in sorted(DOCS.glob("*.md")) if p.resolve() not in linked]
    assert not missing, f"README.md does not link these docs pages: {missing}"


def test_every_docs_page_has_a_title():
    for page in sorted(DOCS.glob("*.md")):
        first = page.read_text(encoding="utf-8").splitlines()[0]
        assert re.match(r"# \S", first), f"{page.name} must start with a '# Title' line, not {first!r}"
