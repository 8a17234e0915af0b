"""The README's sample query output, from a fresh run of the real command.

    .venv/bin/python docs/readme_sample.py --shards shards/          # print it
    .venv/bin/python docs/readme_sample.py --shards shards/ --write  # and put it in README.md

(``shards/`` an index of ``data/cmu``: ``make index DATA=data/cmu``.)  It runs
``smofinder-query --shards SHARDS data/cmu/16/16_15.amc --frames 100:340``
(the README's command) and keeps the header and the first two rows, then
``...``.  ``tests/integration/test_readme_sample.py`` fails when README.md's
block is not what this prints.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
COMMAND = ["data/cmu/16/16_15.amc", "--frames", "100:340"]
ROWS = 2
# The block after the README's first query commands: a fenced block starting with the header line.
BLOCK = re.compile(r"(?ms)^```\n(rank  motion.*?)^```\n")


def sample(shards: str | Path, data: str | Path | None = None) -> str:
    """The header, the first :data:`ROWS` rows and ``   ...`` of the real command's output."""
    from click.testing import CliRunner

    from smofinder.cli import query_main

    args = ["--shards", str(shards), *COMMAND]
    if data is not None:
        args[2] = str(Path(data) / "16" / "16_15.amc")
    result = CliRunner().invoke(query_main, args, catch_exceptions=False)
    if result.exit_code != 0:
        raise RuntimeError(f"smofinder-query failed: {result.output.strip()}")
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    return "\n".join(lines[:1 + ROWS] + ["   ..."]) + "\n"


def in_readme() -> str:
    match = BLOCK.search(README.read_text(encoding="utf-8"))
    if not match:
        raise RuntimeError("README.md has no sample output block (a fenced block starting 'rank  motion')")
    return match.group(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--shards", default="shards")
    parser.add_argument("--write", action="store_true", help="put it in README.md")
    args = parser.parse_args()
    text = sample(args.shards)
    sys.stdout.write(text)
    if args.write:
        readme = README.read_text(encoding="utf-8")
        README.write_text(BLOCK.sub(lambda m: "```\n" + text + "```\n", readme, count=1), encoding="utf-8")


if __name__ == "__main__":
    main()
