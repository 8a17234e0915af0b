"""The query path on a small synthetic library (no shared data sets).

The synthetic counterpart of tests/test_index_query.py: twelve AMC motions
of four kinds of movement (tests/unit/synth.py), indexed into several small
shards; clips cut from them are queried back.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import smofinder
from smofinder.core.errors import QueryError
from tests.unit import synth

SHARD_LANDMARKS = 120  # the library has about 500 landmarks: several shards
SELF_MATCH_FRAMES = 4  # the second stage puts the self-match's ends within this many frames of the clip's


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> tuple[Path, list[synth.SynthMotion]]:
    root = tmp_path_factory.mktemp("synth-lib")
    return root, synth.write_library(root, per_type=3, seed=1)


@pytest.fixture(scope="module")
def motions(library) -> list[synth.SynthMotion]:
    return library[1]


@pytest.fixture(scope="module")
def index(library, tmp_path_factory):
    root, motions = library
    shards = tmp_path_factory.mktemp("synth-shards")
    report = smofinder.build_index(root, shards, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    assert not report.failures, report.failures
    assert report.motions == len(motions)
    with smofinder.open_index(shards) as idx:
        assert idx.stats()["shards"] >= 3
        yield idx


def clip_of(m: synth.SynthMotion, fraction: float = 0.5) -> tuple[int, int]:
    """A clip of about ``fraction`` of the motion (file frame numbers, 1-based, inclusive), away from its ends."""
    length = int(m.n_frames * fraction)
    start = (m.n_frames - length) // 3 + 1
    return start, start + length - 1


def overlap(a: tuple[int, int], b: tuple[int, int]) -> int:
    """Frames two inclusive frame ranges share."""
    return max(0, min(a[1], b[1]) - max(a[0], b[0]) + 1)


def check_matches(index, matches, k: int) -> None:
    """What every answer must satisfy: at most k, ranked 1.., sorted by
    distance, passages inside their motions' frames, the motion as indexed,
    no two of one motion overlapping by more than half of the shorter."""
    rows = {m["id"]: m for m in index.motions()}
    assert len(matches) <= k
    assert [m.rank for m in matches] == list(range(1, len(matches) + 1))
    distances = [m.distance for m in matches]
    assert all(np.isfinite(d) and d >= 0 for d in distances)
    assert distances == sorted(distances)
    for m in matches:
        row = rows[m.motion_id]
        assert (m.motion, m.path, m.fps) == (row["name"], row["path"], row["fps"])
        first = row["first_frame"]
        assert first <= m.start <= m.end <= first + row["n_frames"] - 1, (m, row["n_frames"])
    for i, a in enumerate(matches):
        for b in matches[i + 1:]:
            if a.motion_id == b.motion_id:
                shared = overlap((a.start, a.end), (b.start, b.end))
                assert shared <= min(a.n_frames, b.n_frames) / 2, (a, b)


@pytest.mark.parametrize("which, fraction", [(0, 0.5), (1, 0.4), (2, 0.6), (3, 0.5), (9, 0.3), (10, 0.7)])
def test_clip_finds_its_own_motion_first(index, motions, which, fraction):
    m = motions[which]
    start, end = clip_of(m, fraction)
    matches = index.query(m.path, start, end, k=10)
    check_matches(index, matches, 10)
    top = matches[0]
    assert top.motion == m.name and top.path == str(m.path.resolve())
    assert top.distance < 0.002
    shared = overlap((top.start, top.end), (start, end))
    assert shared > (end - start + 1) / 2 and shared > top.n_frames / 2, (top, start, end)
    assert abs(top.start - start) <= SELF_MATCH_FRAMES and abs(top.end - end) <= SELF_MATCH_FRAMES, (top, start, end)


def test_no_result_but_the_self_match_touches_the_clip(index, motions):
    """A cyclic motion's clip finds its own motion shifted by a cycle too; of
    its own motion's passages only the self-match may share frames with the clip."""
    for m in motions[:6]:
        start, end = clip_of(m, 0.3)
        matches = index.query(m.path, start, end, k=20)
        check_matches(index, matches, 20)
        on_clip = [x for x in matches if x.motion == m.name and overlap((x.start, x.end), (start, end))]
        assert on_clip[:1] == matches[:1] and len(on_clip) == 1, (m.name, start, end, matches)


def test_per_motion_caps_and_others_leaves_the_clip_s_motion_out(index, motions):
    m = motions[0]
    start, end = clip_of(m, 0.3)
    everything = index.query(m.path, start, end, k=20)
    assert max(sum(x.motion == y.motion for y in everything) for x in everything) > 1  # the cap has work to do
    for cap in (1, 2):
        capped = index.query(m.path, start, end, k=20, per_motion=cap)
        check_matches(index, capped, 20)
        assert max(sum(x.motion == y.motion for y in capped) for x in capped) <= cap
        assert capped[0].motion == m.name
    others = index.query(m.path, start, end, k=20, exclude_motion=True)
    assert others and all(x.motion != m.name for x in others)
    expected = [x.motion for x in everything if x.motion != m.name]
    assert [x.motion for x in others][:3] == expected[:3]  # the other motions, in the same order
    with pytest.raises(ValueError, match="per_motion"):
        index.query(m.path, start, end, per_motion=0)


def test_the_nearest_other_motion_moves_the_same_way(index, motions):
    """Four kinds of movement, three motions each: the best passage of any
    other motion is of a motion of the clip's kind."""
    kinds = {m.name: m.kind for m in motions}
    for m in motions:
        start, end = clip_of(m)
        others = [x for x in index.query(m.path, start, end, k=6) if x.motion != m.name]
        assert others, m.name
        assert kinds[others[0].motion] == m.kind, (m.name, m.kind, others[0])


def test_results_are_sorted_ranked_and_do_not_overlap(index, motions):
    for m in motions[:4]:
        start, end = clip_of(m, 0.3)
        check_matches(index, index.query(m.path, start, end, k=20), 20)


def test_k_is_respected(index, motions):
    """Up to 10 results the anchors do not depend on k, so the k best are the
    first k of the 10 best (the second stage starts each passage's search from
    the first stage's start, which k's pruning may move: the ends agree to a
    sample, 8 frames, and the distances to 1 %)."""
    m = motions[4]
    start, end = clip_of(m, 0.4)
    ten = index.query(m.path, start, end, k=10)
    assert len(ten) == 10
    for k in (1, 3, 7):
        got = index.query(m.path, start, end, k=k)
        check_matches(index, got, k)
        assert len(got) == k
        assert [x.motion_id for x in got] == [x.motion_id for x in ten[:k]]
        np.testing.assert_allclose([(x.start, x.end) for x in got], [(x.start, x.end) for x in ten[:k]], atol=8)
        np.testing.assert_allclose([x.distance for x in got], [x.distance for x in ten[:k]], rtol=1e-2)


@pytest.mark.parametrize("kind", ["exact", "banded", "fastdtw"])
def test_every_dtw_kind_finds_the_clip(index, motions, kind):
    m = motions[7]  # few anchors near its ends: FastDTW is plain Python, about 1 ms a passage
    start, end = clip_of(m, 0.3)
    matches = index.query(m.path, start, end, k=5, dtw=kind)
    check_matches(index, matches, 5)
    assert len(matches) == 5
    top = matches[0]
    assert top.motion == m.name and overlap((top.start, top.end), (start, end)) > (end - start + 1) / 2
    if kind != "exact":
        # the passage of the clip's length from each anchor (shorter only where the motion ends)
        assert top.n_frames == end - start + 1
        assert all(x.n_frames <= end - start + 1 for x in matches)
        # open-end exact DTW may choose any length, so its best is never worse
        exact = index.query(m.path, start, end, k=5)
        assert top.distance >= exact[0].distance - 1e-9


def test_unknown_dtw_kind_is_refused(index, motions):
    m = motions[0]
    with pytest.raises(ValueError, match="dtw"):
        index.query(m.path, 10, 100, dtw="nonsense")


def test_the_answer_does_not_depend_on_the_shards(index, library, motions, tmp_path):
    """The anchors are the nearest over all shards, so splitting the same
    library into more shards changes no answer."""
    root, _ = library
    finer = tmp_path / "finer"
    report = smofinder.build_index(root, finer, jobs=1, shard_landmarks=SHARD_LANDMARKS // 3)
    assert not report.failures
    with smofinder.open_index(finer) as other:
        assert other.stats()["shards"] > index.stats()["shards"]
        assert other.stats()["landmarks"] == index.stats()["landmarks"]
        # n_candidates=10: fewer anchors than landmarks, so which landmarks are the
        # nearest over all shards decides (the default, 600, takes them all here)
        cases = [(m, {}) for m in motions[::3]] + [(m, {"n_candidates": 10}) for m in motions]
        for m, settings in cases:
            start, end = clip_of(m, 0.4)
            a = index.query(m.path, start, end, k=10, **settings)
            b = other.query(m.path, start, end, k=10, **settings)
            assert a[0].motion == m.name
            # even 10 landmarks near each end of the clip give passages for several results
            assert len(a) >= 3
            assert [(x.path, x.start, x.end) for x in a] == [(x.path, x.start, x.end) for x in b], (m.name, settings)
            np.testing.assert_allclose([x.distance for x in a], [x.distance for x in b], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("where", ["first", "middle", "last"])
def test_a_one_frame_clip_is_refused_with_the_minimum(index, motions, where):
    """A clip of fewer frames than two first-stage samples and two more found its own
    frames first at only some starts (issue 33: 1 frame, 4 of 40): refused, the minimum said."""
    m = motions[6]
    frame = {"first": 1, "middle": m.n_frames // 2, "last": m.n_frames}[where]
    with pytest.raises(QueryError, match=r"a clip of 1 frame\(s\) at 120 Hz is too short: a query needs at least 8 "):
        index.query(m.path, frame, frame, k=5)


@pytest.mark.parametrize("start, end, word", [(200, 100, "reversed"), (0, 50, "outside"), (5, None, "outside"),
                                              (None, None, "outside")])
def test_bad_frame_ranges_are_one_line_value_errors(index, motions, start, end, word):
    m = motions[7]
    n = m.n_frames
    start = n + 1 if start is None else start
    end = n + 1 if end is None else end
    with pytest.raises(ValueError) as e:
        index.query(m.path, start, end)
    message = str(e.value)
    assert word in message and f"{start}:{end}" in message
    assert message.strip() and "\n" not in message


def test_query_features_answers_as_query(index, motions):
    """A clip given as its feature vectors (and where it was cut from) gets the
    answer of the clip given as file and frames."""
    m = motions[8]
    start, end = clip_of(m, 0.4)
    sk = smofinder.read_asf(m.skeleton)
    feats = smofinder.features(sk, smofinder.read_amc(m.path, sk), index.feature)[start - 1:end]
    own = index.indexed(m.path)["id"]
    a = index.query_features(feats, k=5, source=(int(own), start, end))
    b = index.query(m.path, start, end, k=5)
    assert [(x.motion_id, x.start, x.end) for x in a] == [(x.motion_id, x.start, x.end) for x in b]
    np.testing.assert_allclose([x.distance for x in a], [x.distance for x in b], rtol=1e-12)


@pytest.mark.parametrize("k", [1, 4])
def test_query_features_of_a_clip_without_motion(index, motions, k):
    """A clip that does not move is one landmark: start anchors only, each
    passage within twice the clip's length either way (60 frames: 120 at
    most, and at least half of 60 less one 8-frame sample of the second stage).  A held pose of an indexed
    motion (the stillest frame of all, its velocities set to 0) is found
    there first; a clip of all-zero angles (no body moves like that) may find
    nothing; either way at most k, well formed."""
    speed = [i for i, c in enumerate(index.spec.feature_columns) if ".v" in c]
    stillest = []
    for m in motions:
        sk = smofinder.read_asf(m.skeleton)
        feats = smofinder.features(sk, smofinder.read_amc(m.path, sk), index.feature)
        moving = np.abs(feats[:, speed]).sum(axis=1)
        stillest.append((float(moving.min()), m, feats[int(np.argmin(moving))]))
    _, m, pose = min(stillest, key=lambda s: s[0])
    pose[speed] = 0.0  # held: no velocity
    held = np.repeat(pose[None, :], 60, axis=0)
    matches = index.query_features(held, k=k)
    check_matches(index, matches, k)
    assert len(matches) == k
    assert all(22 <= x.n_frames <= 120 for x in matches), matches
    assert matches[0].motion == m.name
    zeros = index.query_features(np.zeros_like(held), k=k)
    check_matches(index, zeros, k)
    assert all(22 <= x.n_frames <= 120 for x in zeros), zeros
