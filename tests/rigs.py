"""Faithfully built BVH files of the rigs people have (docs/rigs.md).

None of these rigs' motion data may be shipped here, so each rig is built
from its published joint names and hierarchy (where they come from is in
``SOURCES``) on one set of human proportions (cm, T-pose, facing +z, left
+x; the Blender and Unreal rigs z-up, facing -y), and is driven by a CMU
take: each rig joint copies the local rotation of the cgspeed joint of the
same body part (a change of axes for the z-up rigs), the root its
translation.  The rigs' own extras are kept: twist and helper bones, IK
bones, finger chains, end joints (``HeadTop_End``, ``Bip01_HeadNub``).

``build(rig)`` returns the BVH text; ``write(rig, folder, take=None, frames=3)``
writes it (driven by ``take``, a cgspeed BVH file, or standing still).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smofinder.formats.bvh import read_bvh_file
from smofinder.formats.gltf import zyx_degrees
from tests.oracles.gltf_writer import local_rotations

SOURCES = {
    "mixamo": "Mixamo auto-rigger exports (mixamorig: prefix), e.g. PeizhuoLi/ganimator data/Joe/*.bvh (mixamorig7:)",
    "lafan1": "Ubisoft La Forge LaFAN1 (ubisoft/ubisoft-laforge-animation-dataset, lafan1.zip; CC BY-NC-ND)",
    "biped": "3ds Max biped as in Truebones packs, e.g. PeizhuoLi/ganimator data/Elephant/idle1.bvh (Bip01_…; thighs below Spine)",
    "makehuman": "MakeHuman 'default no toes' rig (makehumancommunity/makehuman data/rigs/default_no_toes.mhskel)",
    "rokoko": "Rokoko Studio BVH export (names as in Rokoko/rokoko-studio-live-blender's retargeting lists)",
    "unreal": "Unreal Engine 4 mannequin (SK_Mannequin: root, pelvis, spine_01…03, thigh_l, calf_l, ball_l, twist and ik bones)",
    "rigify": "Blender Rigify deform bones (blender/blender-addons rigify/metarigs/human.py, DEF- prefix, .001 segments)",
    "humanoid": "Unity HumanBodyBones / VRM 0.x humanoid bone names (vrm-c/vrm-specification, camelCase)",
    "cc-base": "Reallusion Character Creator / iClone CC_Base rig as iClone exports it (RL_BoneRoot, CC_Base_Hip, "
               "CC_Base_Pelvis, twist, ShareBone and facial bones, five toes and fingers): "
               "DragonForgedTheArtist/IClone-CMU-Mocap All_BVH/subjects/002/002_01.bvh (the shared "
               "bvh/other/iclone-cmu/002_01.bvh, 101 nodes), same joints, parents and order",
}

# Proportions (cm) in the y-up frame facing +z, left +x: each body part's offset from its parent's joint.
_HIPS = 95.0


@dataclass(frozen=True)
class Part:
    """One joint of a built rig: ``name``, ``parent`` (name, "" for the root),
    ``offset`` (y-up template frame) and ``drive`` (the cgspeed joint whose
    rotation it copies; "" for none)."""

    name: str
    parent: str
    offset: tuple[float, float, float]
    drive: str = ""


def _mirror(parts: list[Part]) -> list[Part]:
    """The right side of a limb built with the right side's names: offsets mirrored, drives renamed."""
    return [Part(p.name, p.parent, (-p.offset[0], *p.offset[1:]),
                 p.drive.replace("Left", "Right").replace("LThumb", "RThumb").replace("LHip", "RHip")) for p in parts]


def _leg(name, hip_parent, hip_offset=(9.0, -6.0, 0.0), twist=False, hipjoint=False):
    """A left leg: femur, tibia, foot, toes with the rig's names (``name(part)``)."""
    parts = []
    parent = hip_parent
    if hipjoint:
        parts.append(Part(name("hipjoint"), parent, (0.0, 0.0, 0.0), "LHipJoint"))
        parent = name("hipjoint")
    parts.append(Part(name("femur"), parent, hip_offset, "LeftUpLeg"))
    prev = name("femur")
    if twist:
        parts.append(Part(name("femur2"), prev, (0.0, -21.0, 0.0)))
        prev = name("femur2")
    parts.append(Part(name("tibia"), prev, (0.0, -21.0 if twist else -42.0, 0.0), "LeftLeg"))
    prev = name("tibia")
    if twist:
        parts.append(Part(name("tibia2"), prev, (0.0, -21.0, 0.0)))
        prev = name("tibia2")
    parts.append(Part(name("foot"), prev, (0.0, -21.0 if twist else -42.0, 0.0), "LeftFoot"))
    if name("toes"):
        parts.append(Part(name("toes"), name("foot"), (0.0, -8.0, 13.0), "LeftToeBase"))
        if name("toes_end"):
            parts.append(Part(name("toes_end"), name("toes"), (0.0, 0.0, 7.0)))
    return parts


def _arm(name, chest, twist=False, fingers=("middle", "index", "thumb"), metacarpal=False):
    """A left arm: clavicle, humerus, radius, wrist and fingers."""
    parts = [Part(name("clavicle"), chest, (3.0, 10.0, 0.0), "LeftShoulder"),
             Part(name("humerus"), name("clavicle"), (14.0, 0.0, 0.0), "LeftArm")]
    prev = name("humerus")
    if twist:
        parts.append(Part(name("humerus2"), prev, (14.0, 0.0, 0.0)))
        prev = name("humerus2")
    parts.append(Part(name("radius"), prev, (14.0 if twist else 28.0, 0.0, 0.0), "LeftForeArm"))
    prev = name("radius")
    if twist:
        parts.append(Part(name("radius2"), prev, (12.5, 0.0, 0.0)))
        prev = name("radius2")
    parts.append(Part(name("wrist"), prev, (12.5 if twist else 25.0, 0.0, 0.0), "LeftHand"))
    for f in fingers:
        base = {"middle": (9.0, 0.0, 0.0), "index": (8.5, 0.0, 2.0), "thumb": (2.5, -1.0, 3.0)}[f]
        segs = {"middle": (4.5, 3.0, 2.5), "index": (4.0, 2.5, 2.0), "thumb": (3.5, 3.0, 2.5)}[f]
        prev = name("wrist")
        if metacarpal and f != "thumb":
            parts.append(Part(name(f + "0"), prev, (1.0, 0.0, base[2] / 2)))
            prev, base = name(f + "0"), (base[0] - 1.0, 0.0, base[2] / 2)
        for k, s in enumerate(segs, 1):
            off = base if k == 1 else ((s, 0.0, 0.0) if f != "thumb" else (s * 0.7, 0.0, s * 0.7))
            drive = ("LeftFingerBase" if f == "middle" and k == 1 else "LThumb" if f == "thumb" and k == 1 else "")
            parts.append(Part(name(f"{f}{k}"), prev, off, drive))
            prev = name(f"{f}{k}")
    return parts


def _body(names: dict, root: str, spine: list[str], neck: list[str], head: str, head_end: str = "",
          leg_base: str = "", leg_kw: dict | None = None, arm_kw: dict | None = None, above: list[Part] = ()) -> list[Part]:
    """A whole rig: ``root`` at the hips, the ``spine`` joints up to the chest
    (the arms hang from the last), the ``neck`` joints, the ``head``; left and
    right limbs from ``names[part]`` with ``{s}`` for the side."""
    def side(s: str):
        return lambda part: names.get(part, "").format(s=s)
    parts = list(above) + [Part(root, above[-1].name if above else "", (0.0, _HIPS, 0.0), "Hips")]
    drives = ["LowerBack", "Spine", "Spine1"]
    heights = [10.0, 11.0, 12.0] if len(spine) == 3 else [33.0 / len(spine)] * len(spine)
    prev = root
    for k, (j, h) in enumerate(zip(spine, heights)):
        parts.append(Part(j, prev, (0.0, h if k else 8.0, 0.0), drives[min(k, 2)] if len(spine) <= 3 else
                          ("Spine" if k < len(spine) - 1 else "Spine1")))
        prev = j
    chest = prev
    for k, j in enumerate(neck):
        parts.append(Part(j, prev, (0.0, 14.0 if k == 0 else 4.0, 0.0), "Neck" if k == 0 else "Neck1"))
        prev = j
    parts.append(Part(head, prev, (0.0, 10.0 if neck else 18.0, 0.0), "Head"))
    if head_end:
        parts.append(Part(head_end, head, (0.0, 18.0, 0.0)))
    for s, flip in ((names["_left"], False), (names["_right"], True)):
        limbs = _leg(side(s), leg_base or root, **(leg_kw or {})) + _arm(side(s), chest, **(arm_kw or {}))
        parts += _mirror(limbs) if flip else limbs
    return parts


def _names(template: dict, left: str, right: str) -> dict:
    return {**template, "_left": left, "_right": right}


def rig_parts(rig: str) -> tuple[list[Part], bool]:
    """The joints of a built rig and whether it is z-up."""
    if rig in ("mixamo", "lafan1"):
        p = "mixamorig:" if rig == "mixamo" else ""
        n = _names({"femur": p + "{s}UpLeg", "tibia": p + "{s}Leg", "foot": p + "{s}Foot",
                    "toes": p + ("{s}ToeBase" if rig == "mixamo" else "{s}Toe"),
                    "toes_end": p + "{s}Toe_End" if rig == "mixamo" else "",
                    "clavicle": p + "{s}Shoulder", "humerus": p + "{s}Arm", "radius": p + "{s}ForeArm",
                    "wrist": p + "{s}Hand",
                    **({f"{f}{k}": p + f"{{s}}Hand{f.title()}{k}" for f in ("middle", "index", "thumb") for k in (1, 2, 3)}
                       if rig == "mixamo" else {})}, "Left", "Right")
        return _body(n, p + "Hips", [p + "Spine", p + "Spine1", p + "Spine2"], [p + "Neck"], p + "Head",
                     p + "HeadTop_End" if rig == "mixamo" else "",
                     arm_kw={"fingers": ("middle", "index", "thumb") if rig == "mixamo" else ()}), False
    if rig == "biped":
        return _biped(), False
    if rig == "makehuman":
        n = _names({"hipjoint": "pelvis.{s}", "femur": "upperleg01.{s}", "femur2": "upperleg02.{s}", "tibia": "lowerleg01.{s}",
                    "tibia2": "lowerleg02.{s}", "foot": "foot.{s}", "clavicle": "clavicle.{s}", "humerus": "upperarm01.{s}",
                    "humerus2": "upperarm02.{s}", "radius": "lowerarm01.{s}", "radius2": "lowerarm02.{s}", "wrist": "wrist.{s}",
                    "middle0": "metacarpal2.{s}", "index0": "metacarpal1.{s}",
                    **{f"{f}{k}": f"finger{ {'thumb': 1, 'index': 2, 'middle': 3}[f]}-{k}.{{s}}"
                       for f in ("middle", "index", "thumb") for k in (1, 2, 3)}}, "L", "R")
        return _body(n, "root", ["spine05", "spine04", "spine03", "spine02", "spine01"], ["neck01", "neck02", "neck03"],
                     "head", leg_kw={"twist": True, "hipjoint": True},
                     arm_kw={"twist": True, "metacarpal": True}), False
    if rig == "rokoko":
        n = _names({"femur": "{s}Thigh", "tibia": "{s}Shin", "foot": "{s}Foot", "toes": "{s}Toe", "toes_end": "{s}Toe_End",
                    "clavicle": "{s}Shoulder", "humerus": "{s}Arm", "radius": "{s}ForeArm", "wrist": "{s}Hand",
                    "middle1": "{s}Finger3Proximal", "middle2": "{s}Finger3Medial", "middle3": "{s}Finger3Distal",
                    "index1": "{s}Finger2Proximal", "index2": "{s}Finger2Medial", "index3": "{s}Finger2Distal",
                    "thumb1": "{s}Finger1Metacarpal", "thumb2": "{s}Finger1Proximal", "thumb3": "{s}Finger1Distal"},
                   "Left", "Right")
        return _body(n, "Hips", ["Spine1", "Spine2", "Spine3", "Spine4"], ["Neck"], "Head", "Head_End"), False
    if rig == "unreal":
        return _unreal(), True
    if rig == "rigify":
        d = "DEF-"
        n = _names({"femur": d + "thigh.{s}", "femur2": d + "thigh.{s}.001", "tibia": d + "shin.{s}",
                    "tibia2": d + "shin.{s}.001", "foot": d + "foot.{s}", "toes": d + "toe.{s}",
                    "clavicle": d + "shoulder.{s}", "humerus": d + "upper_arm.{s}", "humerus2": d + "upper_arm.{s}.001",
                    "radius": d + "forearm.{s}", "radius2": d + "forearm.{s}.001", "wrist": d + "hand.{s}",
                    "middle0": d + "palm.02.{s}", "index0": d + "palm.01.{s}",
                    **{f"{f}{k}": d + {"middle": "f_middle", "index": "f_index", "thumb": "thumb"}[f] + f".0{k}.{{s}}"
                       for f in ("middle", "index", "thumb") for k in (1, 2, 3)}}, "L", "R")
        return _body(n, d + "spine", [d + "spine.001", d + "spine.002", d + "spine.003"], [d + "spine.004", d + "spine.005"],
                     d + "spine.006", leg_kw={"twist": True}, arm_kw={"twist": True, "metacarpal": True}), True
    if rig == "humanoid":
        n = _names({"femur": "{s}UpperLeg", "tibia": "{s}LowerLeg", "foot": "{s}Foot", "toes": "{s}Toes",
                    "clavicle": "{s}Shoulder", "humerus": "{s}UpperArm", "radius": "{s}LowerArm", "wrist": "{s}Hand",
                    **{f"{f}{k}": f"{{s}}{f.title()}{('Proximal', 'Intermediate', 'Distal')[k - 1]}"
                       for f in ("middle", "index", "thumb") for k in (1, 2, 3)}}, "left", "right")
        return _body(n, "hips", ["spine", "chest", "upperChest"], ["neck"], "head"), False
    if rig == "cc-base":
        return _cc_base(), False
    raise KeyError(rig)


def _biped() -> list[Part]:
    """The 3ds Max biped rig (``Bip01 L Thigh``): its head hangs from its neck, with the clavicles."""
    b = "Bip01 "
    n = _names({"femur": b + "{s} Thigh", "tibia": b + "{s} Calf", "foot": b + "{s} Foot", "toes": b + "{s} Toe0",
                "toes_end": b + "{s} Toe0Nub", "clavicle": b + "{s} Clavicle", "humerus": b + "{s} UpperArm",
                "radius": b + "{s} Forearm", "wrist": b + "{s} Hand",
                **{f"{f}{k}": b + "{s} Finger" + {"thumb": "0", "index": "1", "middle": "2"}[f] + ("" if k == 1 else str(k - 1))
                   for f in ("middle", "index", "thumb") for k in (1, 2, 3)}}, "L", "R")
    top = [Part("Bip01", "", (0.0, 0.0, 0.0))]
    parts = _body(n, b + "Pelvis", [b + "Spine", b + "Spine1", b + "Spine2"], [], b + "Neck", "", above=top,
                  leg_base=b + "Spine", leg_kw={"hip_offset": (9.0, -14.0, 0.0)})
    # the biped's head hangs from its neck, with the clavicles: rename the head joint chain
    out = []
    for q in parts:
        if q.name == b + "Neck":
            out += [Part(b + "Neck", q.parent, (0.0, 14.0, 0.0), "Neck"), Part(b + "Head", b + "Neck", (0.0, 10.0, 0.0), "Head"),
                    Part(b + "HeadNub", b + "Head", (0.0, 18.0, 0.0))]
        elif q.parent == b + "Spine2" and "Clavicle" in q.name:
            out.append(Part(q.name, b + "Neck", (q.offset[0], -4.0, 0.0), q.drive))
        else:
            out.append(q)
    return out


def _unreal() -> list[Part]:
    """The Unreal mannequin rig: twist bones beside the chain, IK bones below ``root``."""
    n = _names({"femur": "thigh_{s}", "tibia": "calf_{s}", "foot": "foot_{s}", "toes": "ball_{s}",
                "clavicle": "clavicle_{s}", "humerus": "upperarm_{s}", "radius": "lowerarm_{s}", "wrist": "hand_{s}",
                **{f"{f}{k}": f"{f}_0{k}_{{s}}" for f in ("middle", "index", "thumb") for k in (1, 2, 3)}}, "l", "r")
    parts = _body(n, "pelvis", ["spine_01", "spine_02", "spine_03"], ["neck_01"], "head",
                  above=[Part("root", "", (0.0, 0.0, 0.0))])
    extra = []
    for s, x in (("l", 1), ("r", -1)):  # twist bones beside the chain, IK bones below the root
        extra += [Part(f"thigh_twist_01_{s}", f"thigh_{s}", (0.0, -20.0, 0.0)),
                  Part(f"calf_twist_01_{s}", f"calf_{s}", (0.0, -20.0, 0.0)),
                  Part(f"upperarm_twist_01_{s}", f"upperarm_{s}", (x * 14.0, 0.0, 0.0)),
                  Part(f"lowerarm_twist_01_{s}", f"lowerarm_{s}", (x * 12.0, 0.0, 0.0))]
    extra += [Part("ik_foot_root", "root", (0.0, 0.0, 0.0)), Part("ik_foot_l", "ik_foot_root", (9.0, 8.0, 0.0)),
              Part("ik_foot_r", "ik_foot_root", (-9.0, 8.0, 0.0)), Part("ik_hand_root", "root", (0.0, 0.0, 0.0)),
              Part("ik_hand_gun", "ik_hand_root", (-70.0, 140.0, 0.0)), Part("ik_hand_r", "ik_hand_gun", (0.0, 0.0, 0.0)),
              Part("ik_hand_l", "ik_hand_gun", (140.0, 0.0, 0.0))]
    return parts + extra


def _cc_base() -> list[Part]:
    """The CC_Base rig (``SOURCES``): ``RL_BoneRoot`` above ``CC_Base_Hip``, whose
    ``CC_Base_Pelvis`` (at the hip itself) carries the thighs; twist bones start at
    their joint (``…Twist01``, no length) with ``…Twist02`` halfway down the bone;
    ``ShareBone`` helpers at the knee, elbow and toe base; ``CC_Base_FacialBone`` at
    the head joint with the jaw, tongue, teeth and eyes; five toes on the toe base."""
    c = "CC_Base_"
    n = _names({"femur": c + "{s}_Thigh", "tibia": c + "{s}_Calf", "foot": c + "{s}_Foot", "toes": c + "{s}_ToeBase",
                "clavicle": c + "{s}_Clavicle", "humerus": c + "{s}_Upperarm", "radius": c + "{s}_Forearm",
                "wrist": c + "{s}_Hand",
                **{f"{f}{k}": c + "{s}_" + {"middle": "Mid", "index": "Index", "thumb": "Thumb"}[f] + str(k)
                   for f in ("middle", "index", "thumb") for k in (1, 2, 3)}}, "L", "R")
    body = _body(n, c + "Hip", [c + "Waist", c + "Spine01", c + "Spine02"], [c + "NeckTwist01", c + "NeckTwist02"],
                 c + "Head", leg_base=c + "Pelvis", above=[Part("RL_BoneRoot", "", (0.0, 0.0, 0.0))])
    extra = [Part(c + "Pelvis", c + "Hip", (0.0, 0.0, 0.0)),
             Part(c + "FacialBone", c + "Head", (0.0, 0.0, 0.0)), Part(c + "JawRoot", c + "FacialBone", (0.0, 2.6, 1.6)),
             Part(c + "Tongue01", c + "JawRoot", (0.0, -0.9, 3.5)), Part(c + "Tongue02", c + "Tongue01", (0.0, 0.1, 1.2)),
             Part(c + "Tongue03", c + "Tongue02", (0.0, 0.1, 1.6)), Part(c + "Teeth02", c + "JawRoot", (0.0, -0.9, 3.5)),
             Part(c + "R_Eye", c + "FacialBone", (-3.3, 8.2, 8.2)), Part(c + "L_Eye", c + "FacialBone", (3.3, 8.2, 8.2)),
             Part(c + "UpperJaw", c + "FacialBone", (0.0, 6.9, 3.0)), Part(c + "Teeth01", c + "UpperJaw", (0.0, -0.2, 0.1))]
    for s, x in (("L", 1.0), ("R", -1.0)):
        toes = c + s + "_ToeBase"
        extra += [Part(c + s + "_ThighTwist01", c + s + "_Thigh", (0.0, 0.0, 0.0)),
                  Part(c + s + "_ThighTwist02", c + s + "_ThighTwist01", (0.0, -21.0, 0.0)),
                  Part(c + s + "_CalfTwist01", c + s + "_Calf", (0.0, 0.0, 0.0)),
                  Part(c + s + "_CalfTwist02", c + s + "_CalfTwist01", (0.0, -21.0, 0.0)),
                  Part(c + s + "_KneeShareBone", c + s + "_Calf", (0.0, 0.0, 0.0)),
                  Part(c + s + "_ToeBaseShareBone", c + s + "_Foot", (0.0, -8.0, 13.0)),
                  Part(c + s + "_PinkyToe1", toes, (x * 3.0, -0.5, 1.5)), Part(c + s + "_RingToe1", toes, (x * 1.5, -0.3, 2.5)),
                  Part(c + s + "_MidToe1", toes, (0.0, 0.0, 3.0)), Part(c + s + "_IndexToe1", toes, (x * -1.6, 0.0, 3.2)),
                  Part(c + s + "_BigToe1", toes, (x * -3.2, 0.0, 3.0)),
                  Part(c + s + "_UpperarmTwist01", c + s + "_Upperarm", (0.0, 0.0, 0.0)),
                  Part(c + s + "_UpperarmTwist02", c + s + "_UpperarmTwist01", (x * 14.0, 0.0, 0.0)),
                  Part(c + s + "_ForearmTwist01", c + s + "_Forearm", (0.0, 0.0, 0.0)),
                  Part(c + s + "_ForearmTwist02", c + s + "_ForearmTwist01", (x * 12.5, 0.0, 0.0)),
                  Part(c + s + "_ElbowShareBone", c + s + "_Forearm", (0.0, 0.0, 0.0))]
        for finger, segs in (("Ring", ((8.5, 0.0, -1.5), (3.0, 0.0, 0.0), (2.2, 0.0, 0.0))),  # beside the middle
                             ("Pinky", ((7.8, 0.0, -3.0), (2.5, 0.0, 0.0), (2.0, 0.0, 0.0)))):  # finger, shorter
            prev = c + s + "_Hand"
            for k, off in enumerate(segs, 1):
                extra.append(Part(c + s + f"_{finger}{k}", prev, (x * off[0], off[1], off[2])))
                prev = c + s + f"_{finger}{k}"
    # as in the file: RL_BoneRoot, CC_Base_Hip, then CC_Base_Pelvis with the legs, then the spine
    order = ["RL_BoneRoot", c + "Hip", c + "Pelvis"]
    parts = {q.name: q for q in body + extra}
    return [parts[k] for k in order] + [q for q in body + extra if q.name not in order]


RIGS = tuple(SOURCES)
_Z_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # y-up facing +z -> z-up facing -y


def build(rig: str, take: str | Path | None = None, frames: int = 3, step: int = 1) -> str:
    """The BVH text of ``rig``, driven by the first ``frames`` rows (every
    ``step``-th) of the cgspeed take ``take`` (after its T-pose row), else standing still."""
    return build_parts(*rig_parts(rig), take=take, frames=frames, step=step)


def build_parts(parts: list[Part], z_up: bool, take: str | Path | None = None, frames: int = 3, step: int = 1) -> str:
    """The BVH text of a rig given as its joints (see :func:`build`)."""
    turn = _Z_UP if z_up else np.eye(3)
    kids: dict[str, list[Part]] = {}
    for p in parts:
        kids.setdefault(p.parent, []).append(p)
    if take is not None:
        sk, m = read_bvh_file(take)
        rows = np.arange(1, m.n_frames)[::step][:frames]
        m = m.slice(0, m.n_frames)
        m.values = m.values[rows]
        rot = local_rotations(sk, m)
        index = {j.name: i for i, j in enumerate(sk.joints)}
        hips = m.values[:, :3] * 5.6  # cgspeed units to cm, about
    else:
        rot, index, hips = np.tile(np.eye(3), (frames, 1, 1, 1)), {}, np.tile([0.0, _HIPS, 0.0], (frames, 1))
    lines, values = ["HIERARCHY"], []

    def emit(p: Part, depth: int) -> None:
        pad = "  " * depth
        word = "ROOT" if depth == 0 else "JOINT"
        moves = depth == 0 or p.drive == "Hips"  # the root, and the hips below a static top node
        off = turn @ np.array(p.offset)
        lines.append(f"{pad}{word} {p.name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {off[0]:.4f} {off[1]:.4f} {off[2]:.4f}")
        lines.append(f"{pad}  CHANNELS {6 if moves else 3} " + ("Xposition Yposition Zposition " if moves else "")
                     + "Zrotation Yrotation Xrotation")
        r = rot[:, index[p.drive]] if p.drive in index else np.tile(np.eye(3), (len(hips), 1, 1))
        r = turn @ r @ turn.T
        cols = [zyx_degrees(r)]
        if moves:
            cols.insert(0, (hips @ turn.T) if p.drive else np.zeros((len(hips), 3)))
        values.append(np.concatenate(cols, axis=1))
        for c in kids.get(p.name, []):
            emit(c, depth + 1)
        if not kids.get(p.name):
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            end = turn @ (np.array(p.offset) / max(np.linalg.norm(p.offset), 1e-9) * 3.0)
            lines.append(f"{pad}    OFFSET {end[0]:.4f} {end[1]:.4f} {end[2]:.4f}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    emit(kids[""][0], 0)
    table = np.concatenate(values, axis=1)
    lines += ["MOTION", f"Frames: {len(table)}", f"Frame Time: {1 / 120 * (step if take else 1):.6f}"]
    lines += [" ".join(f"{v:.4f}" for v in row) for row in table]
    return "\n".join(lines) + "\n"


def write(rig: str, folder: str | Path, take: str | Path | None = None, frames: int = 3, step: int = 1,
          name: str | None = None) -> Path:
    """Write ``build(rig, take, frames, step)`` to ``folder/<name or rig>.bvh``."""
    path = Path(folder) / f"{name or rig}.bvh"
    path.write_text(build(rig, take, frames, step))
    return path


def chain(names: tuple[str, ...] = ("a", "b", "c"), offsets: tuple[tuple, ...] = ((0, 0, 0), (0, 1, 0), (0, 1, 0)),
          frames: int = 2) -> str:
    """A BVH text of one joint chain (three joints by default): a rig that is no
    humanoid, so that neither a shipped nor the automatic mapping fits it."""
    lines, depth = ["HIERARCHY"], 0
    for k, (n, o) in enumerate(zip(names, offsets)):
        pad = "  " * depth
        lines += [f"{pad}{'ROOT' if k == 0 else 'JOINT'} {n}", f"{pad}{{", f"{pad}  OFFSET {o[0]} {o[1]} {o[2]}",
                  f"{pad}  CHANNELS 3 Zrotation Yrotation Xrotation"]
        depth += 1
    lines += ["  " * depth + "End Site { OFFSET 0 1 0 }"] + ["  " * d + "}" for d in range(depth - 1, -1, -1)]
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.1"] + [" ".join(["0"] * 3 * len(names))] * frames
    return "\n".join(lines) + "\n"

