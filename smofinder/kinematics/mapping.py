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

import itertools
import json
import os
import re
import string
import tomllib
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from smofinder.core.constants import CANONICAL_BONES
from smofinder.formats.asf import Bone, Skeleton
from smofinder.kinematics import automap
from smofinder.kinematics.bvh import forward, forward_rows, rest_pose, rest_positions
from smofinder.core.errors import FormatError, MappingError

if TYPE_CHECKING:
    from smofinder.formats.bvh import BVHMotion, BVHSkeleton

BONES = CANONICAL_BONES
PARENT = {
    "lhipjoint": "root", "lfemur": "lhipjoint", "ltibia": "lfemur", "lfoot": "ltibia", "ltoes": "lfoot",
    "rhipjoint": "root", "rfemur": "rhipjoint", "rtibia": "rfemur", "rfoot": "rtibia", "rtoes": "rfoot",
    "lowerback": "root", "upperback": "lowerback", "thorax": "upperback", "lowerneck": "thorax",
    "upperneck": "lowerneck", "head": "upperneck",
    "lclavicle": "thorax", "lhumerus": "lclavicle", "lradius": "lhumerus", "lwrist": "lradius",
    "lhand": "lwrist", "lfingers": "lhand", "lthumb": "lwrist",
    "rclavicle": "thorax", "rhumerus": "rclavicle", "rradius": "rhumerus", "rwrist": "rradius",
    "rhand": "rwrist", "rfingers": "rhand", "rthumb": "rwrist",
}
OPTIONAL = ("ltoes", "rtoes", "lhand", "rhand", "lfingers", "rfingers", "lthumb", "rthumb")
UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
SIDE = {b: b[0] if b[0] in "lr" and {"l": "r", "r": "l"}[b[0]] + b[1:] in BONES else "c" for b in BONES}
"""``"l"``, ``"r"`` or ``"c"`` per canonical bone (``lfemur`` left, ``lowerback`` centre)."""


def _description(path: str, name: str, vectors: np.ndarray) -> Skeleton:
    """A canonical skeleton: the CMU bones with rest vectors ``(30, 3)`` (direction × length)."""
    lengths = np.linalg.norm(vectors, axis=1)
    bones = [Bone(b, v / (n if n > 0 else 1.0), float(n), np.zeros(3), "XYZ")
             for b, v, n in zip(BONES, vectors, lengths)]
    children: dict[str, list[str]] = {}
    for b in BONES:
        children.setdefault(PARENT[b], []).append(b)
    return Skeleton(path=path, name=name, angle_unit="deg", length_unit=1.0, root_order=(), root_axis="XYZ",
                    root_position=np.zeros(3), root_orientation=np.zeros(3), bones=bones,
                    parent=dict(PARENT), children=children)


CMU = _description("canonical CMU skeleton", "CMU", np.zeros((len(BONES), 3)))
"""The canonical skeleton's names and hierarchy (no lengths): feature columns and weights."""


@dataclass(frozen=True)
class Mapping:
    """Canonical bone (and ``root``) → candidate joint names; ``ends``: bone →
    candidate names of the joint it ends at.  ``name`` is the shipped name
    or the mapping file's path."""

    name: str
    joints: dict[str, tuple[str, ...]]
    ends: dict[str, tuple[str, ...]]
    requires: tuple[str, ...] = ()
    """Bones of :data:`OPTIONAL` that this mapping needs (a rig that lacks them is another rig)."""


_SIDE_WORDS = {"L": ("L", "R"), "Left": ("Left", "Right"), "l": ("l", "r")}


def _sides(table: dict[str, str | tuple[str, ...]], **choices: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """Expand ``{l…: names with {L}/{Left}/{l} placeholders}`` to both sides,
    and every other placeholder ``{x}`` to each of ``choices["x"]`` (all combinations)."""
    def expand(name: str, side: int) -> list[str]:
        fields = {f for _, f, _, _ in string.Formatter().parse(name) if f}
        extra = sorted(f for f in fields if f not in _SIDE_WORDS)
        fixed = {k: v[side] for k, v in _SIDE_WORDS.items()}
        return [name.format(**fixed, **dict(zip(extra, combo)))
                for combo in itertools.product(*(choices[f] for f in extra))]

    out = {}
    for bone, names in table.items():
        names = (names,) if isinstance(names, str) else names
        if bone.startswith("l") and bone[1:] in {b[1:] for b in BONES if b.startswith("r")}:
            for side, prefix in enumerate("lr"):
                out[prefix + bone[1:]] = tuple(dict.fromkeys(x for n in names for x in expand(n, side)))
        else:
            out[bone] = tuple(dict.fromkeys(x for n in names for x in expand(n, 0)))
    return out


def _rig(root: str, hip: str, leg: tuple[str, str, str, str], spine: tuple[str, str, str], neck: tuple[str, str, str],
         arm: tuple[str, str, str, str], hand: tuple[str, str, str] = ("", "", "")) -> dict[str, str]:
    """One rig's table in anatomical order: legs (femur, tibia, foot, toes), spine
    (lowerback, upperback, thorax), neck (lowerneck, upperneck, head), arms
    (clavicle, humerus, radius, wrist), hand (hand, fingers, thumb); ``""`` for none."""
    bones = (("root", root), ("lhipjoint", hip), *zip(("lfemur", "ltibia", "lfoot", "ltoes"), leg),
             *zip(("lowerback", "upperback", "thorax"), spine), *zip(("lowerneck", "upperneck", "head"), neck),
             *zip(("lclavicle", "lhumerus", "lradius", "lwrist"), arm), *zip(("lhand", "lfingers", "lthumb"), hand))
    return {bone: name for bone, name in bones if name}


def _biped(root: str) -> dict[str, str]:
    """3ds Max biped (Truebones and most game rigs): ``Bip01 L Thigh`` or
    ``Bip001_L_Thigh``; the thighs hang from ``Spine`` (``root = "Spine"``) or from ``Pelvis``."""
    b = "{bip}{s}"
    side = b + "{L}{s}"
    return _rig(b + root, b + root, tuple(side + n for n in ("Thigh", "Calf", "Foot", "Toe0")),
                (b + "Spine", b + "Spine1", b + "Spine2"),
                (b + "Neck", b + "Neck", b + "Head"), tuple(side + n for n in ("Clavicle", "UpperArm", "Forearm", "Hand")),
                tuple(side + n for n in ("Finger2", "Finger21", "Finger0")))


_BIPED = {"bip": ("Bip01", "Bip001"), "s": ("_", " ")}

SHIPPED = {m.name: m for m in (
    Mapping("cgspeed-mb", _sides({
        "root": "Hips", "lhipjoint": "{L}HipJoint", "lfemur": "{Left}UpLeg", "ltibia": "{Left}Leg",
        "lfoot": "{Left}Foot", "ltoes": "{Left}ToeBase", "lowerback": "LowerBack", "upperback": "Spine",
        "thorax": "Spine1", "lowerneck": "Neck", "upperneck": "Neck1", "head": "Head",
        "lclavicle": "{Left}Shoulder", "lhumerus": "{Left}Arm", "lradius": "{Left}ForeArm", "lwrist": "{Left}Hand",
        "lhand": "{Left}FingerBase", "lfingers": "{Left}HandIndex1", "lthumb": "{L}Thumb"}), {}),
    Mapping("cgspeed-3dsmax", _sides({
        "root": "Hips", "lhipjoint": "{L}HipJoint", "lfemur": "{Left}Hip", "ltibia": "{Left}Knee",
        "lfoot": "{Left}Ankle", "ltoes": "{Left}Toe", "lowerback": "lowerback", "upperback": "Chest",
        "thorax": "Chest2", "lowerneck": "lowerneck", "upperneck": "Neck", "head": "Head",
        "lclavicle": "{Left}Collar", "lhumerus": "{Left}Shoulder", "lradius": "{Left}Elbow", "lwrist": "{Left}Wrist",
        "lhand": "{l}hand", "lfingers": "{L}Fingers", "lthumb": "{L}Thumb"}), {}),
    Mapping("cgspeed-daz", _sides({
        "root": "hip", "lhipjoint": "hip", "lfemur": "{l}Thigh", "ltibia": "{l}Shin", "lfoot": "{l}Foot",
        "lowerback": "hip", "upperback": "abdomen", "thorax": "chest", "lowerneck": "neck", "upperneck": "neck",
        "head": "head", "lclavicle": "{l}Collar", "lhumerus": "{l}Shldr", "lradius": "{l}ForeArm",
        "lwrist": "{l}Hand", "lhand": "{l}Hand", "lfingers": "{l}Mid1", "lthumb": "{l}Thumb1"}), {}),
    Mapping("asf-names", _sides({
        "root": ("root", "hip", "Hips"), "lhipjoint": ("{l}hipjoint", "root", "hip", "Hips"),
        "lfemur": "{l}femur", "ltibia": "{l}tibia", "lfoot": "{l}foot", "ltoes": "{l}toes",
        "lowerback": "lowerback", "upperback": "upperback", "thorax": "thorax",
        "lowerneck": ("lowerneck", "neck"), "upperneck": ("upperneck", "neck"), "head": "head",
        "lclavicle": ("{l}clavicle", "{l}shoulderjoint"), "lhumerus": "{l}humerus", "lradius": "{l}radius",
        "lwrist": ("{l}wrist", "{l}hand"), "lhand": "{l}hand", "lfingers": "{l}fingers", "lthumb": "{l}thumb"}), {}),
    Mapping("lafan1", _sides(_rig("Hips", "Hips", ("{Left}UpLeg", "{Left}Leg", "{Left}Foot", "{Left}Toe"),
                                  ("Spine", "Spine1", "Spine2"), ("Neck", "Neck", "Head"),
                                  ("{Left}Shoulder", "{Left}Arm", "{Left}ForeArm", "{Left}Hand"))), {},
            requires=("ltoes", "rtoes")),
    Mapping("mixamo", _sides(_rig("Hips", "Hips", ("{Left}UpLeg", "{Left}Leg", "{Left}Foot", "{Left}ToeBase"),
                                  ("Spine", "Spine1", "Spine2"), ("Neck", "Neck", "Head"),
                                  ("{Left}Shoulder", "{Left}Arm", "{Left}ForeArm", "{Left}Hand"),
                                  ("{Left}HandMiddle1", "{Left}HandMiddle2", "{Left}HandThumb1"))), {}),
    Mapping("rokoko", _sides(_rig("Hips", "Hips", ("{Left}Thigh", "{Left}Shin", "{Left}Foot", "{Left}Toe"),
                                  ("Spine1", "Spine2", ("Spine4")), ("Neck", "Neck", "Head"),
                                  ("{Left}Shoulder", "{Left}Arm", "{Left}ForeArm", "{Left}Hand"),
                                  ("{Left}Finger3Proximal", "{Left}Finger3Medial", "{Left}Finger1Metacarpal"))), {}),
    Mapping("biped", _sides(_biped("Spine"), **_BIPED), {}),
    Mapping("biped-pelvis", _sides(_biped("Pelvis"), **_BIPED), {}),
    Mapping("makehuman", _sides(_rig("root", "pelvis.{L}", ("upperleg01.{L}", "lowerleg01.{L}", "foot.{L}", "toe3-1.{L}"),
                                     ("spine05", "spine03", "spine01"), ("neck01", "neck02", "head"),
                                     ("clavicle.{L}", "upperarm01.{L}", "lowerarm01.{L}", "wrist.{L}"),
                                     ("metacarpal2.{L}", "finger3-1.{L}", "finger1-1.{L}"))), {}),
    Mapping("unreal", _sides(_rig("pelvis", "pelvis", ("thigh_{l}", "calf_{l}", "foot_{l}", "ball_{l}"),
                                  ("spine_01", "spine_02", "spine_03"), ("neck_01", "neck_01", "head"),
                                  ("clavicle_{l}", "upperarm_{l}", "lowerarm_{l}", "hand_{l}"),
                                  ("middle_01_{l}", "middle_02_{l}", "thumb_01_{l}"))), {}),
    Mapping("rigify", _sides(_rig("{d}spine", "{d}spine", ("{d}thigh.{L}", "{d}shin.{L}", "{d}foot.{L}", "{d}toe.{L}"),
                                  ("{d}spine.001", "{d}spine.002", "{d}spine.003"),
                                  ("{d}spine.004", "{d}spine.005", "{d}spine.006"),
                                  ("{d}shoulder.{L}", "{d}upper_arm.{L}", "{d}forearm.{L}", "{d}hand.{L}"),
                                  ("{d}palm.02.{L}", "{d}f_middle.01.{L}", "{d}thumb.01.{L}")), d=("", "DEF-")), {}),
    Mapping("humanoid", _sides(_rig("Hips", "Hips", ("{Left}UpperLeg", "{Left}LowerLeg", "{Left}Foot", "{Left}Toes"),
                                    ("Spine", "Chest", ("UpperChest", "Chest")), ("Neck", "Neck", "Head"),
                                    ("{Left}Shoulder", "{Left}UpperArm", "{Left}LowerArm", "{Left}Hand"),
                                    ("{Left}MiddleProximal", "{Left}MiddleIntermediate", "{Left}ThumbProximal"))), {}),
    Mapping("vroid", _sides(_rig("J_Bip_C_Hips", "J_Bip_C_Hips", tuple(f"J_Bip_{{L}}_{n}" for n in ("UpperLeg", "LowerLeg", "Foot", "ToeBase")),
                                 ("J_Bip_C_Spine", "J_Bip_C_Chest", "J_Bip_C_UpperChest"),
                                 ("J_Bip_C_Neck", "J_Bip_C_Neck", "J_Bip_C_Head"),
                                 tuple(f"J_Bip_{{L}}_{n}" for n in ("Shoulder", "UpperArm", "LowerArm", "Hand")),
                                 ("J_Bip_{L}_Middle1", "J_Bip_{L}_Middle2", "J_Bip_{L}_Thumb1"))), {}),
    Mapping("cc-base", _sides(_rig("CC_Base_Hip", "CC_Base_Pelvis",
                                   tuple(f"CC_Base_{{L}}_{n}" for n in ("Thigh", "Calf", "Foot", "ToeBase")),
                                   ("CC_Base_Waist", "CC_Base_Spine01", "CC_Base_Spine02"),
                                   ("CC_Base_NeckTwist01", "CC_Base_NeckTwist02", "CC_Base_Head"),
                                   tuple(f"CC_Base_{{L}}_{n}" for n in ("Clavicle", "Upperarm", "Forearm", "Hand")),
                                   ("CC_Base_{L}_Mid1", "CC_Base_{L}_Mid2", "CC_Base_{L}_Thumb1"))),
            _sides({"ltoes": "CC_Base_{L}_MidToe1"})),  # the toe base has five toes: end at the middle one
)}
AUTO = "auto"
"""The name of the automatic mapping (:mod:`smofinder.kinematics.automap`), found anew each time a file is read."""


MAX_MAPPING_BYTES = 256 * 1024
MAX_MAPPING_NESTING = 8
"""The largest mapping file (bytes), and the deepest nesting of its tables, arrays and dotted keys
(a mapping needs 2: ``[ends]``, a list of names), checked before the file is parsed."""


def _nesting(text: str, toml: bool) -> tuple[int, int]:
    """The deepest nesting of ``[``/``{`` in ``text`` and its line (1-based), strings
    skipped; in TOML, ``#`` comments skipped and a dotted key's parts counting as levels."""
    deepest, where, depth, dots, line = 0, 1, 0, 0, 1
    k, n = 0, len(text)
    while k < n:
        ch = text[k]
        if ch in "\"'":
            quote = text[k:k + 3] if text[k:k + 3] in ('"""', "'''") else ch
            k += len(quote)
            while k < n and not text.startswith(quote, k):
                line += text[k] == "\n"
                k += 2 if text[k] == "\\" and quote[0] == '"' else 1
            k += len(quote)
            continue
        if ch == "#" and toml:
            k = text.find("\n", k)
            k = n if k < 0 else k
            continue
        if ch == "\n":
            line, dots = line + 1, 0
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth = max(depth - 1, 0)
        elif ch == "." and toml:
            dots += 1
        if depth + dots > deepest:
            deepest, where = depth + dots, line
        k += 1
    return deepest, where


def load_mapping(path: str | Path) -> Mapping:
    """Read a user's mapping file (JSON, or TOML for ``.toml``; see the module docstring), of at most
    :data:`MAX_MAPPING_BYTES` and nested at most :data:`MAX_MAPPING_NESTING` deep."""
    path = str(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_MAPPING_BYTES + 1)
        if len(raw) > MAX_MAPPING_BYTES:
            raise FormatError(path, None, f"a mapping file of over {MAX_MAPPING_BYTES:,} bytes (not a mapping)")
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise FormatError(path, None, f"cannot read mapping: {getattr(e, 'strerror', None) or e}") from None
    deepest, line = _nesting(text, path.lower().endswith(".toml"))
    if deepest > MAX_MAPPING_NESTING:
        raise FormatError(path, line, f"nested {deepest} deep (tables, arrays, dotted keys): "
                                      f"a mapping is at most {MAX_MAPPING_NESTING} deep")
    try:
        data = tomllib.loads(text) if path.lower().endswith(".toml") else json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(path, e.lineno, f"not valid JSON: {e.msg}") from None
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise FormatError(path, int(m.group(1)) if m else None, f"not valid TOML: {e}") from None
    if not isinstance(data, dict):
        raise FormatError(path, None, "a mapping is a table of canonical bone = joint name(s)")
    ends = data.pop("ends", {})
    known = ("root",) + BONES

    def names(table: dict, what: str) -> dict[str, tuple[str, ...]]:
        out = {}
        for bone, value in table.items():
            if bone not in known:
                raise FormatError(path, None, f"unknown canonical bone {bone!r} in {what} (bones: {', '.join(known)})")
            value = [value] if isinstance(value, str) else value
            if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
                raise FormatError(path, None, f"{what} {bone!r}: want a joint name or a list of joint names")
            out[bone] = tuple(value)
        return out

    if not isinstance(ends, dict):
        raise FormatError(path, None, "'ends' must be a table of canonical bone = joint name(s)")
    return Mapping(str(Path(path).resolve()), names(data, "the mapping"), names(ends, "ends"))


@dataclass(frozen=True)
class SkeletonMap:
    """A mapping resolved on one skeleton.  Per canonical bone (:data:`BONES`
    order): ``start`` joint index and ``end`` point index (-1: none),
    ``kind`` (``"bone"``, ``"zero"`` for a zero-length bone, ``"missing"``)
    and, for ``"zero"``, the substitute rest direction ``substitute``
    ``(30, 3)`` (unit; 0 when even the parents have none).  ``root`` is the
    root point's index; ``description`` the canonical skeleton with this
    skeleton's rest lengths (for the leg length of ``posH93``);
    ``normal_sign`` (±1) orients the body plane's normal as in CMU."""

    name: str
    root: int
    start: tuple[int, ...]
    end: tuple[int, ...]
    kind: tuple[str, ...]
    substitute: np.ndarray
    description: Skeleton
    normal_sign: float
    explicit_ends: tuple[str, ...] = ()
    """The bones whose end the mapping's ``ends`` named (and the skeleton has)."""
    spine: int = -1
    """The canonical point (``1 +`` bone index) whose direction from the root gives,
    with the hip line, the body plane's normal of a rig whose hips are level
    with its root (module docstring); -1: the CMU rule."""
    hips: np.ndarray | None = None
    """``(2, 3)``: where the left and right hip-joint bones end, from the root in the root
    joint's own frame, placed as CMU's (:data:`CMU_HIPS`) in the figure's standing pose: the
    points the body plane is taken through, so that it lies in every rig as in CMU's, and
    the root point of the features is put where CMU's root is from the middle of the rig's
    own hip joints (its height, its speed); ``None``: the rig's own hip joints and root."""


CMU_HIPS = np.array([[0.108, -0.117, 0.052], [-0.108, -0.117, 0.052]])
"""Where CMU's hip joints end from the root (left, right), in leg lengths along the figure's
left (from the right hip to the left), up (from the ankles to the root) and left × up:
medians over the frames of walks of three CMU subjects (02_01, 05_01, 16_15; each within
0.01).  A rig's body plane is taken through hip points placed so (:func:`_cmu_hips`): rigs put
their hip joints level with the root, below it or behind it, and the plane through the root
and the rig's own hips would tilt every angle of the feature by as much."""

CMU_LIKE = 0.06
"""Hip joints within this many leg lengths of :data:`CMU_HIPS` (every coordinate, both sides)
are CMU's shape: a rig that has them (a CMU or HDM05 take as BVH) keeps its own.  The 16 ASF
skeletons of the shared CMU and HDM05 sets, exported as BVH, lie within 0.047 (HDM_bk)."""

LEVEL_HIPS = 0.05
"""Below this ``|l × r| / (|l| |r|)`` (``l``, ``r`` the hip joints from the root, at rest)
the hips are level with the root: the normal comes from the hip line and the spine."""


def body_normal(root: np.ndarray, lhip: np.ndarray, rhip: np.ndarray, spine: np.ndarray | None = None) -> np.ndarray:
    """The body plane's normal (not unit; rows or one point each): ``(lhip − root) ×
    (rhip − root)``, or, given the ``spine`` point of a rig whose hips are level with
    its root, ``(lhip − rhip) × (root − spine)`` (module docstring)."""
    if spine is None:
        return np.cross(lhip - root, rhip - root)
    return np.cross(lhip - rhip, root - spine)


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
    smap = SkeletonMap(mapping.name, root, tuple(start[b] for b in BONES), tuple(end[b] for b in BONES),
                       tuple(kind), substitute, _description(skeleton.path, mapping.name, vectors), 1.0)
    body = rest_pose(skeleton)  # the figure at rest, rest rotations applied
    smap = replace(smap, explicit_ends=tuple(explicit), spine=_spine_point(skeleton, smap, body))
    return replace(smap, normal_sign=_normal_sign(smap, body))


def _spine_point(skeleton: "BVHSkeleton", smap: SkeletonMap, rest: np.ndarray) -> int:
    """-1 when the hips and the root make a plane at rest, else the canonical point
    of the spine that gives the normal with the hip line (module docstring)."""
    lhip, rhip = (_at(smap, b, rest) - rest[smap.root] for b in ("lhipjoint", "rhipjoint"))
    if np.linalg.norm(np.cross(lhip, rhip)) >= LEVEL_HIPS * np.linalg.norm(lhip) * np.linalg.norm(rhip):
        return -1
    line = lhip - rhip
    fits = []
    for b in ("lowerback", "upperback", "thorax"):
        s = _at(smap, b, rest) - rest[smap.root]
        if np.linalg.norm(np.cross(line, s)) >= 0.5 * np.linalg.norm(line) * np.linalg.norm(s) > 0:
            fits.append(b)  # away from the root and at least 30° off the hip line
    node = {b: smap.end[BONES.index(b)] if smap.end[BONES.index(b)] >= 0 else smap.start[BONES.index(b)] for b in fits}
    rigid = [b for b in fits if skeleton.joints[node[b]].parent == smap.root]  # turns with the root, as the hips do
    if fits:
        return 1 + BONES.index((rigid or fits)[0])
    raise MappingError(f"the hip joints ({skeleton.joints[smap.end[BONES.index('lhipjoint')]].name!r}, "
                       f"{skeleton.joints[smap.end[BONES.index('rhipjoint')]].name!r}) are level with the root "
                       "and no spine bone ends above it: the body plane is undefined", ("lhipjoint", "rhipjoint"))


def _at(smap: SkeletonMap, bone: str, pose: np.ndarray) -> np.ndarray:
    """Where ``bone`` ends in ``pose`` (``(n_nodes, 3)``; its start if it has no end)."""
    i = BONES.index(bone)
    return pose[smap.end[i] if smap.end[i] >= 0 else smap.start[i]]


def _normal_sign(smap: SkeletonMap, pose: np.ndarray) -> float:
    """−1 when the body plane's normal must be turned round (module docstring), decided in ``pose``
    (with the hip points of :func:`_with_hips` where ``smap`` has them)."""
    lhip, rhip, neck = (_at(smap, b, pose) - pose[smap.root] for b in ("lhipjoint", "rhipjoint", "upperneck"))
    if smap.hips is not None:
        lhip, rhip = pose[-2] - pose[smap.root], pose[-1] - pose[smap.root]
    spine = _at(smap, BONES[smap.spine - 1], pose) - pose[smap.root] if smap.spine >= 0 else None
    normal = body_normal(np.zeros(3), lhip, rhip, spine)
    return -1.0 if normal @ np.cross(lhip - rhip, neck) > 0 else 1.0


def _stands(smap: SkeletonMap, pose: np.ndarray) -> bool:
    """Whether ``pose`` shows the mapped figure upright: the neck above the
    root, seen from the ankles (within 45°)."""
    root = pose[smap.root]
    up = root - (_at(smap, "ltibia", pose) + _at(smap, "rtibia", pose)) / 2
    neck = _at(smap, "upperneck", pose) - root
    size = np.linalg.norm(up) * np.linalg.norm(neck)
    return bool(size > 0 and up @ neck > 0.7 * size)


def poses(skeleton: "BVHSkeleton", motion: "BVHMotion | None" = None, frames: int = 5) -> list[np.ndarray]:
    """The rest pose, then up to ``frames`` frames spread over ``motion``: points ``(n_nodes, 3)`` each."""
    out = [rest_pose(skeleton)]
    if motion is not None and motion.n_frames:
        rows = np.unique(np.linspace(0, motion.n_frames - 1, min(frames, motion.n_frames)).astype(int))
        out += list(forward(skeleton, replace(motion, values=motion.values[rows]))[1])
    return out


def _upright(skeleton: "BVHSkeleton", smap: SkeletonMap, pose_list: list[np.ndarray],
             motion: "BVHMotion | None" = None) -> SkeletonMap:
    """``smap`` with CMU's hip points (:func:`_cmu_hips`) and its body-plane normal decided
    in the first pose where the figure stands; :class:`MappingError` if it stands in none
    (a quadruped named like a biped), or if its left leg is on the body's right
    (:func:`_mirrored`: names that lie)."""
    standing = [k for k, p in enumerate(pose_list) if _stands(smap, p)]
    if not standing:
        raise MappingError(f"the {smap.name} mapping does not give an upright figure: the neck is not above the "
                           "hips in the rest pose or the frames looked at (not a humanoid?)", ())
    if _mirrored(smap, [pose_list[k] for k in standing]):
        raise MappingError(f"the {smap.name} mapping puts the left leg on the body's right (the feet and knees "
                           "say so): its names are mirrored", ())
    pose = pose_list[standing[0]]
    rotation = _pose_rotation(skeleton, motion, standing[0], smap.root)
    hips = _cmu_hips(smap, pose, rotation)
    if hips is not None:
        smap = replace(smap, hips=hips, spine=-1)
    return replace(smap, normal_sign=_normal_sign(smap, _with_hips(smap, pose[None], rotation[None])[0]))


def _pose_rotation(skeleton: "BVHSkeleton", motion: "BVHMotion | None", k: int, node: int) -> np.ndarray:
    """The world rotation ``(3, 3)`` of ``node`` in pose ``k`` of :func:`poses`."""
    if k == 0:
        if skeleton.rest is None:
            return np.eye(3)
        return forward_rows(skeleton, skeleton.rest)[0][0, node]
    rows = np.unique(np.linspace(0, motion.n_frames - 1, min(5, motion.n_frames)).astype(int))
    return forward_rows(skeleton, motion.values[rows[k - 1]])[0][0, node]


def _legs(smap: SkeletonMap, pose: np.ndarray) -> tuple[dict, dict, dict, np.ndarray, float]:
    """``(hips, knees, ankles, up, leg)`` of the figure in ``pose``: where each leg (``"l"``,
    ``"r"``) starts, bends and ends, the unit direction from the ankles to the root, and the
    left leg's length (thigh and shin)."""
    hips = {s: pose[smap.start[BONES.index(s + "femur")]] for s in "lr"}
    knees = {s: _at(smap, s + "femur", pose) for s in "lr"}
    ankles = {s: _at(smap, s + "tibia", pose) for s in "lr"}
    up = pose[smap.root] - (ankles["l"] + ankles["r"]) / 2
    leg = float(np.linalg.norm(knees["l"] - hips["l"]) + np.linalg.norm(ankles["l"] - knees["l"]))
    return hips, knees, ankles, up / max(np.linalg.norm(up), 1e-300), leg


def _cmu_hips(smap: SkeletonMap, pose: np.ndarray, root_rotation: np.ndarray) -> np.ndarray:
    """:attr:`SkeletonMap.hips`: CMU's hip points (:data:`CMU_HIPS`, from CMU's root, which is placed
    where CMU's is from the middle of the rig's own hip joints: :func:`_file_pose`) on the figure standing
    in ``pose`` (its left from the rig's hip line, its leg length from its thigh and shin), in
    the root's frame (``root_rotation``: the root joint's world rotation in ``pose``); ``None``
    where the rig's own hip joints lie within :data:`CMU_LIKE` of them."""
    root = pose[smap.root]
    hips, _, _, up, leg = _legs(smap, pose)
    left = hips["l"] - hips["r"]
    left -= (left @ up) * up
    left /= max(np.linalg.norm(left), 1e-12)
    frame = np.stack([left, up, np.cross(left, up)])  # rows: the figure's left, up and forward
    own = np.stack([_at(smap, b, pose) - root for b in HIP_ENDS]) @ frame.T / leg
    if np.abs(own - CMU_HIPS).max() <= CMU_LIKE:
        return None  # hips of CMU's shape (a CMU skeleton as BVH): its own, as the paper takes them
    return (leg * CMU_HIPS @ frame) @ root_rotation  # world offsets turned into the root's frame


def _with_hips(smap: SkeletonMap, p: np.ndarray, g_root: np.ndarray) -> np.ndarray:
    """Points ``p`` ``(n, nodes, 3)`` with the hip-joint ends of ``smap`` (if it has
    :attr:`~SkeletonMap.hips`) appended as nodes ``-2`` and ``-1``; ``g_root`` ``(n, 3, 3)``."""
    if smap.hips is None:
        return p
    extra = p[:, smap.root, None] + np.einsum("nab,kb->nka", g_root, smap.hips)
    return np.concatenate([p, extra], axis=1)


def _mirrored(smap: SkeletonMap, standing: list[np.ndarray]) -> bool:
    """Whether the body says, in any of the ``standing`` poses, that ``smap``'s left leg is on
    the right, and in none of them that it is on the left: the left is up × forward, forward
    from :func:`~smofinder.kinematics.automap.facing_cues` (2 % of the leg's length); a pose
    where the feet and the knees disagree, or neither says, says nothing."""
    said = set()
    for pose in standing:  # standing: the ankles are below the root
        hips, knees, ankles, up, length = _legs(smap, pose)
        length = length or 1.0
        toes = {s: _at(smap, s + "foot", pose) if smap.kind[BONES.index(s + "foot")] == "bone" else None for s in "lr"}
        cues = automap.facing_cues(up, [(hips[s], knees[s], ankles[s], toes[s]) for s in "lr"],
                                   0.02 * length, 0.02 * length)
        if not cues or (len(cues) == 2 and cues[0] @ cues[1] < 0):
            continue
        left = np.cross(up, cues[0])
        gap = (hips["l"] - hips["r"]) @ left
        if abs(gap) > 0.05 * length:
            said.add(gap < 0)
    return said == {True}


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
                                                      _upright(skeleton, smap, pose_list, motion))
        except MappingError as e:
            failures.append((len(e.missing) or len(BONES), m, e))
    try:
        return _unfit_user(skeleton, user, failures,
                           _upright(skeleton, resolve(skeleton, auto_mapping(skeleton, motion)), pose_list, motion))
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


def leg_length(skeleton: "BVHSkeleton") -> float:
    """Rest length of the left thigh and shin (the ``posH93`` unit); without
    a mapping, half the rest pose's extent along the skeleton's up axis."""
    if skeleton.mapping is None:
        rest = rest_positions(skeleton) @ up_rotation(skeleton.up).T
        return float(np.ptp(rest[:, 1])) / 2
    return skeleton.mapping.description.leg_length


def parse_up(up: str) -> str:
    """``"z"``, ``"+Z"``, ``"-y"`` … as one of :data:`UP_AXES`."""
    s = up.strip().lower()
    s = s if s[:1] in "+-" else "+" + s
    if s not in UP_AXES:
        raise ValueError(f"up axis must be auto or one of x, y, z, -x, -y, -z, got {up!r}")
    return s


def up_rotation(up: str) -> np.ndarray:
    """The rotation ``(3, 3)`` that turns axis ``up`` (one of :data:`UP_AXES`) into +y."""
    x, y, z = np.eye(3)
    images = {"+x": (y, -x, z), "-x": (-y, x, z), "+y": (x, y, z), "-y": (x, -y, -z),
              "+z": (x, -z, y), "-z": (x, z, -y)}[up]
    return np.array(images).T  # columns: where x, y and z go


HIP_ENDS = ("lhipjoint", "rhipjoint")


def _file_pose(skeleton: "BVHSkeleton", motion: "BVHMotion") -> tuple[np.ndarray, np.ndarray]:
    """Canonical bone directions ``(n, 30, 3)`` and points ``(n, 31, 3)`` in the file's axes."""
    m = skeleton.mapping
    g, p = forward(skeleton, motion)
    n = len(p)
    points = np.empty((n, 1 + len(BONES), 3))
    u = np.zeros((n, len(BONES), 3))
    points[:, 0] = p[:, m.root]
    if m.hips is not None:  # CMU's root: where CMU's is from the middle of the rig's own hip joints
        mid = (p[:, m.start[BONES.index("lfemur")]] + p[:, m.start[BONES.index("rfemur")]]) / 2
        points[:, 0] = mid - g[:, m.root] @ m.hips.mean(axis=0)
    for i, b in enumerate(BONES):
        parent = 0 if PARENT[b] == "root" else 1 + BONES.index(PARENT[b])
        if m.kind[i] == "missing":
            points[:, 1 + i] = points[:, parent]
            u[:, i] = u[:, parent - 1] if parent else 0.0
            continue
        s, e = m.start[i], m.end[i]
        points[:, 1 + i] = p[:, e] if e >= 0 else p[:, s]
        if m.hips is not None and b in HIP_ENDS:  # the body plane through CMU's hip points
            points[:, 1 + i] = points[:, 0] + g[:, m.root] @ m.hips[HIP_ENDS.index(b)]
        if m.kind[i] == "bone":
            d = p[:, e] - p[:, s]
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            u[:, i] = d / np.where(norm > 0, norm, 1.0)
        else:
            u[:, i] = g[:, s] @ m.substitute[i]
    return u, points


def canonical_pose(skeleton: "BVHSkeleton", motion: "BVHMotion") -> tuple[Skeleton, np.ndarray, np.ndarray, float]:
    """``(description, directions (n, 30, 3), points (n, 31, 3), normal_sign)``
    of the canonical CMU bones, turned so that y is up; raises
    :class:`MappingError` for a skeleton no mapping fits."""
    if skeleton.mapping is None:
        raise MappingError(skeleton.mapping_problem or f"{skeleton.path}: no skeleton mapping")
    u, points = _file_pose(skeleton, motion)
    turn = up_rotation(skeleton.up)
    return skeleton.mapping.description, u @ turn.T, points @ turn.T, skeleton.mapping.normal_sign


def detect_up(skeleton: "BVHSkeleton", motion: "BVHMotion", samples: int = 200) -> str:
    """The axis from the ankles to the top of the neck: in the file's rest pose where it has
    one (glTF, FBX: in the file's axes) and the figure stands in it, so that every take of a
    rig gets one axis, a take lying down included; else averaged over up to ``samples``
    frames spread over the motion (a BVH file's offsets need not face the way its frames
    do): ``"+y"``, ``"+z"`` …"""
    rest = rest_pose(skeleton)
    if skeleton.rest is not None and _stands(skeleton.mapping, rest):  # one axis for every take of a rig
        neck, left, right = (_at(skeleton.mapping, b, rest) for b in ("upperneck", "ltibia", "rtibia"))
        v = neck - (left + right) / 2
        axis = int(np.argmax(np.abs(v)))
        return ("+" if v[axis] > 0 else "-") + "xyz"[axis]
    rows = np.unique(np.linspace(0, motion.n_frames - 1, min(samples, motion.n_frames)).astype(int))
    sampled = replace(motion, values=motion.values[rows])
    _, points = _file_pose(skeleton, sampled)
    col = {b: 1 + BONES.index(b) for b in ("upperneck", "ltibia", "rtibia")}
    v = (points[:, col["upperneck"]] - (points[:, col["ltibia"]] + points[:, col["rtibia"]]) / 2).mean(axis=0)
    axis = int(np.argmax(np.abs(v)))
    return ("+" if v[axis] > 0 else "-") + "xyz"[axis]
