"""docs/layout.md names every module of the package, and every module it names exists."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "docs" / "layout.md"


def _tree() -> str:
    return LAYOUT.read_text().split("```")[1]


def _named() -> set[str]:
    """Package paths the tree names (relative to smofinder/): a lone ``dir/`` at depth 1 opens a folder."""
    named, folder, inside = set(), "", False
    for line in _tree().splitlines():
        depth = (len(line) - len(line.lstrip())) // 2
        if depth == 0:
            folder, inside = "", line.startswith("smofinder/")
            continue
        if not inside:
            continue
        names = re.split(r",\s*", line.strip().split("  ")[0])
        if depth == 1:
            folder = names[0] if len(names) == 1 and names[0].endswith("/") else ""
        prefix = folder if depth == 2 else ""
        named |= {prefix + n for n in names if n.endswith((".py", "/"))}
    return named


def test_every_module_is_in_the_layout_and_every_named_one_exists():
    package = ROOT / "smofinder"
    modules = {str(p.relative_to(package)) for p in package.rglob("*.py")
               if p.name != "__init__.py" and p.parent.name != "web"} | {"__init__.py"}
    named = _named()
    missing = sorted(m for m in modules if m not in named)
    assert not missing, f"docs/layout.md does not name {', '.join(missing)}"
    gone = sorted(n for n in named if not (package / n).exists())
    assert not gone, f"docs/layout.md names {', '.join(gone)}, which smofinder/ does not have"
