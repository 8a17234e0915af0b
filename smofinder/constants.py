"""Constants shared by several layers (a leaf: imports nothing of the package).

Each number or name here is used in more than one module; a constant that
one module owns stays in that module.
"""
from __future__ import annotations

VERSION = "0.1.0"

#: Frame rate (Hz) an AMC file is read at unless told otherwise: AMC files do
#: not store it, and CMU and HDM05 record at 120 Hz.
DEFAULT_FPS = 120.0

#: The frame rate at which the query's sampling ``step`` counts frames: a
#: sequence is sampled every ``step · fps / REFERENCE_FPS`` frames, so motions
#: of different rates are compared in time, not frames.
REFERENCE_FPS = 120.0

#: The bones of the CMU / HDM05 ASF skeleton, in ASF ``:bonedata`` order: the
#: canonical skeleton the features are defined on (a BVH rig is mapped onto it).
CANONICAL_BONES = (
    "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes",
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head",
    "lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb",
    "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb")

#: The two bones that, with the root, span the body plane of ``angles28``; they
#: are not feature columns themselves.
HIP_BONES = ("lhipjoint", "rhipjoint")
