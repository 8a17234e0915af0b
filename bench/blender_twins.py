"""Blender's own FBX and GLB files against their BVH source (issue 29): are the readers exact?

``python -m bench.blender_twins --blender PYTHON``, where ``PYTHON`` is a Python with
Blender as a module (``pip install bpy``: large, so not a dependency and not in
``make bench``).  For each BVH source of the ``bl_*`` conversions of ``rigs/``, Blender
imports it (the options of ``rigs/tools/bl_conv.py``), writes its pose bones' world heads
in every frame, and exports it again with every baked key kept
(``bake_anim_simplify_factor=0``; glTF ``export_optimize_animation_size=False``).
SMoFinder then reads the BVH, Blender's new FBX and GLB, and the shipped ``bl_*`` files,
and reports, relative to the figure's height, how far the joints of each file lie from
the BVH's (the best scale, rotation and shift of the first frame applied to every frame,
as ``tests/integration/test_any_rig.py`` does) and how far Blender's own pose lies from
SMoFinder's reading of the BVH: a residual both conversions share is Blender's.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

import smofinder

from .common import DATA, append_results, scratch, table

#: What runs inside Blender's Python: import the BVH, dump its pose, export with every key.
BLENDER_SCRIPT = r'''
import json, os, sys, bpy
src, outdir, stem = sys.argv[1:4]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=src, axis_forward="-Z", axis_up="Y", rotate_mode="NATIVE", use_fps_scale=False,
                        update_scene_fps=True, update_scene_duration=True, global_scale=1.0)
sc = bpy.context.scene
arm = [o for o in sc.objects if o.type == "ARMATURE"][0]
first, last = (int(round(x)) for x in arm.animation_data.action.frame_range)
sc.frame_start, sc.frame_end = first, last
pose = {}
for f in range(last - first + 1):
    sc.frame_set(first + f)
    pose[f] = {b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones}
json.dump(pose, open(os.path.join(outdir, stem + ".pose.json"), "w"))
bpy.ops.export_scene.gltf(filepath=os.path.join(outdir, stem + ".glb"), export_format="GLB", export_animations=True,
                          export_yup=True, export_optimize_animation_size=False, export_force_sampling=True)
bpy.ops.export_scene.fbx(filepath=os.path.join(outdir, stem + ".fbx"), bake_anim=True, add_leaf_bones=False,
                         bake_anim_simplify_factor=0.0)
'''


def _fit(a: np.ndarray, b: np.ndarray):
    """Scale, rotation and shift that best take points ``a`` onto ``b`` (Kabsch)."""
    ca, cb = a.mean(0), b.mean(0)
    s = np.sqrt(((b - cb) ** 2).sum() / ((a - ca) ** 2).sum())
    u, _, vt = np.linalg.svd((b - cb).T @ (a - ca))
    r = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
    return s, r, cb - s * ca @ r.T


def _joints(path: Path, keep: bool = False) -> tuple[list[str], np.ndarray]:
    sk, m = smofinder.read_bvh(path, joint_positions="keep") if keep else smofinder.read_bvh(path)
    return list(sk.joint_names), smofinder.positions(sk, m)


class TwinFit(NamedTuple):
    """How a twin lies on its source (:func:`twin_fit`)."""

    error: float  #: the largest distance of a joint from its place, over every frame, relative to the height
    scale: float  #: of the first frame's best similarity: the twin's units over the source's
    frames: int  #: the source's frames compared (all, or the first ``frames`` asked for)
    twin_frames: int


def twin_fit(source: Path, twin: Path, frames: int | None = None) -> TwinFit:
    """How far the joints of ``twin`` lie from the same joints of the BVH ``source`` (of its
    first ``frames`` frames, if given), the first frame's best similarity applied to every frame."""
    n0, p0 = _joints(source, keep=True)
    n1, p1 = _joints(twin)
    common = [n for n in n0 if n in n1 and not n.endswith(":end")]
    a, b = p0[:frames, [n0.index(n) for n in common]], p1[:, [n1.index(n) for n in common]]
    n = min(len(a), len(b))
    s, r, t = _fit(a[0], b[0])
    error = float(np.abs(s * a[:n] @ r.T + t - b[:n]).max() / np.ptp(b[0], axis=0).max())
    return TwinFit(error, float(s), len(a), len(b))


def pose_error(source: Path, pose_file: Path) -> float:
    """How far Blender's own pose of the imported BVH lies from SMoFinder's reading of it
    (Blender: Z up, −Y forward, the import's axes), relative to the height."""
    names, p = _joints(source, keep=True)
    height = np.ptp(p[0], axis=0).max()
    worst = 0.0
    for frame, bones in json.loads(pose_file.read_text()).items():
        for name, (x, y, z) in bones.items():
            if name in names:
                worst = max(worst, float(np.abs(np.array([x, z, -y]) - p[int(frame), names.index(name)]).max()))
    return worst / height


def run(blender: str) -> None:
    files = DATA / "rigs" / "files"
    out = scratch("bench-blender-")
    script = out / "convert.py"
    script.write_text(BLENDER_SCRIPT)
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for glb in sorted(files.glob("bl_*.glb")):
            stem = glb.stem
            source = files / f"{stem[3:]}.bvh"
            subprocess.run([blender, str(script), str(source), str(out), stem], check=True, capture_output=True)
            shipped = sorted(p for p in files.glob(f"{stem}*.fbx") if re.fullmatch(rf"{stem}(_leafbones|_zup)?", p.stem))
            rows.append([source.name, pose_error(source, out / f"{stem}.pose.json"),
                         twin_fit(source, out / f"{stem}.glb").error, twin_fit(source, out / f"{stem}.fbx").error,
                         twin_fit(source, glb).error, max(twin_fit(source, p).error for p in shipped)])
    worst = [max(r[i] for r in rows) for i in range(1, 6)]
    rows.append(["all (largest)", *worst])
    body = ("`python -m bench.blender_twins --blender PYTHON` (Blender "
            + subprocess.run([blender, "-c", "import bpy; print(bpy.app.version_string)"], capture_output=True,
                             text=True).stdout.strip()
            + " as a module): each figure the largest distance of a joint from its place in the BVH source, over "
              "every frame, relative to the figure's height. Blender's pose: the imported BVH's pose bones in "
              "Blender in every frame, against SMoFinder's reading of the BVH. Every key: Blender's exports with "
              "every baked key kept. Shipped: the `bl_*` files of `rigs/` (FBX written with Blender's default key "
              "simplification).\n\n"
            + table(["source", "Blender's pose", "GLB, every key", "FBX, every key", "shipped GLB", "shipped FBX"],
                    [[r[0], *(f"{v:.1e}" for v in r[1:])] for r in rows]))
    append_results("Blender's FBX and GLB against their BVH source (bench/blender_twins.py)", body, False)


if __name__ == "__main__":
    if "--blender" not in sys.argv[1:-1]:
        sys.exit("usage: python -m bench.blender_twins --blender PYTHON  (a Python that has 'import bpy')")
    run(sys.argv[sys.argv.index("--blender") + 1])
