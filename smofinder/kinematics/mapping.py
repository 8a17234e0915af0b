"""Mapping a BVH skeleton onto the canonical CMU bones that the features use.

The features (SPEC §3–§3b) are defined on the 30 bones of the CMU / HDM05
ASF skeleton (:data:`BONES`, in ASF ``:bonedata`` order, hierarchy
:data:`PARENT`).  A *mapping* names, for ``root`` and for each canonical
bone, the BVH joint the bone **starts** at, i.e. the joint whose rotation
turns it (several bones may start at one joint: ``lhipjoint = "hip"`` when a
rig has no hip-joint node).  A value may list alternatives; the first joint
present in the file is taken.  A bone **ends** where its first canonical
child (in :data:`BONES` order) starts; a bone with no mapped child ends at
its joint's ``End Site``, or at its only child joint; ``ends`` may name the
end joint instead.  A bone's world direction in a frame is the line from
its start to its end.

Substitutes (said once per skeleton layout, as a warning):

* a bone of :data:`OPTIONAL` (toes, hands, fingers, thumbs) that the
  skeleton lacks follows its parent bone: same direction, zero length at its
  parent's end (its children start there);
* a bone of zero length (start and end at one place, e.g. the thorax and
  wrists of the cgspeed Motionbuilder-friendly files, or with no end at all)
  points as its parent bone does at rest (all rotations 0), turned by the
  rotation of its own joint.

The body plane's normal ``r`` of ``angles28`` points backward in the CMU and
HDM05 skeletons, whose hip joints sit below the root.  A rig whose hip joints
sit above its root point (the cgspeed Daz-friendly files) would get the
opposite normal and every angle θ as π − θ; its normal is turned round
(``normal_sign`` −1, decided once from the rest pose: ``r`` against the
facing ``(lhip − rhip) × (neck − root)``).

A rig whose hip joints are level with its root (``LeftUpLeg`` at ``(a, 0, 0)``
from ``Hips``: bvhio's example, PyMO's demo) has no plane through the three
points.  When, at rest, ``|(lhip − root) × (rhip − root)|`` is below
:data:`LEVEL_HIPS` times ``|lhip − root| · |rhip − root|`` (the two within 3°
of one line), the normal is taken from the hip line and the spine instead
(:func:`body_normal`): ``r = (lhip − rhip) × (root − s)``, ``s`` the end of the
first of lowerback, upperback and thorax that ends away from the root, at
least 30° off the hip line, preferring one whose joint hangs from the root
(so that it turns with the pelvis, as the hips do) (``spine``, a canonical
point index).  The CMU rule is ``r = 2 h × d`` with ``h = (lhip − rhip) / 2``
and ``d`` the hips' midpoint below the root; this one puts the direction down
the spine in place of ``d``, so it points backward as CMU's does.  Checked on
the 186 CMU takes of the shared set, where both are defined: with the
lowerback's rest direction turned by the root (as such a spine point moves)
the two normals lie 10–24° apart (tilted about the hip line: CMU's hip
joints sit forward of the root as well as below it), in every frame; with
the lowerback's end itself, which bends with the back, 7.7–43° on average
per take and 90° or more in 115 of 188758 frames.

A skeleton is refused (:class:`MappingError`, listing the bones) when a
required bone has no joint, when a bone would end at a joint that is not
below its start, when
a hip joint bone has zero length (the hips define the feature's body plane),
or when its hips are level with the root and no spine bone ends away from
the root, off the hip line.

A user's mapping file is tried first, then the shipped mappings
(:data:`SHIPPED`, in this order): ``cgspeed-mb``
(cgspeed Motionbuilder-friendly, as ``bvh/cmu``), ``cgspeed-3dsmax``
(3dsMax-friendly), ``cgspeed-daz`` (Daz-friendly: no toes, one neck joint,
no head end) and ``asf-names`` (joints named as the ASF bones, with a few
merged bones), then the rigs of docs/rigs.md (LaFAN1, Mixamo, Rokoko, 3ds Max
biped, MakeHuman, Unreal, Rigify, Unity/VRM humanoid, VRoid, Reallusion
Character Creator / iClone ``CC_Base_``).  A user's mapping file is JSON or TOML, a table of canonical
bone → joint name (or list of names), with an optional ``ends`` table::

    root = "Hips"
    lhipjoint = "Hips"
    lfemur = "LeftUpLeg"
    …
    [ends]
    head = "HeadTop"
"""
from __future__ import annotations

import json
import os
import warnings
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from smofinder.core.errors import MappingError
from smofinder.kinematics import automap
from smofinder.kinematics.bodycheck import LEVEL_HIPS, bone_end, normal_sign_of, poses, upright
from smofinder.kinematics.bvh import rest_pose, rest_positions
from smofinder.kinematics.rigs import AUTO, BONES, OPTIONAL, PARENT, SHIPPED, SIDE, Mapping, SkeletonMap, describe

if TYPE_CHECKING:
    from smofinder.formats.bvh import BVHMotion, BVHSkeleton


def _descendant(skeleton: "BVHSkeleton", node: int, of: int) -> bool:
    while node >= 0:
        if node == of:
            return True
        node = skeleton.joints[node].parent
    return False


_SEPARATORS = ":_- .|"


def common_prefix(skeleton: "BVHSkeleton") -> str:
    """The prefix every joint name carries, up to and with a separator
    (``mixamorig7:``, ``CC_Base_``, ``DEF-``), or ``""``."""
    names = [j.name for j in skeleton.joints if not j.end_site]
    if len(names) < 2:
        return ""
    prefix = os.path.commonprefix(names)  # linear: the first and last names in sort order
    cut = max(prefix.rfind(c) for c in _SEPARATORS)
    return prefix[:cut + 1] if cut > 0 and all(len(n) > cut + 1 for n in names) else ""


def _lookup(skeleton: "BVHSkeleton", end_sites: bool) -> list[dict[str, int]]:
    """Name → node index tables, tried in order: the names as written, without a
    ``namespace:`` prefix, without the prefix all names share, and each of those
    without regard to case (a name two nodes share at a level is left out of it)."""
    forms = [lambda n: n, lambda n: n.rsplit(":", 1)[-1]]
    prefix = common_prefix(skeleton)
    if prefix:
        forms.append(lambda n: n[len(prefix):] if n.startswith(prefix) else n)
    forms += [lambda n, f=f: f(n).casefold() for f in list(forms)]
    tables = []
    for form in forms:
        seen: dict[str, list[int]] = {}
        for i, j in enumerate(skeleton.joints):
            if end_sites or not j.end_site:
                seen.setdefault(form(j.name), []).append(i)
        tables.append(({k: v[0] for k, v in seen.items() if len(v) == 1}, form))
    return tables


def resolve(skeleton: "BVHSkeleton", mapping: Mapping) -> SkeletonMap:
    """Resolve ``mapping`` on ``skeleton`` (rules in the module docstring; the body is judged in
    its rest pose, :func:`~smofinder.kinematics.bvh.rest_pose`)."""
    index, points = _lookup(skeleton, False), _lookup(skeleton, True)  # End Sites too, for ends

    def find(names: tuple[str, ...], among: list = index) -> int:
        for table, form in among:
            for n in names:
                if form(n) in table:
                    return table[form(n)]
        return -1

    root = find(mapping.joints.get("root", ()))
    start = {b: find(mapping.joints.get(b, ())) for b in BONES}
    missing = tuple(b for b in ("root",) + BONES
                    if (root if b == "root" else start[b]) < 0 and (b not in OPTIONAL or b in mapping.requires))
    if missing:
        wanted = "; ".join(f"{b} ({' or '.join(mapping.joints[b])})" if b in mapping.joints else b for b in missing)
        raise MappingError(f"no joint for {wanted}", missing)

    children = {b: [c for c in BONES if PARENT[c] == b] for b in ("root",) + BONES}

    def first_start(bone: str) -> int:
        """Where the first child starts, looking through missing children."""
        for c in children[bone]:
            s = start[c] if start[c] >= 0 else first_start(c)
            if s >= 0:
                return s
        return -1

    end, explicit = {}, []
    for b in BONES:
        if start[b] < 0:
            end[b] = -1
            continue
        e = find(mapping.ends[b], points) if b in mapping.ends else -1  # none of the names: the default rule
        if e >= 0:
            explicit.append(b)
        else:
            e = first_start(b)
            if e < 0:
                kids = [i for i, j in enumerate(skeleton.joints) if j.parent == start[b]]
                sites = [i for i in kids if skeleton.joints[i].end_site]
                named = [i for i in kids if automap.END_NAME.search(skeleton.joints[i].name)
                         and not any(j.parent == i and not j.end_site for j in skeleton.joints)]
                e = (sites[0] if len(sites) == 1 else kids[0] if len(kids) == 1
                     else named[0] if len(named) == 1 else -1)  # Mixamo's HeadTop_End beside the eyes
        if e >= 0 and not _descendant(skeleton, e, start[b]):
            raise MappingError(f"{b} would end at "
                               f"{skeleton.joints[e].name!r}, which is not below {skeleton.joints[start[b]].name!r}", (b,))
        end[b] = e

    vectors, kind, substitute = _rest_vectors(skeleton, start, end)
    smap = SkeletonMap(mapping.name, root, tuple(start[b] for b in BONES), tuple(end[b] for b in BONES),
                       tuple(kind), substitute, describe(skeleton.path, mapping.name, vectors), 1.0)
    body = rest_pose(skeleton)  # the figure at rest, rest rotations applied
    smap = replace(smap, explicit_ends=tuple(explicit), spine=_spine_point(skeleton, smap, body))
    return replace(smap, normal_sign=normal_sign_of(smap, body))


def _rest_vectors(skeleton: "BVHSkeleton", start: dict[str, int], end: dict[str, int]) -> tuple:
    """``(vectors (30, 3), kinds, substitute directions (30, 3))`` of the canonical bones at rest,
    from their ``start`` and ``end`` nodes; :class:`MappingError` for hips or a leg of zero length."""
    rest = rest_positions(skeleton)
    eps = 1e-6 * max(1e-12, float(np.ptp(rest, axis=0).max()))
    vectors = np.zeros((len(BONES), 3))
    kind = []
    for i, b in enumerate(BONES):
        if start[b] < 0:
            kind.append("missing")
            continue
        if end[b] >= 0:
            vectors[i] = rest[end[b]] - rest[start[b]]
        kind.append("bone" if np.linalg.norm(vectors[i]) > eps else "zero")
    for hip in ("lhipjoint", "rhipjoint"):
        if kind[BONES.index(hip)] != "bone":
            raise MappingError(f"{hip} has zero length "
                               "(the hip joints define the body plane of the features)", (hip,))
    if kind[BONES.index("lfemur")] != "bone" and kind[BONES.index("ltibia")] != "bone":
        raise MappingError("lfemur and ltibia have zero length (the leg length is the unit of the features)",
                           ("lfemur", "ltibia"))
    substitute = np.zeros((len(BONES), 3))
    for i, b in enumerate(BONES):  # parents come first in BONES
        if kind[i] == "zero" and PARENT[b] != "root":
            p = BONES.index(PARENT[b])
            d = vectors[p] if kind[p] == "bone" else substitute[p]
            substitute[i] = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else 0.0
    return vectors, kind, substitute


def _spine_point(skeleton: "BVHSkeleton", smap: SkeletonMap, rest: np.ndarray) -> int:
    """-1 when the hips and the root make a plane at rest, else the canonical point
    of the spine that gives the normal with the hip line (module docstring)."""
    lhip, rhip = (bone_end(smap, b, rest) - rest[smap.root] for b in ("lhipjoint", "rhipjoint"))
    if np.linalg.norm(np.cross(lhip, rhip)) >= LEVEL_HIPS * np.linalg.norm(lhip) * np.linalg.norm(rhip):
        return -1
    line = lhip - rhip
    fits = []
    for b in ("lowerback", "upperback", "thorax"):
        s = bone_end(smap, b, rest) - rest[smap.root]
        if np.linalg.norm(np.cross(line, s)) >= 0.5 * np.linalg.norm(line) * np.linalg.norm(s) > 0:
            fits.append(b)  # away from the root and at least 30° off the hip line
    node = {b: smap.end[BONES.index(b)] if smap.end[BONES.index(b)] >= 0 else smap.start[BONES.index(b)] for b in fits}
    rigid = [b for b in fits if skeleton.joints[node[b]].parent == smap.root]  # turns with the root, as the hips do
    if fits:
        return 1 + BONES.index((rigid or fits)[0])
    raise MappingError(f"the hip joints ({skeleton.joints[smap.end[BONES.index('lhipjoint')]].name!r}, "
                       f"{skeleton.joints[smap.end[BONES.index('rhipjoint')]].name!r}) are level with the root "
                       "and no spine bone ends above it: the body plane is undefined", ("lhipjoint", "rhipjoint"))


def auto_mapping(skeleton: "BVHSkeleton", motion: "BVHMotion | None" = None) -> Mapping:
    """The automatic mapping of a humanoid ``skeleton`` (:mod:`smofinder.kinematics.automap`);
    :class:`MappingError` with the reason for a rig it cannot read."""
    try:
        joints, ends = automap.auto_joints(skeleton, poses(skeleton, motion))
    except automap.NotHumanoid as e:
        raise MappingError(str(e), ()) from None
    return Mapping(AUTO, {b: (n,) for b, n in joints.items()}, {b: (n,) for b, n in ends.items()})


def choose(skeleton: "BVHSkeleton", user: Mapping | None = None, motion: "BVHMotion | None" = None) -> SkeletonMap:
    """The first mapping that fits ``skeleton``: the ``user``'s, then the
    shipped ones (upright in the rest pose or in frames of ``motion``), then
    the automatic one; else :class:`MappingError` naming the bones that the
    user's mapping (or the closest shipped one) finds no joint for."""
    failures = []
    pose_list = poses(skeleton, motion)
    for m in ([user] if user else []) + list(SHIPPED.values()):
        try:
            smap = resolve(skeleton, m)
            return smap if m is user else _unfit_user(skeleton, user, failures,
                                                      upright(skeleton, smap, pose_list, motion))
        except MappingError as e:
            failures.append((len(e.missing) or len(BONES), m, e))
    try:
        return _unfit_user(skeleton, user, failures,
                           upright(skeleton, resolve(skeleton, auto_mapping(skeleton, motion)), pose_list, motion))
    except MappingError as e:
        auto = str(e)
    prefix = common_prefix(skeleton)
    said = (f"; every joint name begins with {prefix!r}, and the names were also tried without it"
            if prefix else "")
    if user:
        _, m, closest = failures[0]
        what = f"neither a shipped mapping, the automatic one ({auto}) nor the mapping file {m.name} fits ({closest})"
        short = what  # the user's own file: say all
    else:
        _, m, closest = min(failures, key=lambda f: f[0])
        what = (f"no shipped mapping fits this skeleton (closest: {m.name}: {closest}{said}) "
                f"and the automatic mapping cannot read it ({auto}); give a mapping file (--mapping, see docs/rigs.md)")
        short = _clip(auto, 110)
    error = MappingError(f"{skeleton.path}: no skeleton mapping: {short}" +
                         ("" if user else "; 'smofinder mapping FILE' says why (a mapping file: --mapping)"), closest.missing)
    error.detail = f"{skeleton.path} (root {skeleton.joints[0].name!r}): {what}"
    raise error


def _clip(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n - 1] + "…"


def _unfit_user(skeleton: "BVHSkeleton", user: Mapping | None, failures: list, smap: SkeletonMap) -> SkeletonMap:
    """``smap``, with a warning when it was found because the ``user``'s mapping file did not fit."""
    if user:
        warnings.warn(f"{skeleton.path}: the mapping file {user.name} does not fit this skeleton ({failures[0][2]}); "
                      f"read with the {smap.name} mapping instead", stacklevel=3)
    return smap


def to_toml(skeleton: "BVHSkeleton", smap: SkeletonMap) -> str:
    """``smap`` as a mapping file (TOML) a user can edit and give back with ``--mapping``."""
    def q(name: str) -> str:
        return json.dumps(name)  # a TOML basic string is a JSON string

    lines = [f"# skeleton mapping of {skeleton.path} (found: {smap.name}); "
             "canonical bone = the joint it starts at (docs/bvh.md)",
             f"root = {q(skeleton.joints[smap.root].name)}"]
    if smap.hips is not None:
        lines.insert(1, "# the body plane is taken through CMU's hip points, placed on this figure (docs/rigs.md, "
                        "'The body plane across rigs')")
    elif smap.spine >= 0:
        lines.insert(1, f"# the hip joints are level with the root: the body plane's normal comes from the hip line "
                        f"and where {BONES[smap.spine - 1]} ends (docs/bvh.md)")
    for b, s, k in zip(BONES, smap.start, smap.kind):
        lines.append(f"{b} = {q(skeleton.joints[s].name)}" if k != "missing"
                     else f"# {b}: no joint (follows its parent bone)")
    if smap.explicit_ends:
        lines += ["", "[ends]  # bones that end at a joint the default rule would not take"]
        lines += [f"{b} = {q(skeleton.joints[smap.end[BONES.index(b)]].name)}" for b in smap.explicit_ends]
    return "\n".join(lines) + "\n"


_said: set[tuple] = set()


def warn_substitutes(skeleton: "BVHSkeleton") -> None:
    """Say once per skeleton layout which bones were substituted, and how."""
    m = skeleton.mapping
    missing = tuple(b for b, k in zip(BONES, m.kind) if k == "missing")
    zero = tuple(b for b, k in zip(BONES, m.kind) if k == "zero")
    key = (m.name, missing, zero)
    if (not missing and not zero) or key in _said:
        return
    _said.add(key)
    parts = []
    if missing:
        parts.append(f"no joint for {', '.join(missing)}: each follows its parent bone with zero length")
    if zero:
        parts.append(f"{', '.join(zero)} have zero length: each points as its parent bone does at rest, "
                     "turned by its own joint's rotation")
    warnings.warn(f"{skeleton.path} ({m.name} skeleton): " + "; ".join(parts)
                  + " (said once for this skeleton layout)", stacklevel=3)


def node_sides(skeleton: "BVHSkeleton") -> tuple[str, ...]:
    """``"l"``, ``"r"`` or ``"c"`` per node: the side of the canonical bones
    that start at it (``"c"`` when they are of both sides), else its parent's
    (the root ``"c"``); all ``"c"`` for a skeleton no mapping fits."""
    m = skeleton.mapping
    starting: dict[int, set[str]] = {}
    for bone, s in zip(BONES, m.start if m is not None else ()):
        if s >= 0:
            starting.setdefault(s, set()).add(SIDE[bone])
    sides: list[str] = []
    for i, joint in enumerate(skeleton.joints):
        here = starting.get(i, set())
        sides.append(next(iter(here)) if len(here) == 1 else "c" if here or joint.parent < 0 else sides[joint.parent])
    return tuple(sides)


def body_nodes(skeleton: "BVHSkeleton") -> np.ndarray:
    """Indices of the mapped root and the nodes below it (every node without
    a mapping), in file order: the figure, without nodes above the body."""
    root = skeleton.mapping.root if skeleton.mapping is not None else 0
    below = np.zeros(len(skeleton.joints), dtype=bool)
    below[root] = True
    for i, joint in enumerate(skeleton.joints):  # parents come before children
        below[i] |= joint.parent >= 0 and below[joint.parent]
    return np.flatnonzero(below)


def hip_nodes(skeleton: "BVHSkeleton") -> tuple[int, int] | None:
    """The nodes where the left and right hip-joint bones end (``None`` without a mapping)."""
    if skeleton.mapping is None:
        return None
    end = dict(zip(BONES, skeleton.mapping.end))
    return end["lhipjoint"], end["rhipjoint"]


