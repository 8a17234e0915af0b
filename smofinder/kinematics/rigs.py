"""The canonical CMU bones and the shipped rigs: the mappings read out of the box, a user's mapping file, a mapping resolved on one skeleton (:class:`SkeletonMap`)."""
from __future__ import annotations

import itertools
import json
import re
import string
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smofinder.core.constants import CANONICAL_BONES
from smofinder.core.errors import FormatError
from smofinder.formats.asf import Bone, Skeleton

try:
    import tomllib
except ImportError:  # Python 3.10: the same parser as a package
    import tomli as tomllib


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


SIDE = {b: b[0] if b[0] in "lr" and {"l": "r", "r": "l"}[b[0]] + b[1:] in BONES else "c" for b in BONES}
"""``"l"``, ``"r"`` or ``"c"`` per canonical bone (``lfemur`` left, ``lowerback`` centre)."""


def describe(path: str, name: str, vectors: np.ndarray) -> Skeleton:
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


CMU = describe("canonical CMU skeleton", "CMU", np.zeros((len(BONES), 3)))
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


HIP_ENDS = ("lhipjoint", "rhipjoint")
