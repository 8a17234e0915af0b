"""The demo: index a small real library and run one query on it.

The library that ships inside the package (``demo_data/library.tar.xz``) holds a
dozen short CMU trials of different kinds — walk, run, jump, cartwheel, box,
dance — with their skeletons and a ``trials.tsv`` of their descriptions.
"""
from __future__ import annotations

import tarfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from smofinder.service import Index
from smofinder.pipeline.options import BuildReport
from smofinder.formats.library import find_motion_files
from smofinder.query.select import Match

DEMO_CLIP = ("49/49_06.amc", 120, 360)  # two seconds of a cartwheel


@dataclass
class DemoResult:
    library: Path
    report: BuildReport
    clip: Path
    start: int
    end: int
    matches: list[Match]


def unpack_demo_library(dest: str | Path) -> Path:
    """Unpack the packaged library into ``dest`` (once); returns its folder."""
    dest = Path(dest)
    folder = dest / "library"
    if not (folder / "trials.tsv").exists():
        dest.mkdir(parents=True, exist_ok=True)
        archive = resources.files("smofinder") / "demo_data" / "library.tar.xz"
        with resources.as_file(archive) as path, tarfile.open(path) as tar:
            tar.extractall(dest, filter="data")
    return folder


def run_demo(data_dir: str | Path | None, shards: str | Path, jobs: int = 2, k: int = 5) -> DemoResult:
    """Index ``data_dir`` (default: the packaged library) into ``shards`` and
    query it with a two-second clip."""
    shards = Path(shards)
    if data_dir is None:
        library = unpack_demo_library(shards.parent / f"{shards.name}-library")
        clip, start, end = library / DEMO_CLIP[0], DEMO_CLIP[1], DEMO_CLIP[2]
    else:
        library = Path(data_dir)
        files = find_motion_files(library)
        if not files:
            raise FileNotFoundError(f"no .amc or .bvh files below {library}")
        clip, start, end = files[0], 1, None
    index = Index.build(library, shards, jobs=jobs)
    report = index.report
    if end is None:
        motions = index.motions()
        if not motions:
            raise FileNotFoundError(f"no motion below {library} could be indexed")
        clip, start = Path(motions[0]["path"]), motions[0]["first_frame"]
        end = start + min(motions[0]["n_frames"], 240) - 1
    matches = index.query(clip, start, end, k=k)
    return DemoResult(library, report, clip, start, end, matches)
