"""Stick figures from forward kinematics: animated GIF or MP4, and PNG contact sheets.

A :class:`Clip` is a figure to draw: the world points of its joints for
every frame (:func:`smofinder.positions`, y up) and the skeleton's bones as
joint pairs, from an ASF or a BVH skeleton (:func:`figure`: a Z-up BVH file
is turned y-up; its points are measured in leg lengths, so that files in
different units draw at one size).  Clips are drawn in panels side by side,
each with its own camera:

* **orthographic, upright**: world ``y`` (up) is screen up; the camera looks
  down on the figure by :data:`ELEVATION` so that the ground grid (at the
  lowest point the figure reaches) reads as a floor;
* **from the side the motion spreads widest**: perpendicular to the main
  horizontal axis of the clip's points, turned by :data:`OBLIQUE` for depth,
  from the side the figure faces (:func:`view_azimuth`);
* **following** the root's position on the floor, smoothed over a second, so
  a walk stays in the panel while the grid scrolls beneath it;
* **scaled** by one factor for all panels, the largest at which every figure
  of every frame fits in its panel.

Files: ``.gif`` (animated), ``.mp4`` (animated, needs ``ffmpeg`` on the
PATH), ``.png`` (a contact sheet: one row per clip, evenly spaced poses).
"""
from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from typing import TYPE_CHECKING

from smofinder.core.constants import ALIGNMENTS

from smofinder.formats.asf import Skeleton
from smofinder.formats.bvh import BVHOptions
from smofinder.kinematics import mapping, pose
from smofinder.motions.load import AnyMotion, AnySkeleton, is_bvh, positions
from smofinder.core.errors import RenderError

if TYPE_CHECKING:
    from smofinder.query.select import Match
    from smofinder.service import Index

ELEVATION = np.radians(12.0)
OBLIQUE = np.radians(25.0)
MARGIN = 8
LABEL_HEIGHT = 18
LINE_WIDTH = 3
GRID_STEP = 0.5  # floor grid spacing, in leg lengths (clip points' unit): about 45 cm
# Palette indices of the drawing (P-mode images: exact colours, small GIFs).
BACKGROUND, GRID, CENTRE, LEFT, RIGHT, TEXT = range(6)
PALETTE = [(250, 250, 247), (205, 205, 198), (60, 60, 60), (40, 100, 205), (210, 60, 50), (25, 25, 25)]
SIDE_COLOURS = {"c": CENTRE, "l": LEFT, "r": RIGHT}
FORMATS = (".gif", ".mp4", ".png")


def skeleton_edges(skeleton: Skeleton) -> np.ndarray:
    """Bones as ``(parent joint, joint)`` rows ``(n_bones, 2)``, joints numbered
    as :attr:`Skeleton.joint_names` (0 the root, ``i + 1`` the end of bone ``i``)."""
    return np.array([(0 if skeleton.parent[b.name] == "root" else 1 + skeleton.bone_index[skeleton.parent[b.name]], 1 + i)
                     for i, b in enumerate(skeleton.bones)], dtype=np.int64).reshape(-1, 2)


def bone_sides(skeleton: Skeleton) -> list[str]:
    """``"l"``, ``"r"`` or ``"c"`` per bone: left/right when the name starts with
    ``l``/``r`` and the mirrored name is a bone too (``lfemur``/``rfemur``, not ``lowerback``)."""
    names = set(skeleton.bone_names)
    mirror = {"l": "r", "r": "l"}
    return [n[0] if n[0] in mirror and mirror[n[0]] + n[1:] in names else "c" for n in skeleton.bone_names]


@dataclass(frozen=True)
class Figure:
    """How a skeleton is drawn: the points of :func:`smofinder.positions` it
    keeps (``nodes``, named ``joints``), ``edges`` ``(n_bones, 2)`` as pairs of
    kept points, ``sides`` one of ``l r c`` per edge, ``hips`` the kept points
    of the left and right hip (for the facing), ``turn`` ``(3, 3)`` the
    rotation that makes y up, ``unit`` the leg length (file units)."""

    joints: tuple[str, ...]
    nodes: np.ndarray
    edges: np.ndarray
    sides: list[str]
    hips: tuple[int, int] | None
    turn: np.ndarray
    unit: float

    def points(self, skeleton: AnySkeleton, motion: AnyMotion) -> np.ndarray:
        """World points ``(n_frames, len(nodes), 3)`` of the kept points, file units, y up."""
        return positions(skeleton, motion)[:, self.nodes] @ self.turn.T


def figure(skeleton: AnySkeleton) -> Figure:
    """The :class:`Figure` of an ASF skeleton (its root and bone ends, as they
    are) or of a BVH one (its mapped root and every node below it, turned from
    the file's up axis to y, sides and hips from its mapping)."""
    if not is_bvh(skeleton):
        idx = skeleton.bone_index
        hips = (1 + idx["lhipjoint"], 1 + idx["rhipjoint"]) if "lhipjoint" in idx and "rhipjoint" in idx else None
        unit = skeleton.leg_length if "lfemur" in idx and "ltibia" in idx else 1.0
        return Figure(skeleton.joint_names, np.arange(1 + len(skeleton.bones)), skeleton_edges(skeleton),
                      bone_sides(skeleton), hips, np.eye(3), unit)
    nodes = mapping.body_nodes(skeleton)
    kept = np.full(len(skeleton.joints), -1, dtype=np.int64)
    kept[nodes] = np.arange(len(nodes))
    parents = np.asarray(skeleton.joint_parents, dtype=np.int64)[nodes[1:]]
    edges = np.column_stack([kept[parents], np.arange(1, len(nodes))]).reshape(-1, 2)
    sides = mapping.node_sides(skeleton)
    hip = mapping.hip_nodes(skeleton)
    hips = tuple(int(kept[h]) for h in hip) if hip is not None else None
    return Figure(tuple(skeleton.joint_names[i] for i in nodes), nodes, edges, [sides[i] for i in nodes[1:]],
                  hips if hips is not None and min(hips) >= 0 else None, pose.up_rotation(skeleton.up),
                  pose.leg_length(skeleton))


@dataclass
class Clip:
    """A figure to draw: ``points`` ``(n_frames, n_joints, 3)`` world positions
    (y up), ``edges`` ``(n_bones, 2)`` joint pairs, ``sides`` one of ``l r c``
    per edge, ``hips`` the joints of the left and right hip (for the facing),
    a label, ``first_frame`` (the file's number of row 0) and the ``joints``' names."""

    label: str
    points: np.ndarray
    edges: np.ndarray
    sides: list[str]
    fps: float
    first_frame: int = 1
    hips: tuple[int, int] | None = None
    joints: tuple[str, ...] = ()

    @property
    def n_frames(self) -> int:
        return len(self.points)


def clip_of(skeleton: AnySkeleton, motion: AnyMotion, start: int | None = None,
            end: int | None = None, label: str | None = None) -> Clip:
    """The :class:`Clip` of frames ``start..end`` (the file's numbers, 1-based,
    inclusive; a BVH file's rows; default the whole motion) of ``motion``,
    its points in leg lengths (:attr:`Figure.unit`)."""
    first, last = motion.first_frame, motion.first_frame + motion.n_frames - 1
    start = first if start is None else start
    end = last if end is None else end
    if not first <= start <= end <= last:
        raise RenderError(f"frames {start}:{end} are not a range within {Path(motion.path).name}'s frames {first}..{last}")
    part = motion.slice(start - first, end - first + 1)
    fig = figure(skeleton)
    return Clip(label if label is not None else f"{Path(motion.path).stem} {start}-{end}",
                fig.points(skeleton, part) / fig.unit, fig.edges, fig.sides, motion.fps, start, fig.hips, fig.joints)


def ground_level(points: np.ndarray) -> float:
    """Height of the floor drawn under a figure: the lowest point it reaches."""
    return float(points[..., 1].min())


def view_azimuth(points: np.ndarray, hips: tuple[int, int] | None = None) -> float:
    """Azimuth (radians) of the camera's viewing direction ``(sin a, 0, cos a)``:
    across the main horizontal axis of ``points`` ``(n, J, 3)``, turned by
    :data:`OBLIQUE`, looking at the side the figure faces on average."""
    xz = points[..., [0, 2]].reshape(-1, 2)
    _, vectors = np.linalg.eigh(np.cov(xz.T) + 1e-12 * np.eye(2))
    major = vectors[:, 1]
    look = np.array([-major[1], major[0]])
    if hips is not None:
        lateral = points[:, hips[0], [0, 2]] - points[:, hips[1], [0, 2]]
        facing = np.array([-lateral[:, 1], lateral[:, 0]]).mean(axis=1)  # lateral × up
        if look @ facing > 0:
            look = -look
    return float(np.arctan2(look[0], look[1]) + OBLIQUE)


def follow_track(points: np.ndarray, fps: float, seconds: float = 1.0) -> np.ndarray:
    """Where the camera looks in each frame ``(n, 3)``: the root's position on
    the floor (x, z), a moving average over ``seconds``; y the ground level."""
    half = max(0, int(round(fps * seconds / 2)))
    root = np.pad(points[:, 0, [0, 2]], ((half + 1, half), (0, 0)), mode="edge")
    sums = np.cumsum(root, axis=0)
    smooth = (sums[2 * half + 1:] - sums[:-2 * half - 1]) / (2 * half + 1)
    return np.column_stack([smooth[:, 0], np.full(len(smooth), ground_level(points)), smooth[:, 1]])


def screen_axes(azimuth: float, elevation: float = ELEVATION) -> tuple[np.ndarray, np.ndarray]:
    """The world directions of screen right and screen up of a camera looking
    along ``(sin a, 0, cos a)`` tilted down by ``elevation``."""
    forward = np.array([np.sin(azimuth), 0.0, np.cos(azimuth)])
    right = np.array([-np.cos(azimuth), 0.0, np.sin(azimuth)])
    up = np.sin(elevation) * forward + np.cos(elevation) * np.array([0.0, 1.0, 0.0])
    return right, up


@dataclass
class Camera:
    """One panel's camera: ``azimuth``, the followed ``track`` ``(n, 3)`` and the
    figure's screen extent ``box`` = (x0, y0, x1, y1) in world units around it."""

    azimuth: float
    track: np.ndarray
    box: tuple[float, float, float, float]

    @classmethod
    def for_clip(cls, clip: Clip) -> "Camera":
        azimuth = view_azimuth(clip.points, clip.hips)
        track = follow_track(clip.points, clip.fps)
        s = _screen(clip.points, track, azimuth)
        height = s[..., 1].max() - s[..., 1].min()
        return cls(azimuth, track, (s[..., 0].min(), min(s[..., 1].min(), -0.05 * height), s[..., 0].max(), s[..., 1].max()))


def _screen(points: np.ndarray, track: np.ndarray, azimuth: float) -> np.ndarray:
    """Screen coordinates ``(..., 2)`` (world units, y up) of ``points`` ``(n, ..., 3)``
    relative to the camera's ``track`` ``(n, 3)``."""
    right, up = screen_axes(azimuth)
    rel = points - track.reshape((len(track),) + (1,) * (points.ndim - 2) + (3,))
    return np.stack([rel @ right, rel @ up], axis=-1)


class Layout:
    """Panels of ``size`` = (width, height) pixels with one scale for all clips."""

    def __init__(self, clips: list[Clip], size: tuple[int, int]):
        self.size = size
        self.cameras = [Camera.for_clip(c) for c in clips]
        w, h = size[0] - 2 * MARGIN, size[1] - LABEL_HEIGHT - 2 * MARGIN
        if w <= 0 or h <= 0:
            raise RenderError(f"panels of {size[0]}x{size[1]} pixels are too small")
        self.scale = min(min(w / max(c.box[2] - c.box[0], 1e-9), h / max(c.box[3] - c.box[1], 1e-9)) for c in self.cameras)
        self.origins = [(MARGIN + (w - self.scale * (c.box[2] - c.box[0])) / 2 - self.scale * c.box[0],
                         LABEL_HEIGHT + MARGIN + (h - self.scale * (c.box[3] - c.box[1])) / 2 + self.scale * c.box[3])
                        for c in self.cameras]

    def pixels(self, i: int, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(n, J, 2)`` in panel ``i`` of its clip's ``points`` ``(n, J, 3)``."""
        s = _screen(points, self.cameras[i].track, self.cameras[i].azimuth)
        ox, oy = self.origins[i]
        return np.stack([ox + self.scale * s[..., 0], oy - self.scale * s[..., 1]], axis=-1)

    def grid(self, i: int, frame: int) -> np.ndarray:
        """Floor grid lines of panel ``i`` at ``frame``: pixel end points ``(L, 2, 2)``."""
        cam = self.cameras[i]
        extent = max(cam.box[2] - cam.box[0], cam.box[3] - cam.box[1])
        step = GRID_STEP
        cx, ground, cz = cam.track[frame]
        reach = 2 * extent
        ticks = np.arange(np.floor((-reach) / step), np.ceil(reach / step) + 1) * step
        xs, zs = np.floor(cx / step) * step + ticks, np.floor(cz / step) * step + ticks
        lines = [[(x, ground, cz - reach), (x, ground, cz + reach)] for x in xs]
        lines += [[(cx - reach, ground, z), (cx + reach, ground, z)] for z in zs]
        ends = np.array(lines, dtype=np.float64).reshape(1, -1, 3)
        s = _screen(ends, cam.track[frame:frame + 1], cam.azimuth)[0].reshape(-1, 2, 2)
        ox, oy = self.origins[i]
        return np.stack([ox + self.scale * s[..., 0], oy - self.scale * s[..., 1]], axis=-1)


def _font() -> ImageFont.ImageFont:
    return ImageFont.load_default(size=13)


def _new_image(size: tuple[int, int]) -> Image.Image:
    image = Image.new("P", size, BACKGROUND)
    image.putpalette([v for colour in PALETTE for v in colour])
    return image


class _Painter:
    """Draws clip ``i`` of a :class:`Layout` at any of its frames."""

    def __init__(self, clips: list[Clip], layout: Layout):
        self.clips, self.layout = clips, layout
        self.pixels = [layout.pixels(i, c.points) for i, c in enumerate(clips)]
        self.colours = [[SIDE_COLOURS[s] for s in c.sides] for c in clips]
        self.font = _font()

    def panel(self, i: int, frame: int, label: str) -> Image.Image:
        image = _new_image(self.layout.size)
        draw = ImageDraw.Draw(image)
        draw.fontmode = "1"
        for (x0, y0), (x1, y1) in self.layout.grid(i, frame):
            draw.line([(x0, y0), (x1, y1)], fill=GRID, width=1)
        draw.rectangle([0, 0, self.layout.size[0], LABEL_HEIGHT - 1], fill=BACKGROUND)
        px = self.pixels[i][frame]
        for (a, b), colour in zip(self.clips[i].edges, self.colours[i]):
            draw.line([tuple(px[a]), tuple(px[b])], fill=colour, width=LINE_WIDTH)
        draw.text((MARGIN, 2), label, fill=TEXT, font=self.font)
        return image


def _grid_shape(n: int, columns: int) -> tuple[int, int]:
    cols = max(1, min(columns, n))
    return (n + cols - 1) // cols, cols


@dataclass
class RenderInfo:
    """What was written: the file, its number of frames, its size in pixels and
    the label of each clip drawn."""

    path: Path
    frames: int
    size: tuple[int, int]
    labels: list[str]


def _check_format(out: Path, allowed: tuple[str, ...]) -> str:
    ext = out.suffix.lower()
    if ext not in allowed:
        raise RenderError(f"{out}: unknown output format {ext or '(none)'!r}; use one of {', '.join(allowed)}")
    if ext == ".mp4" and shutil.which("ffmpeg") is None:
        raise RenderError("MP4 output needs ffmpeg on the PATH; write a .gif instead")
    return ext


def linear_frames(n_source: int, n_target: int) -> np.ndarray:
    """Rows ``0..n_source-1`` spread evenly over ``n_target`` steps (start to start, end to end)."""
    return np.rint(np.linspace(0, n_source - 1, n_target)).astype(np.int64)


def animate(clips: list[Clip], out: str | Path, frames: list[np.ndarray] | None = None, fps: float = 25.0,
            size: tuple[int, int] = (320, 320), columns: int = 3) -> RenderInfo:
    """Play ``clips`` side by side (a grid of ``columns``) into ``out`` (``.gif`` or ``.mp4``).

    The first clip sets the time: it plays at its own speed, sampled at
    ``fps``; ``frames[i]`` gives, for each of the first clip's frames, the
    row of clip ``i`` shown with it (default: every clip stretched linearly
    to the first one's length, so all start and end together)."""
    out = Path(out)
    ext = _check_format(out, (".gif", ".mp4"))
    if not clips:
        raise RenderError("nothing to render")
    lead = clips[0]
    frames = frames or [linear_frames(c.n_frames, lead.n_frames) for c in clips]
    times = np.rint(np.arange(max(1, int(lead.n_frames / lead.fps * fps))) * lead.fps / fps).astype(np.int64)
    times = np.minimum(times, lead.n_frames - 1)
    size = (size[0] + size[0] % 2, size[1] + size[1] % 2)  # even, for video encoders
    painter = _Painter(clips, Layout(clips, size))
    rows, cols = _grid_shape(len(clips), columns)
    images = []
    for t in times:
        sheet = _new_image((cols * size[0], rows * size[1]))
        for i, clip in enumerate(clips):
            row = int(frames[i][t])
            sheet.paste(painter.panel(i, row, f"{clip.label}  f{clip.first_frame + row}"), ((i % cols) * size[0], (i // cols) * size[1]))
        images.append(sheet)
    out.parent.mkdir(parents=True, exist_ok=True)
    if ext == ".gif":
        images[0].save(out, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0, optimize=False)
    else:
        _write_mp4(images, out, fps)
    return RenderInfo(out, len(images), images[0].size, [c.label for c in clips])


def _write_mp4(images: list[Image.Image], out: Path, fps: float) -> None:
    w, h = images[0].size
    cmd = ["ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", "-an", "-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(out)]
    data = b"".join(im.convert("RGB").tobytes() for im in images)
    result = subprocess.run(cmd, input=data, capture_output=True)
    if result.returncode:
        raise RenderError(f"ffmpeg failed: {result.stderr.decode(errors='replace').strip()[-300:]}")


def contact_sheet(clips: list[Clip], out: str | Path, poses: int = 6, size: tuple[int, int] = (200, 200)) -> RenderInfo:
    """A still PNG: one row per clip, ``poses`` evenly spaced poses of it, the
    clip's label above its row and each pose's frame number above the pose."""
    out = Path(out)
    _check_format(out, (".png",))
    if not clips:
        raise RenderError("nothing to render")
    painter = _Painter(clips, Layout(clips, size))
    row_h = size[1] + LABEL_HEIGHT
    sheet = _new_image((poses * size[0], len(clips) * row_h))
    draw = ImageDraw.Draw(sheet)
    draw.fontmode = "1"
    for i, clip in enumerate(clips):
        draw.text((MARGIN, i * row_h + 2), clip.label, fill=TEXT, font=painter.font)
        for j, row in enumerate(linear_frames(clip.n_frames, poses)):
            sheet.paste(painter.panel(i, int(row), f"f{clip.first_frame + row}"), (j * size[0], i * row_h + LABEL_HEIGHT))
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    return RenderInfo(out, 1, sheet.size, [c.label for c in clips])


def render(clips: list[Clip], out: str | Path, frames: list[np.ndarray] | None = None, *, fps: float = 25.0,
           size: tuple[int, int] = (320, 320), poses: int = 6) -> RenderInfo:
    """:func:`animate` for ``.gif``/``.mp4``, :func:`contact_sheet` for ``.png``."""
    if _check_format(Path(out), FORMATS) == ".png":
        return contact_sheet(clips, out, poses=poses, size=size)
    return animate(clips, out, frames, fps=fps, size=size)


def render_matches(index: Index, path: str | Path, start: int, end: int, matches: list[Match], out: str | Path,
                   asf: str | Path | None = None, align: str = "linear", *, fps: float | None = None,
                   bvh: BVHOptions | None = None, **options) -> RenderInfo:
    """The clip ``start..end`` of ``path`` (an AMC or BVH file, read as
    :meth:`Index.read_clip` reads it with ``asf``, ``fps``, ``bvh``) beside its
    ``matches`` (from :meth:`Index.query`), each labelled with motion, frames
    and distance.

    ``align="linear"`` stretches every result to the clip's length (so, for
    a result at another frame rate, in time too); ``align="dtw"`` shows with
    each clip frame the result frame the DTW path matches it with
    (:meth:`Index.alignment`, in time).  ``options`` go to :func:`render`."""
    if align not in ALIGNMENTS:
        raise RenderError(f"align must be one of {', '.join(ALIGNMENTS)}, got {align!r}")
    skeleton, motion = index.read_clip(path, asf, fps, bvh)
    clips = [clip_of(skeleton, motion, start, end, f"query {Path(path).stem} {start}-{end}")]
    frames = [np.arange(clips[0].n_frames)]
    clip_features = index.clip_features(path, start, end, asf, fps=fps, bvh=bvh) if align == "dtw" else None
    for m in matches:
        sk, mo = index.load_motion(m.motion_id)
        clips.append(clip_of(sk, mo, m.start, m.end, f"#{m.rank} {m.motion} {m.start}-{m.end} d={m.distance:.3f}"))
        frames.append(index.alignment(clip_features, m.motion_id, m.start, m.end, clip_fps=motion.fps) - m.start
                      if align == "dtw" else linear_frames(clips[-1].n_frames, clips[0].n_frames))
    return render(clips, out, frames, **options)
