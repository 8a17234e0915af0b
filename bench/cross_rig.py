"""Retrieval across rigs (issue 29, item 5): is the same kind of motion found on other skeletons?

The library: every file of ``rigs/files`` (BVH, glTF/GLB, FBX; every take that moves) and the
CMU trials labelled walk, run, jump, kick, dance or cartwheel.  The queries: every labelled
take of ``rigs/`` (``labels.tsv``; the takes of a file with several are labelled in its note,
``Man_Walk=walk``), a 3 s clip a third of the way in (the whole take when shorter), k = 40,
one passage per motion, the clip's own motion left out.  Only results of OTHER rig families
count (a file and its Blender conversions are one family; the CMU trials are one): P@5 is the
share of the first five such results with the query's label, per class and overall, beside
its ceiling (what P@5 could be, given how many other-family motions have the label).
"""
from __future__ import annotations

import csv
import re
import warnings
from collections import defaultdict

import numpy as np

import smofinder
from smofinder.formats.library import relative_name, resolved, take_path
from smofinder.motions.load import takes

from .common import DATA, append_results, scratch, table

CLASSES = ("walk", "run", "jump", "kick", "dance", "cartwheel")


def _rig_takes() -> list[dict]:
    """One row per labelled take of rigs/: path, name, label, family."""
    rows = []
    with open(DATA / "rigs" / "labels.tsv", newline="") as f:
        for row in csv.DictReader(f, delimiter="\t"):
            path = DATA / "rigs" / row["file"]
            family = row["family"].split("/")[0]
            names = takes(path) if path.suffix.lower() in (".fbx", ".glb", ".gltf") else []
            labels = dict(re.findall(r"\|?([\w]+)=(\w+)", row["note"]))
            if len(names) > 1:
                for i, t in enumerate(names):
                    short = t.split("|")[-1]
                    label = labels.get(short) or (row["label"] if i == 0 else "")
                    rows.append(dict(path=take_path(path, t), label=label, family=family))
            else:
                rows.append(dict(path=str(path), label=row["label"], family=family))
    for r in rows:
        r["name"], r["key"] = relative_name(r["path"]), resolved(r["path"])
    return rows


def _cmu_trials() -> list[dict]:
    with open(DATA / "cmu" / "classes.tsv", newline="") as f:
        labelled = {r["trial"]: r["class"] for r in csv.DictReader(f, delimiter="\t") if r["class"] in CLASSES}
    rows = [dict(path=str(DATA / "cmu" / t.split("_")[0] / f"{t}.amc"), name=t, label=c, family="cmu")
            for t, c in sorted(labelled.items())]
    for r in rows:
        r["key"] = resolved(r["path"])
    return rows


def run(quick: bool = False) -> None:
    rig_rows, cmu_rows = _rig_takes(), _cmu_trials()
    if quick:
        cmu_rows = cmu_rows[::4]
    folder = scratch("cross-rig")
    lib = folder / "lib"
    lib.mkdir()
    (lib / "rigs").mkdir()
    for f in sorted((DATA / "rigs" / "files").iterdir()):
        (lib / "rigs" / f.name).symlink_to(f)
    for r in cmu_rows:  # the trials and their skeletons, linked into one folder
        sub = lib / "cmu" / r["name"].split("_")[0]
        sub.mkdir(parents=True, exist_ok=True)
        (sub / f"{r['name']}.amc").symlink_to(r["path"])
        asf = sub / f"{r['name'].split('_')[0]}.asf"
        if not asf.exists():
            asf.symlink_to(DATA / "cmu" / r["name"].split("_")[0] / asf.name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        index = smofinder.Index.build(lib, folder / "idx", jobs=2)
        report = index.report
        info = {r["key"]: r for r in rig_rows + cmu_rows}  # by path: a file and its GLB twin share a name
        indexed = {m["path"] for m in index.motions()}
        per_class, ceilings = defaultdict(list), defaultdict(list)
        for q in rig_rows:
            if not q["label"] or q["key"] not in indexed:
                continue
            sk, m = smofinder.read_bvh(q["path"])
            length = min(m.n_frames, int(round(3 * m.fps)))
            start = m.first_frame + (m.n_frames - length) // 3
            matches = index.query(q["path"], start, start + length - 1, k=40, per_motion=1, exclude_motion=True)
            others = [x for x in matches if info.get(x.path, {}).get("family") not in (None, q["family"])][:5]
            hits = sum(info[x.path]["label"] == q["label"] for x in others)
            pool = sum(1 for r in info.values() if r["family"] != q["family"] and r["label"] == q["label"]
                       and r["key"] in indexed)
            per_class[q["label"]].append(hits / 5)
            ceilings[q["label"]].append(min(5, pool) / 5)
    rows = [[c, len(per_class[c]), float(np.mean(per_class[c])), float(np.mean(ceilings[c]))]
            for c in CLASSES if per_class[c]]
    every = [v for c in per_class for v in per_class[c]]
    ceiling = [v for c in ceilings for v in ceilings[c]]
    rows.append(["all", len(every), float(np.mean(every)), float(np.mean(ceiling))])
    body = (f"Library: rigs/ ({len(rig_rows)} takes) + {len(cmu_rows)} labelled CMU trials; indexed "
            f"{report.motions} motions, {len(report.failures)} refused (the non-humanoids). Queries: the labelled "
            "takes of rigs/, a 3 s clip a third of the way in, k = 40, `per_motion=1`, own motion out; results of "
            "other rig families only.\n\n" + table(["class", "queries", "P@5 (other rigs)", "ceiling"], rows))
    append_results("Cross-rig retrieval (bench/cross_rig.py)", body, quick)
