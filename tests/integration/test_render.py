"""Stick-figure rendering: files, frame counts, sizes, and every figure inside its panel."""
from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

import smofinder
from smofinder import render
from smofinder.cli import main, query_main
from tests.oracles import naive_bvh

FIGURE_RGB = [render.PALETTE[c] for c in render.SIDE_COLOURS.values()]


def _clip(cmu, trial, start=None, end=None):
    sk = smofinder.read_asf(cmu / f"{trial.split('_')[0]}/{trial.split('_')[0]}.asf")
    return render.clip_of(sk, smofinder.read_amc(cmu / f"{trial.split('_')[0]}/{trial}.amc", sk), start, end)


def _frames(path):
    with Image.open(path) as im:
        out = []
        for i in range(im.n_frames):
            im.seek(i)
            out.append(np.asarray(im.convert("RGB")))
    return out


def _figure_mask(rgb: np.ndarray) -> np.ndarray:
    return np.any([np.all(rgb == c, axis=-1) for c in FIGURE_RGB], axis=0)


def _assert_figures_inside(rgb: np.ndarray, panel: tuple[int, int], n_panels: int, cols: int):
    """Every panel holds a figure, none of its pixels in the margin or the label band."""
    w, h = panel
    for i in range(n_panels):
        cell = _figure_mask(rgb[(i // cols) * h:(i // cols + 1) * h, (i % cols) * w:(i % cols + 1) * w])
        ys, xs = np.nonzero(cell)
        assert len(ys) > 50, f"panel {i} has no figure"
        edge = render.MARGIN - render.LINE_WIDTH
        assert xs.min() >= edge and xs.max() < w - edge, f"panel {i}: figure touches the left/right edge"
        assert ys.min() >= render.LABEL_HEIGHT + edge - 1 and ys.max() < h - edge, f"panel {i}: figure touches top/bottom"


def test_edges_and_sides_follow_the_skeleton(cmu):
    sk = smofinder.read_asf(cmu / "16/16.asf")
    edges, sides = render.skeleton_edges(sk), render.bone_sides(sk)
    assert edges.shape == (len(sk.bones), 2)
    names = sk.joint_names
    pairs = {(names[a], names[b]) for a, b in edges}
    assert ("root", "lhipjoint") in pairs and ("lfemur", "ltibia") in pairs and ("thorax", "lclavicle") in pairs
    side = dict(zip(sk.bone_names, sides))
    assert side["lfemur"] == "l" and side["rhumerus"] == "r" and side["lowerback"] == "c" and side["head"] == "c"


def test_gif_of_a_motion_range(cmu, tmp_path):
    clip = _clip(cmu, "49_06", 120, 360)
    info = render.render([clip], tmp_path / "cart.gif", fps=25, size=(240, 260))
    frames = _frames(info.path)
    assert len(frames) == info.frames == int(241 / 120 * 25)
    with Image.open(info.path) as im:
        assert im.info["duration"] == 40 and im.info["loop"] == 0  # 25 fps, looping
    assert frames[0].shape == (260, 240, 3)
    for rgb in frames:
        _assert_figures_inside(rgb, (240, 260), 1, 1)
    # The figure moves: a cartwheel's first and middle frames differ.
    assert (_figure_mask(frames[0]) != _figure_mask(frames[len(frames) // 2])).sum() > 100


def test_figure_is_upright_and_stands_on_the_ground(cmu):
    clip = _clip(cmu, "02_01", 1, 200)  # a walk
    layout = render.Layout([clip], (300, 300))
    px = layout.pixels(0, clip.points)
    sk = smofinder.read_asf(cmu / "02/02.asf")
    head, foot = 1 + sk.bone_index["head"], 1 + sk.bone_index["ltoes"]
    assert np.all(px[:, head, 1] < px[:, foot, 1] - 100), "the head is drawn above the feet, well apart"
    # Every joint of every frame inside the drawable area.
    assert px[..., 0].min() >= render.MARGIN - 1e-6 and px[..., 0].max() <= 300 - render.MARGIN + 1e-6
    assert px[..., 1].min() >= render.LABEL_HEIGHT + render.MARGIN - 1e-6 and px[..., 1].max() <= 300 - render.MARGIN + 1e-6
    # The floor grid runs beneath the lowest foot.
    grid = layout.grid(0, 0)
    lowest = px[0, :, 1].max()
    assert len(grid) > 4 and grid[..., 1].max() > lowest


def test_cartwheel_upside_down_still_fits(cmu):
    clip = _clip(cmu, "49_06")
    sk = smofinder.read_asf(cmu / "49/49.asf")
    head, foot = 1 + sk.bone_index["head"], 1 + sk.bone_index["lfoot"]
    layout = render.Layout([clip], (200, 200))
    px = layout.pixels(0, clip.points)
    assert np.any(px[:, head, 1] > px[:, foot, 1]), "the cartwheel goes upside down"
    assert px[..., 0].min() >= render.MARGIN - 1e-6 and px[..., 0].max() <= 200 - render.MARGIN + 1e-6
    assert px[..., 1].min() >= render.LABEL_HEIGHT + render.MARGIN - 1e-6 and px[..., 1].max() <= 200 - render.MARGIN + 1e-6


def test_query_beside_results_in_step(cmu, cmu_index, tmp_path):
    matches = cmu_index.query(cmu / "49/49_06.amc", 120, 360, k=4)
    for align in ("linear", "dtw"):
        info = render.render_matches(cmu_index, cmu / "49/49_06.amc", 120, 360, matches, tmp_path / f"q-{align}.gif",
                                     align=align, size=(200, 200))
        frames = _frames(info.path)
        assert len(frames) == int(241 / 120 * 25)  # the clip sets the time
        assert frames[0].shape == (400, 600, 3)  # 5 panels in 3 columns
        for rgb in frames[:: max(1, len(frames) // 6)]:
            _assert_figures_inside(rgb, (200, 200), 5, 3)
    assert info.labels[0] == "query 49_06 120-360"
    for label, m in zip(info.labels[1:], matches):
        assert label == f"#{m.rank} {m.motion} {m.start}-{m.end} d={m.distance:.3f}"


def test_contact_sheet(cmu, cmu_index, tmp_path):
    matches = cmu_index.query(cmu / "49/49_06.amc", 120, 360, k=2)
    info = render.render_matches(cmu_index, cmu / "49/49_06.amc", 120, 360, matches, tmp_path / "sheet.png",
                                 poses=5, size=(160, 180))
    assert info.size == (5 * 160, 3 * (180 + render.LABEL_HEIGHT))
    with Image.open(info.path) as im:
        rgb = np.asarray(im.convert("RGB"))
    assert rgb.shape == (3 * 198, 800, 3)
    for row in range(3):
        cells = rgb[row * 198 + render.LABEL_HEIGHT:(row + 1) * 198]
        _assert_figures_inside(cells, (160, 180), 5, 5)


@pytest.mark.filterwarnings("ignore:.*(zero length|no joint for)")  # the substitutes, said once
def test_a_z_up_bvh_take_is_drawn_upright(bvh, tmp_path):
    """A Z-up BVH take (09_01 turned, its T-pose row dropped): every frame's
    figure inside the panel, the head above the feet, no node above the body
    (the added Zup root) drawn."""
    (tmp_path / "z.bvh").write_text(naive_bvh.z_up((bvh / "cmu/09/09_01.bvh").read_text()))
    sk, motion = smofinder.read_bvh(tmp_path / "z.bvh", tpose="drop")
    assert sk.up == "+z"
    clip = render.clip_of(sk, motion, 20, 140)
    assert "Zup" not in clip.joints and len(clip.edges) == len(clip.joints) - 1 == len(clip.sides)
    head, feet = clip.joints.index("Head"), [clip.joints.index(n) for n in ("LeftFoot", "RightFoot")]
    assert clip.points[:, head, 1].mean() > clip.points[:, feet, 1].mean() + 1  # y up, in leg lengths
    px = render.Layout([clip], (240, 260)).pixels(0, clip.points)
    assert px[:, head, 1].mean() < px[:, feet, 1].mean() - 80, "the head is drawn above the feet"
    info = render.render([clip], tmp_path / "z.gif", fps=25, size=(240, 260))
    frames = _frames(info.path)
    assert len(frames) == info.frames == int(121 / 120 * 25)
    for rgb in frames:
        _assert_figures_inside(rgb, (240, 260), 1, 1)
    result = CliRunner().invoke(main, ["render", str(tmp_path / "z.bvh"), "--frames", "20:79", "--tpose", "drop",
                                       "-o", str(tmp_path / "cli.gif"), "--size", "200x200"])
    assert result.exit_code == 0, result.output
    assert len(_frames(tmp_path / "cli.gif")) == int(60 / 120 * 25)


@pytest.mark.filterwarnings("ignore:.*(zero length|no joint for)")  # the substitutes, said once
def test_a_bvh_clip_beside_amc_results(bvh, cmu_index, tmp_path):
    """A Daz-friendly BVH clip (centimetres) queried against the AMC index (ASF
    units): both formats in one picture, drawn at one size (in leg lengths),
    every figure inside its panel, in step along the DTW path."""
    clip = bvh / "other/cgspeed-daz/05_01.bvh"
    matches = cmu_index.query(clip, 101, 340, k=2)
    info = render.render_matches(cmu_index, clip, 101, 340, matches, tmp_path / "mixed.gif", align="dtw", size=(200, 200))
    frames = _frames(info.path)
    assert len(frames) == int(240 / 120 * 25) and frames[0].shape == (200, 600, 3)
    for rgb in frames[:: max(1, len(frames) // 6)]:
        _assert_figures_inside(rgb, (200, 200), 3, 3)
    heights = [np.ptp(np.nonzero(_figure_mask(frames[0][:, 200 * i:200 * (i + 1)]))[0]) for i in range(3)]
    assert max(heights) < 1.5 * min(heights), heights
    assert info.labels[0] == "query 05_01 101-340"


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed (MP4 output needs it)")
def test_mp4(cmu, tmp_path):
    info = render.render([_clip(cmu, "16_15", 100, 220)], tmp_path / "walk.mp4", fps=25, size=(241, 200))
    assert info.size == (242, 200)  # even sizes for the encoder
    probe = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-show_entries", "stream=width,height,nb_read_frames",
                            "-of", "csv=p=0", str(info.path)], capture_output=True, text=True, check=True)
    assert probe.stdout.strip() == f"242,200,{info.frames}"


def test_render_errors(cmu, tmp_path, monkeypatch):
    clip = _clip(cmu, "16_15", 1, 50)
    with pytest.raises(render.RenderError, match="unknown output format"):
        render.render([clip], tmp_path / "x.avi")
    with pytest.raises(render.RenderError, match="not a range"):
        _clip(cmu, "16_15", 50, 1)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(render.RenderError, match="ffmpeg"):
        render.render([clip], tmp_path / "x.mp4")


def test_cli_render_and_query_render(cmu, cmu_index, tmp_path):
    runner = CliRunner()
    out = tmp_path / "one.gif"
    result = runner.invoke(main, ["render", str(cmu / "16/16_15.amc"), "--frames", "100:160", "-o", str(out), "--size", "200x200"])
    assert result.exit_code == 0, result.output
    assert len(_frames(out)) == int(61 / 120 * 25)
    result = runner.invoke(main, ["render", str(cmu / "16/16_15.amc"), "--frames", "100:99999", "-o", str(out)])
    assert result.exit_code == 1 and result.output.startswith("Error: ")
    sheet = tmp_path / "q.png"
    result = runner.invoke(query_main, ["--shards", str(cmu_index.directory), str(cmu / "49/49_06.amc"), "--frames", "120:360",
                                        "-k", "3", "--render", str(sheet), "--render-top", "2"])
    assert result.exit_code == 0, result.output
    with Image.open(sheet) as im:
        assert im.size == (6 * 320, 3 * (320 + render.LABEL_HEIGHT))
