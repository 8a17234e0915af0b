"""Retrieval across rigs (issue 29, item 5): is the same kind of motion found on other skeletons?

The library: every file of ``rigs/files`` (BVH, glTF/GLB, FBX; every take that moves) and the
CMU trials labelled walk, run, jump, kick, dance or cartwheel.  The queries: every labelled
take of ``rigs/`` (``labels.tsv``; the takes of a file with several are labelled in its note,
``Man_Walk=walk``), a 3 s clip a third of the way in (the whole take when shorter), k = 40,
one passage per motion, the clip's own motion left out.  Only results of OTHER rig families
count (a file and its Blender conversions are one family; the CMU trials are one): P@5 is the
share of the first five such results with the query's label, per class and overall, beside
its ceiling (what P@5 could be, given how many other-family motions have the label), and
beside it the same P@5 of the exact reference (:mod:`smofinder.query.reference`, every motion
sampled at 30 Hz in time): what the feature gives when the search loses nothing.
"""
from __future__ import annotations

import csv
import re
import warnings
from collections import defaultdict

import numpy as np

import smofinder
from smofinder.formats.library import relative_name, resolved, take_path
from smofinder.feature.kinds import default_warp_penalty
from smofinder.motions.load import read_indexed, takes
from smofinder.query.reference import FrameLibrary, reference_search
from smofinder.query.scoring import clip_samples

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
        motions = index.motions()
        indexed = {m["path"] for m in motions}
        exact = _Exact(index, motions)
        per_class, ceilings, by_reference = defaultdict(list), defaultdict(list), defaultdict(list)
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
            other = [i for i, mo in enumerate(motions) if info.get(mo["path"], {}).get("family") not in (None, q["family"])]
            best = exact.best_motions(q["key"], start - m.first_frame, length, other, 5)
            per_class[q["label"]].append(hits / 5)
            ceilings[q["label"]].append(min(5, pool) / 5)
            by_reference[q["label"]].append(sum(info[motions[i]["path"]]["label"] == q["label"] for i in best) / 5)
    rows = [[c, len(per_class[c]), float(np.mean(per_class[c])), float(np.mean(by_reference[c])),
             float(np.mean(ceilings[c]))] for c in CLASSES if per_class[c]]
    every = [v for c in per_class for v in per_class[c]]
    rows.append(["all", len(every), float(np.mean(every)),
                 *(float(np.mean([v for c in d for v in d[c]])) for d in (by_reference, ceilings))])
    body = (f"Library: rigs/ ({len(rig_rows)} takes) + {len(cmu_rows)} labelled CMU trials; indexed "
            f"{report.motions} motions, {len(report.failures)} refused (the non-humanoids). Queries: the labelled "
            "takes of rigs/, a 3 s clip a third of the way in, k = 40, `per_motion=1`, own motion out; results of "
            "other rig families only. The exact reference: the same P@5 from `smofinder.query.reference` (the "
            "same feature and warping penalty, every motion sampled at 30 Hz), what the feature gives with no "
            "search lost.\n\n"
            + table(["class", "queries", "P@5 (other rigs)", "exact reference", "ceiling"], rows))
    append_results("Cross-rig retrieval (bench/cross_rig.py)", body, quick)


class _Exact:
    """The exact reference over every motion of ``index`` (``motions``: its rows), each
    motion's features sampled at 30 Hz in time (SPEC §7's every 4th frame at 120 Hz), so
    that takes of other frame rates compare as the query path compares them."""

    RATE = 30.0

    def __init__(self, index, motions: list[dict]):
        self.weights, self.penalty = index.spec.weights, default_warp_penalty(index.feature)
        self.row = {mo["path"]: i for i, mo in enumerate(motions)}
        self.features, self.fps = [], [mo["fps"] for mo in motions]
        for mo in motions:
            sk, m = read_indexed(mo)
            self.features.append(index.motion_features(sk, m, m.first_frame, m.first_frame + m.n_frames - 1))
        self.library = FrameLibrary.from_features([mo["name"] for mo in motions],
                                                  [self._sampled(f, r) for f, r in zip(self.features, self.fps)],
                                                  self.weights, step=1)

    def _sampled(self, f: np.ndarray, fps: float) -> np.ndarray:
        return clip_samples(f, fps / self.RATE)  # as the query path samples a clip

    def best_motions(self, key: str, start: int, length: int, allowed: list[int], n: int) -> list[int]:
        """The ``n`` motions of ``allowed`` whose best passage for frames ``start … start + length − 1``
        (0-based) of motion ``key`` costs least, best first."""
        i = self.row[key]
        clip = self._sampled(self.features[i][start:start + length], self.fps[i])
        leave = set(range(len(self.fps))) - set(allowed)
        k = 20 * n
        while True:  # enough passages to hold n motions (a long take holds many passages)
            found = reference_search(self.library, clip, self.weights, k=k, exclude=leave, warp_penalty=self.penalty)
            best = list(dict.fromkeys(r.motion for r in found))  # each motion at its best passage
            if len(best) >= n or len(found) < k:
                return best[:n]
            k *= 2
