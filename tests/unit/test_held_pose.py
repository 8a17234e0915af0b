"""A clip that starts inside a long held pose finds its own passage through
``query_features`` (no ``source``: the search itself must reach it, the file
API's added self-match does not hide a miss).

The motion holds its first pose for :data:`HOLD` frames (a landmark far
longer than the clip's first one), then moves; the clips start a long way
into the hold.  Before the anchors along a long landmark
(:func:`smofinder.query.scoring.find_anchors`), such a clip's one anchor in
the hold stood for the hold's start and no passage of the first stage
reached its own frames.
"""
from __future__ import annotations

import numpy as np
import pytest

import smofinder
from tests.unit import synth

HOLD = 900  # frames of the held pose (7.5 s at 120 fps)
MOVE = 360  # frames of movement after it


def held_amc(kind: str, seed: int) -> str:
    """An AMC motion that holds its first pose for :data:`HOLD` frames (with a
    small tremor, as a person holding still has), then moves as :func:`synth.amc_text`."""
    text = synth.amc_text(kind, HOLD + MOVE, seed)
    head, body = text.split(":DEGREES\n")
    lines = body.splitlines()
    per = 2 + len(synth.AMC_ORDER)  # frame number, root, bones
    frames = [lines[i:i + per] for i in range(0, len(lines), per)]
    rng = np.random.default_rng(seed)
    still = frames[HOLD]
    out = []
    for i, f in enumerate(frames):
        if i < HOLD:
            f = [str(i + 1)] + [line.split()[0] + " " + " ".join(f"{float(v) + rng.normal(0, 0.05):.5f}"
                                                                 for v in line.split()[1:]) for line in still[1:]]
        out += f
    return head + ":DEGREES\n" + "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def held(tmp_path_factory):
    root = tmp_path_factory.mktemp("held-lib")
    motions = synth.write_library(root, per_type=2, seed=3)
    path = root / "01" / "01_90.amc"
    path.write_text(held_amc("wave", 7))
    shards = tmp_path_factory.mktemp("held-shards")
    report = smofinder.build_index(root, shards, jobs=1)
    assert not report.failures, report.failures
    sk = smofinder.read_asf(motions[0].skeleton)
    with smofinder.open_index(shards) as index:
        yield index, smofinder.features(sk, smofinder.read_amc(path, sk), index.feature)


@pytest.mark.parametrize("start, end", [
    (HOLD // 2, HOLD + 240),  # from inside the hold into the movement
    (HOLD // 3, HOLD // 3 + 240),  # inside the hold only: one landmark
    (HOLD - 150, HOLD + 200),  # from the hold's end
])
def test_a_clip_from_inside_a_held_pose_finds_its_own_passage(held, start, end):
    index, feats = held
    matches = index.query_features(feats[start:end], k=10)
    own = [m for m in matches if m.motion == "01_90"
           and min(m.end, end) - max(m.start - 1, start) >= (end - start) / 2]
    assert own, [(m.motion, m.start, m.end, round(m.distance, 4)) for m in matches]
    assert own[0].distance < 0.05


def test_samples_taken_row_by_row_are_the_whole_table_converted(held):
    """Samples.take (the second stage's reading) gives what converting every code at once did."""
    index, _ = held
    s = index.shards[0].samples
    motion = np.repeat(np.arange(len(s.count)), s.count)
    whole = s.offset[motion] + s.scale[motion] * s.codes  # the old conversion: every sample, float64
    rows = np.random.default_rng(0).integers(0, len(s.codes), (7, 3))
    np.testing.assert_array_equal(s.take(rows), whole[rows])
    np.testing.assert_array_equal(s.values, whole)
