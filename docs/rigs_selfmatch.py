"""docs/rigs.md's self-match table of a mixed library, from a fresh run.

    PYTHONPATH=. .venv/bin/python docs/rigs_selfmatch.py           # print the table
    PYTHONPATH=. .venv/bin/python docs/rigs_selfmatch.py --write   # and put it in docs/rigs.md
    PYTHONPATH=. .venv/bin/python docs/rigs_selfmatch.py --real    # with two real rigs' files too

One library in a temporary folder: one AMC take (``cmu/05/05_02.amc`` with
``05.asf``), one BVH take (``bvh/cmu/05/05_01.bvh``), one GLB (``bvh/cmu/02/02_01.bvh``
written by ``tests/oracles/gltf_writer.py``) and every built rig of
``tests/rigs.py`` (each driven by the first 140 rows of another CMU running
take, ``bvh/cmu/09/…``, so that the rigs move alike and a clip must tell its
own file from the others), indexed in one ``build_index`` with the default
feature and δ.  Each file's clip ``CLIP`` (its frames 21–110) is queried
against it with ``Index.query`` (the query path of the command line: first
stage and second stage), k = 10: where the clip's own file ranks, its
distance, how far its passage's start and end lie from the clip's, and the
best result from another file.  ``--real`` adds two real files of rigs
the shipped cgspeed mappings do not read: the iClone take
``bvh/other/iclone-cmu/002_01.bvh`` (CC_Base, 60 fps: CMU 02_01 retargeted,
the GLB's twin) and PyMO's ``AV_8Walk_Meredith_HVHA_Rep1.bvh`` (hips level
with the root).  Needs the shared data in ``data/``.
"""
from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "rigs.md"
CLIP = (21, 110)
K = 10
RIG_TAKES = ("09_01", "09_02", "09_03", "09_04", "09_06", "09_07", "09_08", "09_09", "09_10", "09_11", "09_12")
BLOCK = re.compile(r"(?s)(<!-- selfmatch -->\n).*?(<!-- /selfmatch -->)")


REAL = (("bvh/other/iclone-cmu/002_01.bvh", "iclone_002_01.bvh", "real iClone CC_Base take (`cc-base`)", "CMU 02_01"),
        ("bvh/other/pymo/AV_8Walk_Meredith_HVHA_Rep1.bvh", "pymo_walk.bvh", "real PyMO take (`auto`, level hips)",
         "its own capture"))


def build_library(data: Path, lib: Path, real: bool = False) -> list[tuple[str, str, str]]:
    """The files of the library: ``(file name, what it is, what drives it)``."""
    sys.path.insert(0, str(ROOT))
    from smofinder.formats.bvh import read_bvh_file
    from tests import rigs
    from tests.oracles.gltf_writer import write_gltf

    (lib / "amc").mkdir(parents=True)
    shutil.copy(data / "cmu/05/05.asf", lib / "amc")
    shutil.copy(data / "cmu/05/05_02.amc", lib / "amc")
    shutil.copy(data / "bvh/cmu/05/05_01.bvh", lib / "05_01.bvh")
    write_gltf(*read_bvh_file(data / "bvh/cmu/02/02_01.bvh"), lib / "02_01.glb")
    files = [("amc/05_02.amc", "AMC (CMU ASF)", "CMU 05_02"), ("05_01.bvh", "BVH (cgspeed-mb)", "CMU 05_01"),
             ("02_01.glb", "GLB (the cgspeed rig)", "CMU 02_01")]
    if len(rigs.RIGS) > len(RIG_TAKES):
        raise RuntimeError("more built rigs than driving takes: add takes to RIG_TAKES")
    for rig, take in zip(rigs.RIGS, RIG_TAKES):
        rigs.write(rig, lib, take=data / f"bvh/cmu/09/{take}.bvh", frames=140, name=f"rig_{rig}")
        files.append((f"rig_{rig}.bvh", f"built `{rig}` rig", f"CMU {take}"))
    for source, name, what, driven in REAL if real else ():
        shutil.copy(data / source, lib / name)
        files.append((name, what, driven))
    return files


def measure(data: Path, real: bool = False) -> str:
    """The markdown table (a fresh library, index and queries)."""
    import smofinder

    with tempfile.TemporaryDirectory(prefix="smofinder-selfmatch-") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lib = Path(tmp) / "lib"
        files = build_library(data, lib, real)
        index = smofinder.Index.build(lib, Path(tmp) / "shards", jobs=1)
        if index.report.failures:
            raise RuntimeError(f"files not indexed: {index.report.failures}")
        feature = index.stats().get("feature", "")
        rows = [f"| file | what | driven by | rank of itself | distance | start error | end error | "
                f"best other result (distance) |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for name, what, driven in files:
            path = (lib / name).resolve()
            matches = index.query(path, *CLIP, k=K)
            own = [m for m in matches if Path(m.path).resolve() == path]
            other = next((m for m in matches if Path(m.path).resolve() != path), None)
            if own:
                m = own[0]
                mine = (f"{m.rank} | {m.distance:.3g} | {m.start - CLIP[0]:+d} | {m.end - CLIP[1]:+d}")
            else:
                mine = f"not in the first {K} | – | – | –"
            best = f"{Path(other.path).name} ({other.distance:.4f})" if other else "–"
            rows.append(f"| `{name}` | {what} | {driven} | {mine} | {best} |")
    head = (f"Clip: frames {CLIP[0]}–{CLIP[1]} of each file, k = {K}, feature {feature or 'the default'}; "
            "errors in the file's frames (result − clip).\n\n")
    return head + "\n".join(rows) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=str(ROOT / "data"), help="the shared data (cmu/, bvh/)")
    parser.add_argument("--write", action="store_true", help="put the table in docs/rigs.md")
    parser.add_argument("--real", action="store_true", help="add two real files of other rigs (iClone, PyMO)")
    args = parser.parse_args()
    text = measure(Path(args.data), args.real)
    sys.stdout.write(text)
    if args.write:
        doc = DOC.read_text(encoding="utf-8")
        if not BLOCK.search(doc):
            raise SystemExit("docs/rigs.md has no <!-- selfmatch --> … <!-- /selfmatch --> block")
        DOC.write_text(BLOCK.sub(lambda m: m.group(1) + text + m.group(2), doc, count=1), encoding="utf-8")


if __name__ == "__main__":
    main()
