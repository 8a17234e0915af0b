"""Descriptions of trials, from tables like the CMU database's ``trials.tsv``.

A trials table is tab-separated text with a header line naming at least the
columns ``trial`` (the motion's name, e.g. ``49_06``) and ``description``
(e.g. ``cartwheel``).  :func:`find_trials` looks for files called
``trials.tsv`` in the folders of a library's motions and a few folders above.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Iterable

from smofinder.core.errors import FormatError

TRIALS_FILE = "trials.tsv"


def read_trials(path: str | Path) -> dict[str, str]:
    """``{trial: description}`` of one trials table."""
    lines = Path(path).read_text(encoding="utf-8", errors="replace").splitlines()
    header = lines[0].split("\t") if lines else []
    if "trial" not in header or "description" not in header:
        raise FormatError(path, 1, "a trials table needs the columns 'trial' and 'description'")
    t, d = header.index("trial"), header.index("description")
    table = {}
    for line in lines[1:]:
        cells = line.split("\t")
        if len(cells) > max(t, d) and cells[t].strip():
            table[cells[t].strip()] = cells[d].strip()
    return table


def find_trials(motion_paths: Iterable[str | Path], levels: int = 3) -> dict[str, str]:
    """Descriptions from every ``trials.tsv`` in the folders of ``motion_paths``
    and up to ``levels`` folders above them; a table nearer the motions wins.
    Tables that cannot be read are skipped with a warning."""
    folders: dict[Path, int] = {}
    for path in motion_paths:
        for depth, folder in enumerate(list(Path(path).parents)[: levels + 1]):
            folders[folder] = min(depth, folders.get(folder, depth))
    table: dict[str, str] = {}
    for folder in sorted(folders, key=folders.get, reverse=True):
        candidate = folder / TRIALS_FILE
        if candidate.is_file():
            try:
                table.update(read_trials(candidate))
            except (OSError, FormatError) as e:
                warnings.warn(f"skipping trials table {candidate}: {e}")
    return table
