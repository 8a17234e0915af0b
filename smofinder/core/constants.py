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

# --- names and defaults the command line offers before anything heavy is imported ---------------

#: Frames at REFERENCE_FPS between two of a motion's frame samples that a shard
#: stores for the query's second stage (:mod:`smofinder.query.refine`); not the
#: query's first-stage step (``QuerySettings.step``, 6), which samples the clip.
SAMPLE_STEP = 8

#: Feature kinds (:mod:`smofinder.feature`); the default of a new index; its δ by feature
#: (SPEC §5): angles28 in radians (weighted); angles28vel adds velocities in leg lengths
#: per second (weighted a tenth as much), angles28up to those the posture columns
#: (radians and leg lengths), measured best on HDM05 and CMU together
#: (docs/method.md, bench/RESULTS.md); posH93 counts in leg lengths, and 0.05 measured
#: better there on HDM05 and CMU alike; posH93rel shares its units.
FEATURE_KINDS = ("angles28up", "angles28vel", "angles28", "posH93", "posH93rel")
DEFAULT_FEATURE = "angles28up"
FEATURE_REVISION = 5
"""How features are computed beyond their kind's columns and weights: 5 carries locomotion held
in place at the mean slide of the planted ankle over the frames around (a game's run cycle,
whose feet are both off the ground at times, at its runner's steady speed; feature/positions.py,
IN_PLACE_WINDOW), where 4 carried it frame by frame; 4 reads an automatically
mapped rig more alike in every pose (kinematics/automap.py): both legs' thighs and ankles at the
same joint (read in a frame with one thigh swung out, that leg's thigh started at its knee), the
arms' sides from the hips' line, and a rig with no upright rest pose in the frames that agree;
3 carries locomotion
exported in place wherever the lower ankle slides back under a root that lags it, and
soft-limits ``angles28up``'s velocities (feature/positions.py, heading_velocities); 2 took a
BVH, glTF or FBX rig's body plane through CMU's hip points (kinematics/bodycheck.py, CMU_HIPS),
ended a head at its ``HeadTop_End`` and carried locomotion in place only under a root that
stood still; 1 (shards without the attribute) did none of these.
An index keeps its revision."""
FEATURE_DELTAS = {"angles28up": 0.25, "angles28vel": 0.25, "angles28": 0.1, "posH93": 0.05, "posH93rel": 0.05}
#: What DTW adds for each horizontal or vertical step (:mod:`smofinder.query.dtw`), by feature, in
#: the units of its weighted frame distance: a passage pays for the frames it holds while the
#: clip moves on, and the other way round (measured on HDM05 and CMU: docs/method.md).
WARP_PENALTIES = {"angles28up": 0.2, "angles28vel": 0.15, "angles28": 0.15, "posH93": 0.08, "posH93rel": 0.06}

#: How the query path scores passages (:mod:`smofinder.query.dtw`).
DTW_KINDS = ("exact", "banded", "fastdtw")

#: What to do with row 1 of a BVH file (:func:`smofinder.motions.load.read_bvh`).
TPOSE_CHOICES = ("auto", "keep", "drop")

#: Where parallel work runs (:mod:`smofinder.core.backend`), and the environment variables that choose it.
BACKENDS = ("loky", "threading", "dask")
ENV_BACKEND = "SMOFINDER_BACKEND"
ENV_SCHEDULER = "SMOFINDER_SCHEDULER"

#: How a rendered result follows the clip (:func:`smofinder.render.render_matches`).
ALIGNMENTS = ("linear", "dtw")

DEFAULT_GRACE = 3600.0  # seconds a retired shard file is kept for readers
# landmarks a new shard is filled up to: on a 2.5M-landmark index, 250k rather than 100k
# opened in 0.43 s instead of 0.58 s and answered warm queries in 105 ms instead of 160 ms
# (2026-12-17, docs/lifecycle.md); a reindex then rewrites at most 125k landmarks of small shards
DEFAULT_SHARD_LANDMARKS = 250_000
