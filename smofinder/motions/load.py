"""Reading a motion file ready for kinematics and features: the one place
that knows which file formats there are and picks one.

Every other module works on a skeleton and a motion (ASF/AMC:
:class:`~smofinder.formats.asf.Skeleton` and :class:`~smofinder.formats.amc.Motion`;
BVH: :class:`~smofinder.formats.bvh.BVHSkeleton` and
:class:`~smofinder.formats.bvh.BVHMotion`), all with ``path``, ``first_frame``
(the file's 1-based number of row 0), ``n_frames``, ``fps`` and ``slice``.
A new format is a reader in :mod:`smofinder.formats`, its forward kinematics in
:mod:`smofinder.kinematics`, and a branch in each function here.

A glTF file (``.gltf``, ``.glb``) or an FBX file is read into the BVH shapes
(:mod:`smofinder.formats.gltf`, :mod:`smofinder.formats.fbx`): the same
kinematics, mappings and up-axis rules; ``format`` stays ``"gltf"`` or
``"fbx"`` in the index, so that it is read again as such.  Each of their
takes that moves is a motion (:func:`takes`): the motion path ``FILE:TAKE``
of :mod:`smofinder.formats.library` where the file has several.

BVH reading settles three things the format leaves open (docs/bvh.md):

* **T-pose row**: ``tpose="auto"`` drops row 1 when it is a T-pose added by
  the cgspeed conversions (:func:`smofinder.kinematics.bvh.has_tpose_row`);
  ``"drop"`` always drops it, ``"keep"`` never does.  A dropped row only moves
  ``first_frame`` to 2: frame numbers stay the file's own rows, 1-based.
* **Skeleton mapping** (:mod:`smofinder.kinematics.mapping`): which joints
  carry the canonical CMU bones the features use.  A skeleton no mapping
  fits still reads (its positions work); only its features are refused.
* **Up axis**: ``up="auto"`` takes the axis from the ankles to the neck.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import asdict, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from smofinder.core.constants import DEFAULT_FPS, TPOSE_CHOICES
from smofinder.core.errors import FormatError
from smofinder.formats.amc import Motion, read_amc
from smofinder.formats.asf import Skeleton, read_asf
from smofinder.formats.bvh import BVHMotion, BVHOptions, BVHSkeleton, read_bvh_file, read_bvh_header
from smofinder.formats.library import MULTI_TAKE, SELF_CONTAINED, SkeletonFinder, file_of, motion_format, split_take
from smofinder.kinematics import asf as asf_kinematics, bvh as bvh_kinematics, mapping, pose, rigs

AnySkeleton = Skeleton | BVHSkeleton
AnyMotion = Motion | BVHMotion


def is_bvh(skeleton: AnySkeleton) -> bool:
    """Whether ``skeleton`` came from a BVH or glTF file (else from an ASF file)."""
    return isinstance(skeleton, BVHSkeleton)


def read_bvh(path: str | Path, *, fps: float | None = None, tpose: str = "auto", up: str = "auto",
             mapping_file: str | Path | None = None, joint_positions: str = "auto") -> tuple[BVHSkeleton, BVHMotion]:
    """Read a BVH file, its T-pose row, mapping and up axis settled.

    ``fps`` replaces the ``Frame Time`` header; ``tpose`` is ``auto``,
    ``keep`` or ``drop`` (row 1, see the module docstring); ``up`` is
    ``auto`` or an axis (``y``, ``z``, ``-z`` …); ``mapping_file`` a JSON or
    TOML mapping of canonical bones to joints, tried before the shipped
    mappings (see :mod:`smofinder.kinematics.mapping`); ``joint_positions``
    ``auto`` replaces the position channels of joints below the top that
    break the body by the joints' offsets, with a warning
    (:func:`~smofinder.kinematics.bvh.unusable_positions`), ``keep`` keeps them."""
    path = str(path)
    if tpose not in TPOSE_CHOICES:
        raise ValueError(f"tpose must be one of {', '.join(TPOSE_CHOICES)}, got {tpose!r}")
    up_axis = None if up == "auto" else pose.parse_up(up)
    chosen = rigs.load_mapping(mapping_file) if mapping_file is not None else None
    kind = motion_format(path)
    skeleton, motion = _read_self_contained(path, fps)
    if tpose == "drop" or (tpose == "auto" and kind == "bvh" and bvh_kinematics.has_tpose_row(skeleton, motion)):
        if motion.n_frames < 2:
            raise FormatError(path, None, "cannot drop the T-pose row: the file has a single frame")
        motion = replace(motion.slice(1, motion.n_frames), tpose_dropped=True)
    if joint_positions not in ("auto", "keep"):
        raise ValueError(f"joint_positions must be auto or keep, got {joint_positions!r}")
    if kind == "bvh" and joint_positions == "auto":  # glTF and FBX translations are the nodes' own, by their specs
        motion = _offsets_for_broken_positions(skeleton, motion)
    try:
        skeleton.mapping = mapping.choose(skeleton, chosen, motion)
        mapping.warn_substitutes(skeleton)
    except mapping.MappingError as e:
        skeleton.mapping_problem, skeleton.mapping_detail = str(e), e.detail
    if up_axis is not None:
        skeleton.up = up_axis
    elif skeleton.mapping is not None:
        skeleton.up = pose.detect_up(skeleton, motion)
    return skeleton, motion


def _read_self_contained(path: str, fps: float | None = None) -> tuple[BVHSkeleton, BVHMotion]:
    """A BVH, glTF or FBX motion (a take path for a take of a file that has several) as it is written."""
    kind = motion_format(path)
    file, take = split_take(path)
    if kind == "bvh":
        return read_bvh_file(file, fps)
    if kind == "gltf":
        from smofinder.formats.gltf import read_gltf_file
        skeleton, motion = read_gltf_file(file, fps, take)
    else:
        from smofinder.formats.fbx import read_fbx_file
        skeleton, motion = read_fbx_file(file, fps, take)
    skeleton.path = path
    return skeleton, replace(motion, path=path)


def takes(path: str | Path, moving: bool = True) -> list[str]:
    """The takes of a motion file (glTF animations, FBX stacks) that move (``moving``; else all),
    in file order; ``[]`` for a format of one take a file (AMC, BVH)."""
    return [name for name, moves in take_list(path) if moves or not moving]


def take_list(path: str | Path) -> list[tuple[str, bool]]:
    """``(name, moves)`` of every take of a motion file, in file order (``[]``: AMC, BVH)."""
    kind = motion_format(path)
    if kind == "gltf":
        from smofinder.formats.gltf import gltf_takes
        return gltf_takes(path)
    if kind == "fbx":
        from smofinder.formats.fbx import fbx_takes
        return fbx_takes(path)
    return []


def _offsets_for_broken_positions(skeleton: BVHSkeleton, motion: BVHMotion) -> BVHMotion:
    """``motion`` with the position channels that break the body (``unusable_positions``)
    replaced by their joints' offsets, said once per file."""
    broken: dict[int, str] = {}
    for _ in range(len(skeleton.joints)):  # a joint's channels are judged with its parents' put right
        found = {k: why for k, why in bvh_kinematics.unusable_positions(skeleton, motion).items() if k not in broken}
        if not found:
            break
        broken.update(found)
        values = motion.values.copy()
        for k in found:
            joint = skeleton.joints[k]
            for c, channel in enumerate(joint.channels):
                if channel.endswith("position"):
                    values[:, joint.column + c] = joint.offset["XYZ".index(channel[0])]
        motion = replace(motion, values=values)
    if not broken:
        return motion
    said = ", ".join(f"{skeleton.joints[k].name} ({why})" for k, why in broken.items())
    warnings.warn(f"{motion.path}: the position channels of {said} would break the bones: "
                  "their OFFSETs are used instead", stacklevel=3)
    return motion


@lru_cache(maxsize=64)
def _skeleton(path: str, mtime: float) -> AnySkeleton:
    kind = motion_format(path)
    return (read_bvh_header(path)[0] if kind == "bvh" else _read_self_contained(path)[0] if kind in MULTI_TAKE
            else read_asf(path))


def load_skeleton(path: str | Path) -> AnySkeleton:
    """``read_asf`` (for a BVH file: its hierarchy; a glTF or FBX take: its nodes) with a
    per-process cache keyed by path and modification time."""
    path = str(path)
    return _skeleton(path, os.path.getmtime(file_of(path)))


def read_motion(path: str | Path, skeleton: str | Path | None, fps: float = DEFAULT_FPS,
                bvh: BVHOptions | None = None, data: bytes | None = None) -> tuple[AnySkeleton, AnyMotion]:
    """Skeleton and motion of an AMC file (``skeleton``: its ASF file; read at
    ``fps``; ``data``: its bytes, if read already) or of a BVH file (read with
    ``bvh``, default :class:`BVHOptions`; a glTF file as a BVH file)."""
    if motion_format(path) in SELF_CONTAINED:
        return read_bvh(path, **asdict(bvh or BVHOptions()))
    if skeleton is None:
        raise FormatError(path, None, "missing skeleton")
    sk = load_skeleton(skeleton)
    return sk, read_amc(path, sk, fps=fps, data=data)


def motion_fps(path: str | Path, fps: float, bvh: BVHOptions | None = None) -> float:
    """The frame rate a motion file is indexed at: ``fps`` for AMC; for BVH
    the ``fps`` of ``bvh`` if set, else its ``Frame Time`` header's (NaN if
    the header cannot be read: reading the file then says why).  Never
    raises for a bad file: a run plans with it, and one bad file must not
    stop the run."""
    kind = motion_format(path)
    if kind not in SELF_CONTAINED:
        return float(fps)
    if bvh is not None and bvh.fps is not None:
        return float(bvh.fps)
    try:
        if kind == "fbx":
            from smofinder.formats.fbx import fbx_rate
            return fbx_rate(file_of(path))  # every take of the file has the file's rate
        return read_bvh_header(path)[1] if kind == "bvh" else _read_self_contained(str(path))[1].fps
    except Exception:  # FormatError, OSError, or a reader bug: the file's own error, when it is processed
        return float("nan")


def indexed_bvh_options(row: dict) -> BVHOptions:
    """The options that read a BVH motion as it was indexed, from its motion-table row."""
    return BVHOptions(fps=float(row["fps"]), tpose="drop" if int(row["first_frame"]) == 2 else "keep", up=row["up"],
                      mapping_file=None if row["mapping"] in mapping.SHIPPED or row["mapping"] == mapping.AUTO
                      else row["mapping"])


def read_clip(path: str | Path, row: dict | None, asf: str | Path | None = None, fps: float | None = None,
              bvh: BVHOptions | None = None) -> tuple[AnySkeleton, AnyMotion]:
    """Skeleton and motion of a clip's file, read as the index read it if it
    is indexed (``row``: its motion-table row, else ``None``).  AMC: with
    ``asf`` (default: its indexed skeleton, else the one beside it) at ``fps``
    (default: its indexed rate, else 120).  BVH: with ``bvh`` (default: its
    indexed options, else :class:`BVHOptions`), ``fps`` replacing the rate."""
    if motion_format(path) in SELF_CONTAINED:
        options = bvh or (indexed_bvh_options(row) if row and row["format"] in SELF_CONTAINED else BVHOptions())
        return read_motion(path, path, bvh=options if fps is None else replace(options, fps=fps))
    if asf is None:
        asf = Path(row["skeleton"]) if row else SkeletonFinder(None, None)(path)
    return read_motion(path, asf, fps if fps is not None else float(row["fps"]) if row else DEFAULT_FPS)


def read_indexed(row: dict) -> tuple[AnySkeleton, AnyMotion]:
    """Skeleton and motion of an indexed motion, read as the index read it, from its motion-table row."""
    if row["format"] in SELF_CONTAINED:
        return read_motion(row["path"], row["path"], bvh=indexed_bvh_options(row))
    return read_motion(row["path"], row["skeleton"], row["fps"])


def format_of(skeleton: AnySkeleton) -> str:
    """``"amc"``, ``"bvh"``, ``"gltf"`` or ``"fbx"``: the format a skeleton was read from."""
    return motion_format(skeleton.path) if is_bvh(skeleton) else "amc"


def stored_fields(skeleton: AnySkeleton) -> dict[str, str]:
    """What a shard's motion table stores of how a motion was read: ``format``, ``mapping``, ``up``."""
    if is_bvh(skeleton):
        return {"format": format_of(skeleton), "mapping": skeleton.mapping.name, "up": skeleton.up}
    return {"format": "amc", "mapping": "", "up": "+y"}


def positions(skeleton: AnySkeleton, motion: AnyMotion) -> np.ndarray:
    """World points ``(n_frames, n_points, 3)``: an ASF skeleton's root and
    bone ends (ASF length units, :attr:`Skeleton.joint_names`); a BVH
    skeleton's every node (file units and axes, :attr:`BVHSkeleton.joint_names`);
    all finite, or :class:`FormatError` naming the motion file and its first bad frames."""
    points = bvh_kinematics.positions(skeleton, motion) if is_bvh(skeleton) else asf_kinematics.positions(skeleton, motion)
    require_finite(points, motion, "positions")
    return points


def require_finite(values: np.ndarray, motion: AnyMotion, what: str, rows: np.ndarray | None = None) -> None:
    """:class:`FormatError` naming ``motion``'s file and its first bad frames
    unless every row of ``values`` is finite; row ``i`` is row ``rows[i]``
    of the motion (default: ``i``)."""
    finite = np.isfinite(values).reshape(len(values), -1).all(axis=1)
    if finite.all():
        return
    bad = np.flatnonzero(~finite)
    at = bad if rows is None else np.asarray(rows)[bad]
    frames = ", ".join(str(motion.first_frame + int(i)) for i in at[:5]) + (" …" if len(bad) > 5 else "")
    raise FormatError(motion.path, None, f"{what} are not finite in {len(bad)} of {len(finite)} "
                                         f"{'frame(s)' if rows is None else 'landmark(s)'} (frame {frames}): "
                                         "are its numbers too large?")
