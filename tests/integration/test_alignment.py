"""The DTW warping path, and the alignment of a clip with a result passage."""
from __future__ import annotations

import numpy as np
import pytest

from smofinder.query.dtw import dtw_exact, dtw_path


@pytest.mark.parametrize("penalty", (0.0, 0.5))
@pytest.mark.parametrize("n, m", [(1, 1), (1, 9), (9, 1), (12, 12), (15, 31), (40, 22)])
def test_path_cost_is_dtw_exact_and_path_is_a_warping_path(n, m, penalty):
    rng = np.random.default_rng(n * 7 + m)
    a, b = np.cumsum(rng.normal(size=(n, 4)), 0), np.cumsum(rng.normal(size=(m, 4)), 0)
    path, cost = dtw_path(a, b, 0.25, penalty)
    assert cost == pytest.approx(dtw_exact(a, b, 0.25, penalty), rel=1e-12)
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (n - 1, m - 1)
    steps = np.diff(path, axis=0)
    assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(axis=1) >= 1)
    # Re-scoring the path with the step weights and the penalty gives its cost.
    d = np.linalg.norm(a[path[:, 0]] - b[path[:, 1]], axis=1)
    diagonal = np.concatenate(([True], steps.sum(axis=1) == 2))
    assert np.where(diagonal, 2.0 * d, d + penalty).sum() / (n + m) == pytest.approx(cost, rel=1e-12)


def test_path_of_a_stretched_copy_follows_the_stretch():
    a = np.sin(np.linspace(0, 6, 40))[:, None]
    b = np.repeat(a, 2, axis=0)
    path, cost = dtw_path(a, b)
    assert cost == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.abs(path[:, 1] // 2 - path[:, 0]) <= 1)


def test_alignment_with_the_clip_itself_is_the_identity(cmu, cmu_index):
    amc = cmu / "49/49_06.amc"
    feats = cmu_index.clip_features(amc, 120, 360)
    mid = next(m["id"] for m in cmu_index.motions() if m["name"] == "49_06")
    frames = cmu_index.alignment(feats, mid, 120, 360)
    assert frames.shape == (241,)
    assert np.abs(frames - np.arange(120, 361)).max() <= 4  # every 4th frame is aligned


def test_alignment_with_another_passage_is_monotone_and_in_range(cmu, cmu_index):
    feats = cmu_index.clip_features(cmu / "49/49_06.amc", 120, 360)
    top = cmu_index.query_features(feats, k=2)
    assert top[1].motion == "49_07"
    frames = cmu_index.alignment(feats, top[1].motion_id, top[1].start, top[1].end)
    assert len(frames) == 241
    assert np.all(np.diff(frames) >= 0)
    assert frames[0] == top[1].start and frames[-1] >= top[1].end - 4 and frames.max() <= top[1].end


def test_load_motion_refuses_unknown_and_changed_files(cmu, tmp_path):
    import shutil

    import smofinder
    from smofinder.service import QueryError

    lib = tmp_path / "lib"
    lib.mkdir()
    for name in ("49.asf", "49_07.amc"):
        shutil.copy(cmu / "49" / name, lib / name)
    smofinder.build_index(lib, tmp_path / "shards")
    index = smofinder.open_index(tmp_path / "shards")
    (mid,) = [m["id"] for m in index.motions()]
    sk, motion = index.load_motion(mid)
    assert motion.n_frames == index.motion(mid)["n_frames"]
    with pytest.raises(KeyError):
        index.motion(mid + 1000)
    with open(lib / "49_07.amc", "a") as f:
        f.write("\n")
    with pytest.raises(QueryError, match="changed since it was indexed"):
        index.load_motion(mid)
    index.close()
