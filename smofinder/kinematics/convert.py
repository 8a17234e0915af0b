"""Converting a motion between the skeleton kinds: an ASF skeleton and its
AMC motion as a BVH rig and its rows, and back, with the same joint
positions in every frame (forward kinematics of :mod:`smofinder.kinematics.asf`
and :mod:`smofinder.kinematics.bvh`).

**ASF/AMC → BVH** (:func:`asf_to_bvh`).  The root is the ``ROOT`` named
``root`` (``Xposition Yposition Zposition Zrotation Yrotation Xrotation``,
``OFFSET 0 0 0``); every bone is a ``JOINT`` of its name at the bone's start
(``Zrotation Yrotation Xrotation``), its ``OFFSET`` the parent bone's
``length × direction`` in the ASF's own length units (0 for the root's
children, which start at the root); a bone without children ends in an
``End Site`` at its own ``length × direction``.  A joint's world rotation is
its bone's ``G_b`` (SPEC §2), so its channels are the Euler angles of
``G_parentᵀ · G_b = C_b · M_b · C_bᵀ``.  The joints carry the ASF bone
names, which the shipped ``asf-names`` mapping maps.

**BVH → ASF/AMC** (:func:`bvh_to_asf`).  A joint ``j`` whose children all sit
at one offset ``t`` is the bone ``j`` (direction and length of ``t``, axis
0, dof ``rx ry rz`` carrying ``R_j``, the joint's own rotation); the root is
the ASF root (``TX TY TZ RX RY RZ``: the root's place and rotation).  The
root's children must start at the root: one at another offset gets a bone
``root>child`` without dof; a joint with children at several offsets gets
one bone ``j>child`` more for each further offset, carrying ``R_j`` too.
Joints with position channels other than the root are refused when those
channels move (an ASF bone cannot stretch).  A skeleton whose mapping
(:mod:`smofinder.kinematics.mapping`) resolved gets its bones renamed to the
canonical CMU bones each one is (the bone from a canonical bone's start
joint to its end), ordered as in CMU, so that the ASF's features are the
BVH's on every bone of non-zero length; the figure is turned y-up.

Rotations of the BVH channels ``Zrotation Yrotation Xrotation`` are
``R = Rz(z) · Ry(y) · Rx(x)``, and so are those of the ASF dof ``rx ry rz``
(SPEC §2): :func:`zyx_angles` turns one into the other's angles.
"""
from __future__ import annotations

import re

import numpy as np

from smofinder.core.constants import CANONICAL_BONES
from smofinder.core.errors import ExportError
from smofinder.formats.amc import Motion
from smofinder.formats.asf import Bone, Skeleton
from smofinder.formats.bvh import BVHMotion, BVHSkeleton, Joint
from smofinder.kinematics import asf as asf_kinematics, bvh as bvh_kinematics
from smofinder.kinematics.pose import up_rotation

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
JOINT_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")
GIMBAL = 1e-12  # |cos y| below which x and z turn about one axis: z is set to 0


def zyx_angles(r: np.ndarray) -> np.ndarray:
    """Angles ``(n, 3)`` ``(z, y, x)`` in radians of rotations ``r`` ``(n, 3, 3)``
    with ``r = Rz(z) · Ry(y) · Rx(x)``; ``y`` within ``[-π/2, π/2]``."""
    r = np.asarray(r, dtype=np.float64)
    cy = np.hypot(r[:, 0, 0], r[:, 1, 0])
    y = np.arctan2(-r[:, 2, 0], cy)
    regular = cy > GIMBAL
    z = np.where(regular, np.arctan2(r[:, 1, 0], r[:, 0, 0]), 0.0)
    x = np.where(regular, np.arctan2(r[:, 2, 1], r[:, 2, 2]), np.arctan2(-r[:, 1, 2], r[:, 1, 1]))
    return np.stack([z, y, x], axis=1)


def _local(g: np.ndarray, parent: int, child: int) -> np.ndarray:
    """``G_parentᵀ · G_child`` ``(n, 3, 3)`` of world rotations ``g`` ``(n, J, 3, 3)``."""
    return np.einsum("nji,njk->nik", g[:, parent], g[:, child])


def asf_to_bvh(skeleton: Skeleton, motion: Motion) -> tuple[BVHSkeleton, BVHMotion]:
    """The BVH rig and rows of an ASF skeleton's motion (module docstring), same points in every frame."""
    g, _ = asf_kinematics.forward(skeleton, motion)
    joints = [Joint("root", -1, np.zeros(3), ROOT_CHANNELS, 0, 0)]
    rotations = [g[:, 0]]
    column = len(ROOT_CHANNELS)

    def vector(name: str) -> np.ndarray:
        bone = skeleton.bone(name)
        return bone.length * np.asarray(bone.direction, dtype=np.float64)

    def visit(name: str, parent_node: int, parent_row: int) -> None:
        nonlocal column
        up = skeleton.parent[name]
        row = 1 + skeleton.bone_index[name]
        node = len(joints)
        joints.append(Joint(name, parent_node, np.zeros(3) if up == "root" else vector(up), JOINT_CHANNELS, column, 0))
        rotations.append(_local(g, parent_row, row))
        column += len(JOINT_CHANNELS)
        kids = skeleton.children.get(name, [])
        for child in kids:
            visit(child, node, row)
        if not kids:
            joints.append(Joint(f"{name}:end", node, vector(name), (), column, 0, end_site=True))

    for child in skeleton.children.get("root", []):
        visit(child, 0, 0)
    values = np.empty((motion.n_frames, column))
    values[:, :3] = asf_kinematics.root_translation(skeleton, motion)
    channel_joints = [j for j in joints if j.channels]
    for joint, r in zip(channel_joints, rotations):
        start = joint.column + (3 if joint.parent < 0 else 0)
        values[:, start:start + 3] = np.degrees(zyx_angles(r))
    bvh = BVHSkeleton(skeleton.path, joints, column)
    return bvh, BVHMotion(motion.path, values, motion.fps, 1.0 / motion.fps)


def _bone_name(name: str) -> str:
    """A BVH joint's name as an ASF bone name: one token, no comment sign, not
    a word the ASF reader takes for a keyword (``begin``, ``end``, ``:section``)."""
    name = re.sub(r"[\s#]+", "_", name.strip()) or "joint"
    return f"j_{name}" if name.lower() in ("begin", "end") or name.startswith(":") else name


def bvh_to_asf(skeleton: BVHSkeleton, motion: BVHMotion) -> tuple[Skeleton, Motion]:
    """The ASF skeleton and AMC motion of a BVH rig's rows (module docstring), same points (turned y-up)."""
    joints = skeleton.joints
    g, p = bvh_kinematics.forward(skeleton, motion)
    turn = up_rotation(skeleton.up) if skeleton.mapping is not None else np.eye(3)
    offsets = _fixed_offsets(skeleton, motion)
    kids: dict[int, list[int]] = {}
    for i, joint in enumerate(joints):
        kids.setdefault(joint.parent, []).append(i)
    root = kids[-1][0]

    bones = _bone_plan(joints, kids, offsets, root)
    _rename_canonical(skeleton, bones, root)

    rows = {}
    n = motion.n_frames
    root_values = np.empty((n, 6))
    root_values[:, :3] = p[:, root] @ turn.T
    root_values[:, 3:] = np.degrees(zyx_angles(turn @ g[:, root]))[:, ::-1]
    rows["root"] = root_values
    for bone in bones:
        q = bone["carries"]
        if q >= 0:
            rows[bone["name"]] = np.degrees(zyx_angles(_local(g, joints[q].parent, q)))[:, ::-1]
    asf_bones = []
    for bone in bones:
        v = np.asarray(bone["vector"], dtype=np.float64)
        length = float(np.linalg.norm(v))
        direction = v / length if length > 0 else np.zeros(3)
        asf_bones.append(Bone(bone["name"], direction, length, np.zeros(3), "XYZ",
                              ("rx", "ry", "rz") if bone["carries"] >= 0 else ()))
    parent = {b["name"]: b["parent"] for b in bones}
    children: dict[str, list[str]] = {}
    for b in bones:
        children.setdefault(b["parent"], []).append(b["name"])
    asf = Skeleton(path=skeleton.path, name=_bone_name(joints[root].name), angle_unit="deg", length_unit=1.0,
                   root_order=("tx", "ty", "tz", "rx", "ry", "rz"), root_axis="XYZ", root_position=np.zeros(3),
                   root_orientation=np.zeros(3), bones=asf_bones, parent=parent, children=children)
    values = {"root": rows["root"], **{b.name: rows[b.name] for b in asf_bones if b.dof}}
    return asf, Motion(motion.path, values, "deg", 1, motion.fps)


def _bone_plan(joints: list, kids: dict[int, list[int]], offsets: dict[int, np.ndarray], root: int) -> list[dict]:
    """The ASF bones of a BVH rig, parents first: one per joint and distinct child offset (the
    first keeps the joint's name), the root's only for children away from it; each a dict of
    ``name``, ``carries`` (the BVH node whose rotation it carries, -1: none), ``vector``,
    ``parent`` (an ASF bone name) and ``ends`` (the BVH children it ends at)."""
    # ASF bones: (name, BVH node whose rotation it carries or -1, vector, ASF parent name, the BVH children it ends at)
    bones: list[dict] = []
    ends_at: dict[int, str] = {root: "root"}  # BVH joint -> the ASF bone (or root) that ends where it starts
    used = {"root"}

    def unique(name: str) -> str:
        base, k = _bone_name(name), 1
        name = base
        while name in used or name.lower() == "root":
            k += 1
            name = f"{base}_{k}"
        used.add(name)
        return name

    def groups(node: int) -> list[tuple[np.ndarray, list[int]]]:
        out: list[tuple[np.ndarray, list[int]]] = []
        for child in kids.get(node, []):
            for offset, members in out:
                if np.array_equal(offset, offsets[child]):
                    members.append(child)
                    break
            else:
                out.append((offsets[child], [child]))
        return out

    def visit(node: int) -> None:
        parent_bone = ends_at[node]
        joint = joints[node]
        if node == root:
            for offset, members in groups(node):
                if np.any(offset):
                    name = unique(f"root>{joints[members[0]].name}")
                    bones.append(dict(name=name, carries=-1, vector=offset, parent="root", ends=members))
                    for m in members:
                        ends_at[m] = name
                else:
                    for m in members:
                        ends_at[m] = "root"
        else:
            found = groups(node) or [(np.zeros(3), [])]
            for k, (offset, members) in enumerate(found):
                name = unique(joint.name if k == 0 else f"{joint.name}>{joints[members[0]].name}")
                bones.append(dict(name=name, carries=node, vector=offset, parent=parent_bone, ends=members))
                for m in members:
                    ends_at[m] = name
        for child in kids.get(node, []):
            if not joints[child].end_site:
                visit(child)

    visit(root)
    return bones


def _fixed_offsets(skeleton: BVHSkeleton, motion: BVHMotion) -> dict[int, np.ndarray]:
    """Each non-root node's place in its parent's frame: its ``OFFSET``, or its
    position channels when they hold one place in every frame (else :class:`ExportError`)."""
    out = {}
    for i, joint in enumerate(skeleton.joints):
        t = np.array(joint.offset, dtype=np.float64)
        for c, channel in enumerate(joint.channels):
            if channel.endswith("position") and joint.parent >= 0:
                column = motion.values[:, joint.column + c]
                if np.ptp(column) != 0:
                    raise ExportError(f"joint {joint.name!r} moves by its {channel} channel: an ASF bone cannot "
                                      "stretch, so this BVH file has no ASF/AMC form")
                t["XYZ".index(channel[0])] = column[0]
        out[i] = t
    return out


def _rename_canonical(skeleton: BVHSkeleton, bones: list[dict], root: int) -> None:
    """Rename each bone that is a canonical CMU bone of the skeleton's mapping
    (from the bone's start joint to its end point, as the mapping resolved
    them) to that bone's name, and order the bones as in CMU (the others
    after, in file order); nothing is renamed if a name would clash."""
    m = skeleton.mapping
    if m is None:
        return
    names: dict[int, str] = {}
    for b, s, e in zip(CANONICAL_BONES, m.start, m.end):
        hits = [k for k, bone in enumerate(bones)
                if (bone["carries"] if bone["carries"] >= 0 else root) == s and e in bone["ends"]]
        if len(hits) == 1 and hits[0] not in names:
            names[hits[0]] = b
    new = {bones[k]["name"]: b for k, b in names.items()}
    kept = {bone["name"] for k, bone in enumerate(bones) if k not in names}
    if kept & set(new.values()):
        return  # a joint of the file has a canonical name for another bone: keep the file's names
    for bone in bones:
        bone["name"] = new.get(bone["name"], bone["name"])
        bone["parent"] = new.get(bone["parent"], bone["parent"])
    rank = {b: i for i, b in enumerate(CANONICAL_BONES)}
    bones.sort(key=lambda b: rank.get(b["name"], len(rank)))  # stable: the others keep their order, after
