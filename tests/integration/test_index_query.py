"""Building an index of the real CMU set and querying it."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import smofinder
from smofinder.core.constants import DEFAULT_FEATURE
from smofinder.feature.kinds import default_delta, default_warp_penalty
from smofinder.service import QueryError
from smofinder.formats.library import SkeletonFinder
from smofinder.index.manifest import ManifestError


def _classes(cmu: Path) -> dict[str, str]:
    return dict(line.split("\t") for line in (cmu / "classes.tsv").read_text().splitlines()[1:])


def test_index_holds_every_trial(cmu, cmu_index):
    stats = cmu_index.stats()
    assert stats["motions"] == 186 and stats["frames"] == 188758
    assert stats["shards"] > 1 and stats["delta"] == default_delta(DEFAULT_FEATURE) and stats["feature"] == DEFAULT_FEATURE
    raw = sum(p.stat().st_size for p in cmu.rglob("*.amc"))
    assert stats["bytes"] < raw / 20
    assert 8 < stats["frames"] / stats["landmarks"] < 30


SELF_MATCH_FRAMES = 16  # 4 samples at 30 Hz, 0.13 s


@pytest.mark.parametrize("trial, start, end", [("16/16_15", 100, 340), ("49/49_06", 120, 360),
                                               ("05/05_03", 1, 240), ("14/14_02", 2000, 2480)])
def test_clip_finds_its_own_motion_first(cmu, cmu_index, trial, start, end):
    matches = cmu_index.query(cmu / f"{trial}.amc", start, end, k=10)
    top = matches[0]
    assert top.motion == Path(trial).name and top.path == str((cmu / f"{trial}.amc").resolve())
    # Within a few frames: on landmarks the open far end may run on (or start
    # late) by a few 30 Hz samples where the pose is held (bench/RESULTS.md).
    assert abs(top.start - start) <= SELF_MATCH_FRAMES and abs(top.end - end) <= SELF_MATCH_FRAMES
    assert top.distance < 0.05
    assert [m.rank for m in matches] == list(range(1, len(matches) + 1))
    assert all(a.distance <= b.distance for a, b in zip(matches, matches[1:]))


def test_results_do_not_overlap_by_more_than_half(cmu, cmu_index):
    """No two results of one motion share more than half of the shorter's frames; the query
    must give such pairs to compare (it passed with none: it asserted nothing then)."""
    matches = cmu_index.query(cmu / "16/16_15.amc", 100, 340, k=40)
    pairs = [(a, b) for i, a in enumerate(matches) for b in matches[i + 1:] if a.motion == b.motion]
    assert len(pairs) >= 3, f"only {len(pairs)} pairs of results of one motion: the rule is not exercised"
    for a, b in pairs:
        overlap = min(a.end, b.end) - max(a.start, b.start) + 1
        assert overlap <= min(a.n_frames, b.n_frames) / 2, (a, b)


def test_walking_ranks_walks_above_jumps(cmu, cmu_index):
    classes = _classes(cmu)
    matches = cmu_index.query(cmu / "16/16_15.amc", 100, 340, k=10)
    others = [classes.get(m.motion) for m in matches if m.motion != "16_15"]
    assert others and others.count("walk") >= 0.8 * len(others)
    assert "jump" not in others[:5]


def test_cartwheel_finds_the_other_cartwheel(cmu, cmu_index):
    matches = cmu_index.query(cmu / "49/49_06.amc", 120, 360, k=5, epsilon=0.4)
    assert [m.motion for m in matches[:2]] == ["49_06", "49_07"]


def test_clip_from_outside_the_index(cmu, cmu_index, tmp_path):
    """A copy of a trial elsewhere, with its skeleton beside it, finds the original."""
    shutil.copy(cmu / "16" / "16_15.amc", tmp_path / "16_99.amc")
    shutil.copy(cmu / "16" / "16.asf", tmp_path / "16.asf")
    matches = cmu_index.query(tmp_path / "16_99.amc", 101, 340)
    assert matches[0].motion == "16_15" and matches[0].path == str((cmu / "16" / "16_15.amc").resolve())
    assert abs(matches[0].start - 101) <= SELF_MATCH_FRAMES and abs(matches[0].end - 340) <= SELF_MATCH_FRAMES


@pytest.mark.parametrize("kind", ["banded", "fastdtw"])
def test_clip_length_scoring_agrees_on_the_top(cmu, cmu_index, kind):
    """Banded DTW and FastDTW score passages of the clip's length from each
    anchor: the same motion comes first, at the clip's place, never cheaper
    than the open-end exact DTW, which may choose any length."""
    exact = cmu_index.query(cmu / "16/16_15.amc", 100, 340, k=5)
    other = cmu_index.query(cmu / "16/16_15.amc", 100, 340, k=5, dtw=kind)
    assert other[0].motion == exact[0].motion == "16_15"
    assert abs(other[0].start - 100) <= SELF_MATCH_FRAMES and other[0].n_frames == 241
    assert other[0].distance >= exact[0].distance - 1e-9


def test_query_errors(cmu, cmu_index, tmp_path):
    amc = cmu / "16" / "16_15.amc"
    with pytest.raises(QueryError, match="outside"):
        cmu_index.query(amc, 400, 999)
    with pytest.raises(QueryError, match="reversed"):
        cmu_index.query(amc, 300, 200)
    with pytest.raises(QueryError, match="outside"):
        cmu_index.query(amc, 0, 10)
    lone = tmp_path / "lonely.amc"
    shutil.copy(amc, lone)
    with pytest.raises(smofinder.FormatError, match="missing skeleton"):
        cmu_index.query(lone, 1, 100)
    # a skeleton with other bones than the index's
    text = (cmu / "16" / "16.asf").read_text().replace("lthumb", "lpinky")
    (tmp_path / "odd.asf").write_text(text)
    (tmp_path / "odd.amc").write_text((cmu / "16" / "16_15.amc").read_text().replace("lthumb", "lpinky"))
    with pytest.raises(QueryError, match="do not match the index"):
        cmu_index.query(tmp_path / "odd.amc", 1, 100, asf=tmp_path / "odd.asf")
    with pytest.raises(ManifestError, match="no SMoFinder index"):
        smofinder.open_index(tmp_path / "nothing-here")


def test_build_skips_bad_files_and_reports_them(cmu, tmp_path):
    lib = tmp_path / "lib"
    (lib / "16").mkdir(parents=True)
    for name in ("16.asf", "16_15.amc", "16_35.amc"):
        shutil.copy(cmu / "16" / name, lib / "16" / name)
    lines = (cmu / "16" / "16_01.amc").read_text().splitlines()
    (lib / "16" / "16_01.amc").write_text("\n".join(lines[:200]) + "\nlfemur 1 2\n")  # bad last line
    (lib / "16" / "16_02.amc").write_bytes(b"\x00\x01garbage" * 100)
    (lib / "orphan").mkdir()
    shutil.copy(cmu / "16" / "16_15.amc", lib / "orphan" / "x_01.amc")
    (lib / "16" / "16_03.amc").write_text("")
    shards = tmp_path / "shards"
    report = smofinder.build_index(lib, shards, jobs=1)
    assert report.motions == 2
    joined = "\n".join(report.failures)
    assert len(report.failures) == 4, joined
    assert f"{lib / '16' / '16_01.amc'}:201: bone 'lfemur' has 2 values" in joined
    assert "16_02.amc: binary data" in joined and "16_03.amc: empty file" in joined
    assert "x_01.amc: missing skeleton" in joined
    index = smofinder.open_index(shards)
    assert sorted(m["name"] for m in index.motions()) == ["16_15", "16_35"]


def test_hdm05_layout_pairs_skeletons_from_asf_dir(hdm05):
    finder = SkeletonFinder(None, hdm05 / "asf")
    for amc in sorted(hdm05.rglob("*.amc"))[::25]:
        actor = amc.name.split("_")[1]
        assert finder(amc).name == f"HDM_{actor}.asf"
    # without --asf-dir, the skeletons below the library folder are found too
    finder = SkeletonFinder(hdm05, None)
    amc = next(hdm05.rglob("HDM_mm_*.amc"))
    assert finder(amc).name == "HDM_mm.asf"


def test_rebuilding_replaces_the_old_shards(cmu, tmp_path):
    lib = tmp_path / "lib"
    shutil.copytree(cmu / "09", lib / "09")
    shards = tmp_path / "shards"
    smofinder.build_index(lib, shards)
    first = {s.file for s in smofinder.open_index(shards).manifest.shards}
    (lib / "09" / "09_01.amc").unlink()
    smofinder.build_index(lib, shards)
    index = smofinder.open_index(shards)
    assert not first & {s.file for s in index.manifest.shards}
    assert index.stats()["generation"] == 2 and index.stats()["motions"] == 10
    # the old files stay for readers until the grace period has passed, then a writer deletes them
    assert {r.file for r in index.manifest.retired} == first and all((shards / f).exists() for f in first)
    smofinder.build_index(lib, shards, grace=0)
    assert not any((shards / f).exists() for f in first)


def test_query_features_matches_query(cmu, cmu_index):
    feats = cmu_index.clip_features(cmu / "02" / "02_01.amc", 50, 250)
    assert feats.shape == (201, len(cmu_index.spec.feature_columns))
    own = cmu_index.indexed(cmu / "02" / "02_01.amc")["id"]
    a = cmu_index.query_features(feats, k=5, source=(int(own), 50, 250))
    b = cmu_index.query(cmu / "02" / "02_01.amc", 50, 250, k=5)
    assert [(m.motion, m.start, m.end) for m in a] == [(m.motion, m.start, m.end) for m in b]
    np.testing.assert_allclose([m.distance for m in a], [m.distance for m in b])


def test_mtree_of_a_real_shard_equals_brute_force(cmu, cmu_index):
    """The M-tree stored in a real shard answers as a scan of that shard does,
    for clip landmarks of a motion that is not in the shard, with far fewer distances."""
    from tests.oracles.naive import brute_force_knn, brute_force_range

    shard = cmu_index.shards[0]
    in_shard = set(shard.motions["name"])
    other = next(m for m in cmu_index.motions() if m["name"] not in in_shard)
    feats = cmu_index.clip_features(other["path"], 1, min(other["n_frames"], 400))
    queries = feats[::40] * np.sqrt(cmu_index.spec.weights)
    shard.tree.reset_counter()
    for q in queries:
        for k in (1, 10, 200):
            got, want = shard.tree.knn_query(q, k, max_radius=0.3), brute_force_knn(shard.scaled, q, k, 0.3)
            np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-12)
        got, want = shard.tree.range_query(q, 0.2), brute_force_range(shard.scaled, q, 0.2)
        assert got[0].tolist() == want[0].tolist()
    per_query = shard.tree.n_distances / (4 * len(queries))
    assert per_query < 0.5 * shard.n_landmarks


def test_query_path_finds_what_the_exact_reference_finds(cmu, cmu_index):
    """Recall of the query path against the exact subsequence-DTW reference of
    SPEC §7 (all frames of every motion) on seeded clips of real motions: a
    reference result is found when a returned passage of the same motion
    overlaps it by at least half of the shorter.  (bench/cmu.py measures the
    same over 50 clips: 0.764 with the warping penalty at δ 0.25 (2026-12-17 14:01), 0.764
    without it at δ 0.2; these 6 clips give 44/60 now, 50/60 at δ 0.2, whose
    index is over 1/25 of the AMC; 47/60 before the penalty.)"""
    from joblib import Parallel, delayed

    from smofinder.motions.load import load_skeleton
    from smofinder.query.reference import FrameLibrary, reference_search

    def feats(amc):
        sk = load_skeleton(amc.parent / f"{amc.parent.name}.asf")
        return smofinder.features(sk, smofinder.read_amc(amc, sk), DEFAULT_FEATURE)

    amcs = sorted(cmu.glob("*/*.amc"))
    library = FrameLibrary.from_features([a.stem for a in amcs], Parallel(n_jobs=2)(delayed(feats)(a) for a in amcs),
                                         cmu_index.spec.weights)
    rng = np.random.default_rng(11)
    found, total = 0, 0
    for i in rng.choice(len(amcs), size=6, replace=False):
        f = feats(amcs[i])
        length = min(int(rng.integers(120, 481)), len(f) - 1)
        start = int(rng.integers(0, len(f) - length))
        clip = f[start:start + length]
        exact = reference_search(library, clip, cmu_index.spec.weights, k=10,
                                 warp_penalty=default_warp_penalty(DEFAULT_FEATURE))
        approx = cmu_index.query_features(clip, k=10)
        for m in exact:
            total += 1
            found += any(x.motion == library.names[m.motion]
                         and min(x.end, m.stop) - max(x.start - 1, m.start) >= min(x.n_frames, m.stop - m.start) / 2
                         for x in approx)
    print(f"recall@10 {found}/{total}")
    assert found / total >= 0.7, (found, total)


def test_a_short_clip_finds_itself_or_is_refused(cmu, cmu_index):
    """A clip of one landmark (a held pose) of 4 frames is refused, the minimum said
    (issue 33); one of the minimum's 8 frames finds its own passage first."""
    amc = cmu / "16" / "16_15.amc"
    with pytest.raises(QueryError, match="a clip of 4 frame"):
        cmu_index.query(amc, 100, 103, k=10)
    matches = cmu_index.query(amc, 100, 107, k=10)
    assert (matches[0].motion, matches[0].start, matches[0].end) == ("16_15", 100, 107)
    assert all(a.distance <= b.distance for a, b in zip(matches, matches[1:]))


def test_scoring_by_walks_equals_passage_rows_and_open_end(cmu, cmu_index):
    """The first stage's compiled walk-and-score (``Scorer.score``) gives what
    the plain pieces give: each passage's landmark rows by ``passage_rows``,
    open-end DTW on the table (backwards for end anchors, then the passage
    found scored forwards with both ends fixed)."""
    from dataclasses import replace

    from smofinder.query.scoring import Anchors, Scorer, passage_rows
    from smofinder.query.settings import DEFAULTS

    sh = cmu_index.shards[0]
    rng = np.random.default_rng(3)
    clip = sh.scaled[rng.integers(0, sh.n_landmarks, 40)].astype(np.float64)  # 40 samples of landmark points
    rows = rng.integers(0, sh.n_landmarks, 120)
    forward = np.arange(120) < 70
    anchors = Anchors(sh.motion[rows], sh.frame[rows] + (~forward) * sh.span[rows], forward, np.zeros(120),
                      np.full(120, 4.0))
    penalty = default_warp_penalty(DEFAULT_FEATURE)
    scorer = Scorer(sh, anchors, clip, replace(DEFAULTS, warp_penalty=penalty))
    js = np.arange(120)
    for limit in (np.inf, float(np.median(scorer.score(js, np.inf)[3]))):  # early abandoning too
        part, first, last, cost = scorer.score(js, limit)
        want = {}
        start, stop = scorer.reach
        for fwd, table in ((True, scorer.table), (False, scorer.rev_table)):
            sel = js[forward == fwd]
            r, offsets = passage_rows(sh, anchors.motion[sel], start[sel], stop[sel], 4.0, not fwd)
            c, e = table.open_end(scorer.column[r - scorer.first_row], offsets, scorer.min_len, limit, penalty)
            for j, c_j, e_j in zip(sel, c, e):
                if e_j < 0:
                    continue
                length = int(np.ceil((e_j + 1) * 4.0))
                f = anchors.frame[j]
                if fwd:
                    want[j] = (f, min(int(sh.motions["n_frames"][anchors.motion[j]]), f + length), c_j)
                else:
                    lo = max(0, f - length)
                    r2, off2 = passage_rows(sh, anchors.motion[[j]], [lo], [f], 4.0)
                    fixed, _ = scorer.table.open_end(scorer.column[r2 - scorer.first_row], off2, np.diff(off2), limit,
                                                     penalty)
                    want[j] = (lo, f, fixed[0])
        got = {int(j): (int(a), int(b), float(c)) for j, a, b, c in zip(part, first, last, cost)}
        assert set(got) == set(want) and len(got) > 10
        for j in got:
            assert got[j] == (int(want[j][0]), int(want[j][1]), float(want[j][2]))


def test_scoring_on_samples_is_plain_dtw_of_the_converted_samples(cmu_index):
    """The first stage on frame samples (``SampleScorer.score``): each anchor's
    passage is the oracle's open-end DTW (tests/oracles/naive.py) of the clip,
    sampled at the samples' spacing, against every EVERY-th converted sample of its
    motion from the sample nearest the anchor (an end anchor: backwards, the
    reversed clip against the samples before it, then the passage found scored
    forwards with both ends fixed); with a limit, those that cannot beat it are left out."""
    from dataclasses import replace

    from smofinder.query.scoring import EVERY, Anchors, SampleScorer
    from smofinder.query.settings import DEFAULTS
    from tests.oracles import naive

    sh, penalty = cmu_index.shards[0], default_warp_penalty(DEFAULT_FEATURE)
    s = sh.samples
    rng = np.random.default_rng(4)
    rows = rng.integers(0, sh.n_landmarks, 16)
    forward = np.arange(16) < 10
    anchors = Anchors(sh.motion[rows], sh.frame[rows] + (~forward) * sh.span[rows], forward, np.zeros(16), np.ones(16))
    clip = np.repeat(sh.scaled[rng.integers(0, sh.n_landmarks, 40)].astype(np.float64), 6, axis=0)  # 240 frames
    scorer = SampleScorer(sh, anchors, clip, 120.0, replace(DEFAULTS, warp_penalty=penalty))
    want = {}
    for i in range(16):
        m = int(anchors.motion[i])
        stride, fps, n_frames = int(s.stride[m]) * EVERY, float(sh.motions["fps"][m]), int(sh.motions["n_frames"][m])
        values = s.take(np.arange(s.start[m], s.start[m] + s.count[m]))[::EVERY]
        h = stride * 120.0 / fps
        q = clip[np.minimum(np.rint(np.arange(0, len(clip) - 0.5, h)).astype(int), len(clip) - 1)]
        min_len, max_len = int(np.ceil(len(q) / 2)), int(np.floor(len(q) * 2))
        if forward[i]:
            j = min(int(np.rint(anchors.frame[i] / stride)), len(values) - 1)
            c, e = naive.dtw_open_end(q, values[j:j + max_len], min_len, penalty)
            first, last = j, j + e
        else:
            j = min(int(np.rint((anchors.frame[i] - 1) / stride)), len(values) - 1)
            c, e = naive.dtw_open_end(q[::-1], values[max(0, j - max_len + 1):j + 1][::-1], min_len, penalty)
            first, last = j - e, j
            c = naive.dtw(q, values[first:j + 1], penalty) if e >= 0 else np.inf
        if np.isfinite(c):
            want[i] = (first * stride, min(n_frames, (last + 1) * stride), c)
    assert len(want) >= 12
    limit = float(np.median([w[2] for w in want.values()]))
    for bound in (np.inf, limit):
        part, start, stop, cost = scorer.score(np.arange(16), bound)
        got = {int(j): (int(a), int(b), float(c)) for j, a, b, c in zip(part, start, stop, cost)}
        assert set(got) == {i for i, w in want.items() if w[2] < bound}
        for i, (a, b, c) in got.items():
            assert (a, b) == want[i][:2] and c == pytest.approx(want[i][2], rel=1e-9)
