"""Small, valid, synthetic motion files for the unit tests (no shared data sets).

* :func:`write_asf` writes a CMU-style ASF skeleton: the 30 bones of a CMU
  ASF (``lhipjoint`` … ``rthumb``) with the rest directions, lengths, axes
  and dofs of CMU subject 16, rounded.
* :func:`write_amc` writes an AMC motion of that skeleton whose joint angles
  are smooth sinusoids: one of a few motion *types* (:data:`MOTION_TYPES`),
  which differ in frequency, amplitude and the joints that move, varied per
  motion by a seeded numpy RNG (amplitudes, frequency, phase, offsets).
* :func:`write_library` writes a folder of such motions, ``per_type`` of
  each type, in the CMU layout (``<subject>/<subject>.asf`` beside
  ``<subject>_NN.amc``).
* :func:`write_bvh` writes a BVH file with the joint names of the cgspeed
  Motionbuilder-friendly conversions of CMU (the shipped ``cgspeed-mb``
  mapping), y up, 120 fps, optionally with a T-pose row 1 as those files have.

Everything is deterministic given the seed.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

FPS = 120.0

# name, direction, length, axis (deg, XYZ), dof — as in a CMU ASF (subject 16), rounded
BONES: tuple[tuple[str, tuple[float, float, float], float, tuple[float, float, float], tuple[str, ...]], ...] = (
    ("lhipjoint", (0.635348, -0.713158, 0.296208), 2.47672, (0, 0, 0), ()),
    ("lfemur", (0.34202, -0.939693, 0), 7.03469, (0, 0, 20), ("rx", "ry", "rz")),
    ("ltibia", (0.34202, -0.939693, 0), 7.78223, (0, 0, 20), ("rx",)),
    ("lfoot", (0.0943956, -0.25935, 0.961159), 2.21094, (-90, 0, 20), ("rx", "rz")),
    ("ltoes", (0, 0, 1), 1.10557, (-90, 0, 20), ("rx",)),
    ("rhipjoint", (-0.615332, -0.727972, 0.302361), 2.42632, (0, 0, 0), ()),
    ("rfemur", (-0.34202, -0.939693, 0), 7.12424, (0, 0, -20), ("rx", "ry", "rz")),
    ("rtibia", (-0.34202, -0.939693, 0), 7.68841, (0, 0, -20), ("rx",)),
    ("rfoot", (-0.110037, -0.302326, 0.946832), 2.3432, (-90, 0, -20), ("rx", "rz")),
    ("rtoes", (0, 0, 1), 1.16452, (-90, 0, -20), ("rx",)),
    ("lowerback", (-0.000160986, 0.992898, -0.118971), 2.13918, (0, 0, 0), ("rx", "ry", "rz")),
    ("upperback", (0.0260828, 0.99954, -0.015469), 2.14478, (0, 0, 0), ("rx", "ry", "rz")),
    ("thorax", (0.0259839, 0.99887, 0.0397948), 2.17484, (0, 0, 0), ("rx", "ry", "rz")),
    ("lowerneck", (-0.059672, 0.98735, 0.1469), 1.6481, (0, 0, 0), ("rx", "ry", "rz")),
    ("upperneck", (0.0646048, 0.988755, -0.134867), 1.67929, (0, 0, 0), ("rx", "ry", "rz")),
    ("head", (0.0260009, 0.997706, -0.0625036), 1.68654, (0, 0, 0), ("rx", "ry", "rz")),
    ("lclavicle", (0.952978, 0.229907, -0.197421), 3.45347, (0, 0, 0), ("ry", "rz")),
    ("lhumerus", (1, 0, 0), 5.1531, (180, -30, -90), ("rx", "ry", "rz")),
    ("lradius", (1, 0, 0), 3.75138, (180, -30, -90), ("rx",)),
    ("lwrist", (1, 0, 0), 1.87569, (0, 90, 90), ("ry",)),
    ("lhand", (1, 0, 0), 0.529172, (0, 90, 90), ("rx", "rz")),
    ("lfingers", (1, 0, 0), 0.426632, (0, 90, 90), ("rx",)),
    ("lthumb", (0.707107, 0, 0.707107), 0.612561, (-90, 45, 0), ("rx", "rz")),
    ("rclavicle", (-0.936448, 0.323765, -0.135063), 3.28277, (0, 0, 0), ("ry", "rz")),
    ("rhumerus", (-1, 0, 0), 5.29613, (180, 30, 90), ("rx", "ry", "rz")),
    ("rradius", (-1, 0, 0), 3.76144, (180, 30, 90), ("rx",)),
    ("rwrist", (-1, 0, 0), 1.88072, (0, -90, -90), ("ry",)),
    ("rhand", (-1, 0, 0), 0.747318, (0, -90, -90), ("rx", "rz")),
    ("rfingers", (-1, 0, 0), 0.602507, (0, -90, -90), ("rx",)),
    ("rthumb", (-0.707107, 0, 0.707107), 0.865083, (-90, -45, 0), ("rx", "rz")),
)
BONE_NAMES = tuple(b[0] for b in BONES)
HIERARCHY = (
    ("root", ("lhipjoint", "rhipjoint", "lowerback")),
    ("lhipjoint", ("lfemur",)), ("lfemur", ("ltibia",)), ("ltibia", ("lfoot",)), ("lfoot", ("ltoes",)),
    ("rhipjoint", ("rfemur",)), ("rfemur", ("rtibia",)), ("rtibia", ("rfoot",)), ("rfoot", ("rtoes",)),
    ("lowerback", ("upperback",)), ("upperback", ("thorax",)),
    ("thorax", ("lowerneck", "lclavicle", "rclavicle")), ("lowerneck", ("upperneck",)), ("upperneck", ("head",)),
    ("lclavicle", ("lhumerus",)), ("lhumerus", ("lradius",)), ("lradius", ("lwrist",)),
    ("lwrist", ("lhand", "lthumb")), ("lhand", ("lfingers",)),
    ("rclavicle", ("rhumerus",)), ("rhumerus", ("rradius",)), ("rradius", ("rwrist",)),
    ("rwrist", ("rhand", "rthumb")), ("rhand", ("rfingers",)),
)
ROOT_ORDER = ("tx", "ty", "tz", "rx", "ry", "rz")
# the order of the lines of a CMU AMC frame
AMC_ORDER = ("lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head",
             "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb",
             "lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb",
             "rfemur", "rtibia", "rfoot", "rtoes", "lfemur", "ltibia", "lfoot", "ltoes")


# ---------------------------------------------------------------------------------------------- skeleton

def asf_text(name: str = "synthetic", scale: float = 1.0) -> str:
    """The text of a CMU-style ASF file (``scale`` multiplies every bone length)."""
    out = ["# synthetic CMU-style skeleton (SMoFinder unit tests)", ":version 1.10", f":name {name}",
           ":units", "  mass 1.0", "  length 0.45", "  angle deg", ":documentation", "   synthetic",
           ":root", "   order TX TY TZ RX RY RZ", "   axis XYZ", "   position 0 0 0", "   orientation 0 0 0",
           ":bonedata"]
    for i, (bone, direction, length, axis, dof) in enumerate(BONES, 1):
        out += ["  begin", f"     id {i}", f"     name {bone}",
                "     direction " + " ".join(f"{v:g}" for v in direction),
                f"     length {length * scale:g}",
                "     axis " + " ".join(f"{v:g}" for v in axis) + "  XYZ"]
        if dof:
            out.append("    dof " + " ".join(dof))
            out.append("    limits " + "\n           ".join("(-180.0 180.0)" for _ in dof))
        out.append("  end")
    out += [":hierarchy", "  begin"]
    out += [f"    {parent} {' '.join(kids)}" for parent, kids in HIERARCHY]
    out += ["  end", ""]
    return "\n".join(out)


def write_asf(path: str | Path, scale: float = 1.0) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(asf_text(path.stem, scale))
    return path


# ----------------------------------------------------------------------------------------------- motions

@dataclass(frozen=True)
class MotionType:
    """A kind of movement: ``freq`` (Hz) and, per ``bone.dof`` channel,
    ``(offset, amplitude, phase)`` in degrees, degrees and cycles.  Channels
    not listed hold ``rest`` offsets with a slow, small wander."""

    name: str
    freq: float
    channels: dict[str, tuple[float, float, float]]


_ARMS_DOWN = {"lhumerus.rz": (80.0, 0.0, 0.0), "rhumerus.rz": (-80.0, 0.0, 0.0)}
MOTION_TYPES: dict[str, MotionType] = {t.name: t for t in (
    MotionType("walk", 1.0, {
        **_ARMS_DOWN,
        "lfemur.rx": (-10, 25, 0.0), "rfemur.rx": (-10, 25, 0.5),
        "ltibia.rx": (20, 20, 0.25), "rtibia.rx": (20, 20, 0.75),
        "lhumerus.rx": (0, 20, 0.5), "rhumerus.rx": (0, 20, 0.0),
        "lradius.rx": (20, 8, 0.5), "rradius.rx": (20, 8, 0.0),
    }),
    MotionType("run", 1.6, {
        **_ARMS_DOWN,
        "lfemur.rx": (-25, 40, 0.0), "rfemur.rx": (-25, 40, 0.5),
        "ltibia.rx": (55, 40, 0.25), "rtibia.rx": (55, 40, 0.75),
        "lhumerus.rx": (-10, 35, 0.5), "rhumerus.rx": (-10, 35, 0.0),
        "lradius.rx": (80, 15, 0.5), "rradius.rx": (80, 15, 0.0),
        "lowerback.rx": (12, 4, 0.0),
    }),
    MotionType("wave", 1.3, {
        "lhumerus.rz": (80.0, 0.0, 0.0), "rhumerus.rz": (30.0, 10.0, 0.25),
        "rhumerus.rx": (-60, 10, 0.0), "rradius.rx": (70, 40, 0.0),
        "rwrist.ry": (-30, 20, 0.3),
        "lfemur.rx": (-3, 3, 0.0), "rfemur.rx": (-3, 3, 0.5),
    }),
    MotionType("squat", 0.45, {
        **_ARMS_DOWN,
        "lfemur.rx": (-45, 40, 0.0), "rfemur.rx": (-45, 40, 0.0),
        "ltibia.rx": (50, 45, 0.5), "rtibia.rx": (50, 45, 0.5),
        "lowerback.rx": (15, 12, 0.0), "lhumerus.rx": (-30, 30, 0.0), "rhumerus.rx": (-30, 30, 0.0),
    }),
)}


def joint_angles(kind: str, n_frames: int, seed: int, fps: float = FPS) -> dict[str, np.ndarray]:
    """Degrees per ``bone.dof`` channel, ``(n_frames,)`` each, for every dof of :data:`BONES`:
    the type's sinusoids, varied by the seed (amplitude ±10 %, frequency ±5 %, phase, offsets)."""
    t_type = MOTION_TYPES[kind]
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    freq = t_type.freq * rng.uniform(0.95, 1.05)
    phase0 = rng.uniform(0, 1)
    out = {}
    for bone, _, _, _, dofs in BONES:
        for d in dofs:
            key = f"{bone}.{d}"
            jitter = rng.normal(0, 2.0)
            wander = rng.uniform(0.5, 2.0) * np.sin(2 * np.pi * (0.2 * t + rng.uniform(0, 1)))
            if key in t_type.channels:
                offset, amp, phase = t_type.channels[key]
                amp *= rng.uniform(0.9, 1.1)
                out[key] = offset + jitter + amp * np.sin(2 * np.pi * (freq * t + phase + phase0)) + wander
            else:
                out[key] = jitter + wander
    return out


def amc_text(kind: str, n_frames: int, seed: int, fps: float = FPS) -> str:
    """The text of an AMC motion of :func:`write_asf`'s skeleton (degrees)."""
    a = joint_angles(kind, n_frames, seed, fps)
    rng = np.random.default_rng(seed + 10_000)
    t = np.arange(n_frames) / fps
    speed = {"walk": 12.0, "run": 30.0}.get(kind, 0.0)
    heading = rng.uniform(-180, 180)
    root = np.stack([
        np.full(n_frames, rng.uniform(-5, 5)) + speed * t * np.sin(np.radians(heading)),
        17.0 + 0.3 * np.sin(2 * np.pi * 2 * MOTION_TYPES[kind].freq * t),
        np.full(n_frames, rng.uniform(-5, 5)) + speed * t * np.cos(np.radians(heading)),
        2.0 * np.sin(2 * np.pi * 0.3 * t) + 1.0,
        heading + 3.0 * np.sin(2 * np.pi * 0.25 * t),
        1.5 * np.sin(2 * np.pi * 0.4 * t) - 0.5,
    ], axis=1)
    dofs = dict((b[0], b[4]) for b in BONES)
    lines = ["#!OML:ASF synthetic", ":FULLY-SPECIFIED", ":DEGREES"]
    for i in range(n_frames):
        lines.append(str(i + 1))
        lines.append("root " + " ".join(f"{v:.5f}" for v in root[i]))
        for bone in AMC_ORDER:
            lines.append(bone + " " + " ".join(f"{a[f'{bone}.{d}'][i]:.5f}" for d in dofs[bone]))
    return "\n".join(lines) + "\n"


def write_amc(path: str | Path, kind: str, n_frames: int, seed: int) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(amc_text(kind, n_frames, seed))
    return path


@dataclass(frozen=True)
class SynthMotion:
    path: Path
    skeleton: Path
    kind: str
    n_frames: int
    seed: int

    @property
    def name(self) -> str:
        return self.path.stem


def write_library(root: str | Path, per_type: int = 3, seed: int = 0, subject: str = "01",
                  kinds: tuple[str, ...] = tuple(MOTION_TYPES), frames: tuple[int, int] = (240, 420),
                  first: int = 1) -> list[SynthMotion]:
    """``per_type`` motions of each of ``kinds`` in ``root/<subject>/``
    (``<subject>.asf`` and ``<subject>_NN.amc``, NN from ``first``), lengths
    drawn from ``frames`` (inclusive)."""
    rng = np.random.default_rng(seed)
    folder = Path(root) / subject
    asf = write_asf(folder / f"{subject}.asf")
    out, number = [], first
    for rep in range(per_type):
        for kind in kinds:
            n = int(rng.integers(frames[0], frames[1] + 1))
            s = int(rng.integers(0, 2**31))
            out.append(SynthMotion(write_amc(folder / f"{subject}_{number:02d}.amc", kind, n, s), asf, kind, n, s))
            number += 1
    return out


# ---------------------------------------------------------------------------------------------------- BVH

# cgspeed Motionbuilder-friendly joint -> (parent joint, the CMU bone whose rest vector is its offset,
# the CMU bone whose dofs drive its rotation).  A None offset bone: offset 0.
_BVH_JOINTS = (
    ("Hips", None, None, None),
    ("LHipJoint", "Hips", None, None),
    ("LeftUpLeg", "LHipJoint", "lhipjoint", "lfemur"),
    ("LeftLeg", "LeftUpLeg", "lfemur", "ltibia"),
    ("LeftFoot", "LeftLeg", "ltibia", "lfoot"),
    ("LeftToeBase", "LeftFoot", "lfoot", "ltoes"),
    ("RHipJoint", "Hips", None, None),
    ("RightUpLeg", "RHipJoint", "rhipjoint", "rfemur"),
    ("RightLeg", "RightUpLeg", "rfemur", "rtibia"),
    ("RightFoot", "RightLeg", "rtibia", "rfoot"),
    ("RightToeBase", "RightFoot", "rfoot", "rtoes"),
    ("LowerBack", "Hips", None, "lowerback"),
    ("Spine", "LowerBack", "lowerback", "upperback"),
    ("Spine1", "Spine", "upperback", "thorax"),
    ("Neck", "Spine1", "thorax", "lowerneck"),
    ("Neck1", "Neck", "lowerneck", "upperneck"),
    ("Head", "Neck1", "upperneck", "head"),
    ("LeftShoulder", "Spine1", "thorax", "lclavicle"),
    ("LeftArm", "LeftShoulder", "lclavicle", "lhumerus"),
    ("LeftForeArm", "LeftArm", "lhumerus", "lradius"),
    ("LeftHand", "LeftForeArm", "lradius", "lwrist"),
    ("LeftFingerBase", "LeftHand", "lwrist", "lhand"),
    ("LeftHandIndex1", "LeftFingerBase", "lhand", "lfingers"),
    ("LThumb", "LeftHand", "lwrist", "lthumb"),
    ("RightShoulder", "Spine1", "thorax", "rclavicle"),
    ("RightArm", "RightShoulder", "rclavicle", "rhumerus"),
    ("RightForeArm", "RightArm", "rhumerus", "rradius"),
    ("RightHand", "RightForeArm", "rradius", "rwrist"),
    ("RightFingerBase", "RightHand", "rwrist", "rhand"),
    ("RightHandIndex1", "RightFingerBase", "rhand", "rfingers"),
    ("RThumb", "RightHand", "rwrist", "rthumb"),
)
# End Sites: joint -> the CMU bone whose rest vector is the End Site's offset
_BVH_ENDS = {"LeftToeBase": "ltoes", "RightToeBase": "rtoes", "Head": "head",
             "LeftHandIndex1": "lfingers", "LThumb": "lthumb", "RightHandIndex1": "rfingers", "RThumb": "rthumb"}
BVH_JOINT_NAMES = tuple(j[0] for j in _BVH_JOINTS)
# a BVH joint's own rotation, per motion type, from the type's ASF channels (arms hang at ±70° about z)
_BVH_ARMS = {"LeftArm": -70.0, "RightArm": 70.0}


def _rest_vector(bone: str | None, scale: float) -> np.ndarray:
    if bone is None:
        return np.zeros(3)
    _, direction, length, _, _ = BONES[BONE_NAMES.index(bone)]
    return np.asarray(direction, dtype=float) * length * scale


def bvh_text(kind: str, n_frames: int, seed: int, tpose: bool = False, scale: float = 2.0,
             frame_time: str = "0.0083333") -> str:
    """The text of a BVH file (cgspeed-mb joint names, y up); with ``tpose``
    a row 1 of zero rotations is written before the ``n_frames`` rows."""
    children: dict[str, list[str]] = {}
    for name, parent, _, _ in _BVH_JOINTS[1:]:
        children.setdefault(parent, []).append(name)
    offsets = {name: _rest_vector(off, scale) for name, _, off, _ in _BVH_JOINTS}
    out = ["HIERARCHY"]

    def emit(name: str, depth: int) -> None:
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET " + " ".join(f"{v:.6f}" for v in offsets[name]))
        if depth == 0:
            out.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
        else:
            out.append(f"{pad}\tCHANNELS 3 Zrotation Yrotation Xrotation")
        for child in children.get(name, []):
            emit(child, depth + 1)
        if name in _BVH_ENDS:
            out.extend([f"{pad}\tEnd Site", f"{pad}\t{{",
                        f"{pad}\t\tOFFSET " + " ".join(f"{v:.6f}" for v in _rest_vector(_BVH_ENDS[name], scale)),
                        f"{pad}\t}}"])
        out.append(pad + "}")

    emit("Hips", 0)
    a = joint_angles(kind, n_frames, seed)
    t = np.arange(n_frames) / FPS
    rows = []
    for i in range(n_frames):
        row = [0.0, 17.0 * scale + 0.3 * np.sin(2 * np.pi * t[i]), 0.0, 1.0, 10.0 + 3 * np.sin(t[i]), 1.0]
        for name, _, _, driver in _BVH_JOINTS[1:]:
            rz = a.get(f"{driver}.rz", np.zeros(n_frames))[i] if driver else 0.0
            ry = a.get(f"{driver}.ry", np.zeros(n_frames))[i] if driver else 0.0
            rx = a.get(f"{driver}.rx", np.zeros(n_frames))[i] if driver else 0.0
            if name in _BVH_ARMS:
                rz = _BVH_ARMS[name] + 0.2 * (rz - (80.0 if name == "LeftArm" else -80.0))
            row += [rz, ry, rx]
        rows.append(row)
    if tpose:
        rows.insert(0, [0.0, 17.0 * scale, 0.0] + [0.0] * (len(rows[0]) - 3))
    out += ["MOTION", f"Frames: {len(rows)}", f"Frame Time: {frame_time}"]
    out += [" ".join(f"{v:.4f}" for v in row) for row in rows]
    return "\n".join(out) + "\n"


def write_bvh(path: str | Path, kind: str, n_frames: int, seed: int, tpose: bool = False) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(bvh_text(kind, n_frames, seed, tpose))
    return path
