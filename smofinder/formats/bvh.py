"""Reader for Biovision Hierarchy files (BVH).

A BVH file has two parts:

``HIERARCHY``
    ``ROOT name { OFFSET x y z  CHANNELS n c1 … cn  JOINT … { … }  End Site { OFFSET … } }``:
    every joint's offset from its parent (in the parent's frame, file units)
    and the channels it reads from each frame, 0 to 6 of ``Xposition``,
    ``Yposition``, ``Zposition``, ``Xrotation``, ``Yrotation``,
    ``Zrotation`` in any order, on any joint.
``MOTION``
    ``Frames: N``, ``Frame Time: seconds``, then one row of numbers per
    frame, the channels of every joint in hierarchy order.

:func:`read_bvh_file` returns a :class:`BVHSkeleton` and a :class:`BVHMotion`
of every row as written.  Keywords are matched without regard to case; tabs,
blank lines and LF, CRLF or CR line ends are taken; the frame rows are
tokenized with numpy and their numbers parsed by one compiled loop (the AMC
reader's); a line-by-line pass runs only to name the line of a problem.
Problems raise :class:`FormatError` (a ``ValueError``) naming file, line and
problem.  The frame rate is ``1 / Frame Time``, rounded to a whole number
when within 0.01 % of one (``.0083333`` → 120); ``fps`` replaces a wrong
header.

What the format leaves open — a T-pose row added as row 1, the skeleton
mapping onto the canonical bones, the up axis — is settled above this
module, by :func:`smofinder.motions.load.read_bvh` (with :mod:`smofinder.kinematics.bvh`
and :mod:`smofinder.kinematics.mapping`); this module only parses.
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from smofinder.core.constants import CANONICAL_BONES, HIP_BONES
from smofinder.core.errors import FormatError
from smofinder.formats.textfile import (MAX_VALUE, is_whole, number_text, parse_numbers, read_text_bytes, shown,
                                        to_float, to_whole)

if TYPE_CHECKING:
    from smofinder.kinematics.rigs import SkeletonMap

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNELS = {c.lower(): c for c in CHANNEL_NAMES}
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_MOTION = re.compile(rb"^[ \t]*MOTION\b", re.I | re.M)
_FRAMES = re.compile(r"^frames\s*:?\s*(\S*)\s*$", re.I)
_FRAME_TIME = re.compile(r"^frame\s*time\s*:?\s*(\S*)\s*$", re.I)
#: The highest frame rate a ``Frame Time`` may give (Hz): a shorter frame time is a broken header.
MAX_RATE = 100_000.0
#: The most nodes (End Sites included) a hierarchy may have, and the longest joint name (characters).
MAX_NODES = 10_000
MAX_NAME = 256
_LONE_CR = re.compile(rb"\r(?!\n)")


@dataclass(frozen=True)
class Joint:
    """One node of the hierarchy: a ``ROOT``, a ``JOINT`` or an ``End Site``.

    ``parent`` is the index of the parent node (-1 for the root); ``offset``
    ``(3,)`` the node's place in its parent's frame, file units; ``channels``
    the names it reads, in file order, from columns ``column …`` of a frame
    row (``()`` for an End Site); ``line`` the 1-based line of its
    declaration."""

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...]
    column: int
    line: int
    end_site: bool = False


@dataclass
class BVHSkeleton:
    """The ``HIERARCHY`` of a BVH file.

    ``joints`` are the nodes in file order (parents before children), End
    Sites included (named ``<parent>:end``), so that point ``i`` of
    :func:`smofinder.positions` is ``joints[i]``.  ``up`` is the file's up
    axis (``"+y"``, ``"+z"`` …).  ``mapping`` is the resolved
    :class:`smofinder.kinematics.mapping.SkeletonMap` of the canonical CMU bones, or
    ``None`` with the reason in ``mapping_problem``.  ``rest``: a row of
    channel values ``(n_channels,)`` that gives the rest pose where the file
    has one apart from its offsets (glTF and FBX: the nodes' rest
    rotations); ``None`` for a BVH file, whose rest pose is every rotation 0."""

    path: str
    joints: list[Joint]
    n_channels: int
    up: str = "+y"
    mapping: "SkeletonMap | None" = None
    mapping_problem: str = ""
    mapping_detail: str = ""  # every mapping tried, and why none fits
    rest: np.ndarray | None = None

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the points of :func:`smofinder.positions` (End Sites as ``<parent>:end``)."""
        return tuple(j.name for j in self.joints)

    @property
    def joint_parents(self) -> tuple[int, ...]:
        """Index of each point's parent point (-1 for the root): the lines to draw."""
        return tuple(j.parent for j in self.joints)

    @property
    def feature_bones(self) -> tuple[str, ...]:
        """Columns of the ``angles28`` feature: those of the canonical CMU skeleton."""
        return tuple(b for b in CANONICAL_BONES if b not in HIP_BONES)


@dataclass
class BVHMotion:
    """The ``MOTION`` of a BVH file.

    ``values`` ``(n_frames, n_channels)`` are the numbers as written (degrees
    and file units), columns as :attr:`Joint.column`.  Array row ``i`` is
    file row ``first_frame + i`` (1-based; 2 when a T-pose row 1 was
    dropped).  ``fps`` is the frame rate in Hz; ``frame_time`` the header's
    seconds per frame as written."""

    path: str
    values: np.ndarray
    fps: float
    frame_time: float
    first_frame: int = 1
    tpose_dropped: bool = False

    @property
    def n_frames(self) -> int:
        return len(self.values)

    def slice(self, start: int, stop: int) -> "BVHMotion":
        """Rows ``start:stop`` (0-based) as a new :class:`BVHMotion`."""
        return replace(self, values=self.values[start:stop], first_frame=self.first_frame + start)


@dataclass(frozen=True)
class BVHOptions:
    """How BVH files are read: the keyword arguments of :func:`read_bvh`."""

    fps: float | None = None
    tpose: str = "auto"
    up: str = "auto"
    mapping_file: str | None = None
    joint_positions: str = "auto"


def read_bvh_file(path: str | Path, fps: float | None = None) -> tuple[BVHSkeleton, BVHMotion]:
    """The hierarchy and every frame row of a BVH file, as written (``fps``
    replaces the ``Frame Time`` header).  What the format leaves open (a
    T-pose row, the mapping, the up axis) is settled by
    :func:`smofinder.motions.load.read_bvh`, the reader most callers want."""
    path = str(path)
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps}")
    skeleton, frames, frame_time, body_line, body = _parse(path, fps is not None)
    values = _read_rows(body, body_line, skeleton.n_channels, frames, path)
    _check_magnitude(values, skeleton, body, body_line)
    return skeleton, BVHMotion(path, values, float(fps) if fps is not None else _rate(frame_time), frame_time)


def read_bvh_header(path: str | Path) -> tuple[BVHSkeleton, float]:
    """The hierarchy (no mapping resolved) and the frame rate of the
    ``Frame Time`` header, without reading the frame rows."""
    skeleton, _, frame_time, _, _ = _parse(str(path), False)
    return skeleton, _rate(frame_time)


def _parse(path: str, fps_given: bool, data: bytes | None = None) -> tuple[BVHSkeleton, tuple[int, int], float, int, bytes]:
    """``(skeleton, (Frames:, its line), Frame Time, line of the first row, the rows' bytes)``
    of the file ``path`` (``data``: its bytes, if read already)."""
    data = _line_feeds(read_text_bytes(path, "BVH", data))
    m = _MOTION.search(data)
    header = data[: m.start()] if m else data
    lines = [ln.decode("latin-1") for ln in header.split(b"\n")]  # the lines line0 counts (not str.splitlines')
    joints, n_channels = _read_hierarchy(lines, path, motion_found=m is not None)
    line0 = header.count(b"\n") + 1  # line of MOTION
    frames, frame_time, body_line, body = _read_motion_header(data[m.start():], line0, path, fps_given)
    return BVHSkeleton(path, joints, n_channels), frames, frame_time, body_line, body


def _line_feeds(data: bytes) -> bytes:
    """``data`` with each CR that ends a line alone (not before an LF) an LF: CR-only
    lines, in the hierarchy, the rows or both, count as lines, and CRLF as one."""
    return _LONE_CR.sub(b"\n", data) if b"\r" in data else data


def _rate(frame_time: float) -> float:
    """The frame rate of a ``Frame Time`` (checked by :func:`_read_motion_header`: at most :data:`MAX_RATE`)."""
    return whole_rate(1.0 / frame_time)


def whole_rate(rate: float) -> float:
    """The frame rate a reader reports for ``rate`` (Hz): the whole number within 0.01 % of it if
    there is one (``Frame Time 0.008333`` is 120 Hz), else ``rate``; the glTF and FBX readers say the same."""
    whole = round(rate)
    return float(whole) if whole > 0 and abs(rate - whole) <= 1e-4 * whole else rate


def _read_hierarchy(lines: list[str], path: str, motion_found: bool) -> tuple[list[Joint], int]:
    """The nodes of the ``HIERARCHY`` part (``lines`` end before ``MOTION``)."""
    tokens = [(tok, no) for no, line in enumerate(lines, 1) for tok in _TOKEN.findall(line)]
    if not tokens or tokens[0][0].upper() != "HIERARCHY":
        where = tokens[0][1] if tokens else None
        raise FormatError(path, where, "not a BVH file: it does not start with HIERARCHY")
    h = _Hierarchy(tokens, path)
    i = 1
    while i < len(tokens):
        tok, no = tokens[i]
        word = tok.upper()
        if h.pending is not None and tok != "{":
            raise FormatError(path, no, f"expected '{{' after {h.pending[0]!r} (line {h.pending[1]}), found {tok!r}")
        if word in ("ROOT", "JOINT", "END"):
            i = h.declare(i, tok, word, no)
        elif tok == "{":
            h.open(no)
            i += 1
        elif tok == "}":
            h.close(no)
            i += 1
        else:
            i = h.field(i, tok, word, no)
    nodes, stack = h.nodes, h.stack
    if h.pending is not None:
        raise FormatError(path, h.pending[1], f"{h.pending[0]!r} has no '{{ … }}' block")
    if stack:
        raise FormatError(path, stack[-1][1], f"unbalanced braces: the '{{' of {nodes[stack[-1][0]]['name']!r} is never closed"
                          + (" before MOTION" if motion_found else ""))
    if not nodes:
        raise FormatError(path, None, "no ROOT in the hierarchy")
    if not motion_found:
        raise FormatError(path, None, "no MOTION section")
    seen: set[str] = set()
    for node in nodes:
        if node["name"] in seen:
            raise FormatError(path, node["line"], f"joint name {node['name']!r} used twice")
        seen.add(node["name"])
    _check_reach(nodes, h.offset_line, path)
    return [Joint(**node) for node in nodes], h.column


class _Hierarchy:
    """The state of :func:`_read_hierarchy` as it goes through the tokens ``(text, line)``: the
    fields of each node so far, the open blocks, a declared node waiting for its ``{``."""

    def __init__(self, tokens: list[tuple[str, int]], path: str):
        self.tokens, self.path = tokens, path
        self.nodes: list[dict] = []  # the fields of each Joint, filled in as the file goes
        self.stack: list[tuple[int, int]] = []  # (node index, line of its '{')
        self.pending: tuple[str, int, bool] | None = None  # a declared node waiting for its '{'
        self.column = 0
        self.offset_line: dict[int, int] = {}

    def line_rest(self, start: int) -> tuple[list[str], int]:
        """The tokens after ``start`` on the same line, and the index after them."""
        tokens = self.tokens
        no, j = tokens[start][1], start + 1
        while j < len(tokens) and tokens[j][1] == no and tokens[j][0] not in "{}":
            j += 1
        return [t for t, _ in tokens[start + 1:j]], j

    def declare(self, i: int, tok: str, word: str, no: int) -> int:
        """``ROOT name``, ``JOINT name`` or ``End Site`` at token ``i``; the index after it."""
        path, stack, nodes = self.path, self.stack, self.nodes
        if word == "END":
            rest, i = self.line_rest(i)
            if [t.upper() for t in rest] != ["SITE"]:
                raise FormatError(path, no, f"expected 'End Site', found {' '.join([tok] + rest)!r}")
            if not stack:
                raise FormatError(path, no, "End Site outside the ROOT's braces")
            self.pending = (f"{nodes[stack[-1][0]]['name']}:end", no, True)
            return i
        names, i = self.line_rest(i)
        if not names:
            raise FormatError(path, no, f"{tok} without a name")
        if word == "ROOT" and (stack or nodes):
            raise FormatError(path, no, "a second ROOT (only one skeleton per file is supported)"
                              if not stack else "ROOT inside a joint")
        if word == "JOINT" and not stack:
            raise FormatError(path, no, "JOINT outside the ROOT's braces")
        name = " ".join(names)
        if len(name) > MAX_NAME:
            raise FormatError(path, no, f"{tok} name {shown(name)}: at most {MAX_NAME} characters")
        self.pending = (name, no, False)
        return i

    def open(self, no: int) -> None:
        """A ``{``: the block of the node declared before it."""
        path, nodes = self.path, self.nodes
        if self.pending is None:
            raise FormatError(path, no, "'{' without a ROOT, JOINT or End Site before it")
        name, decl, end_site = self.pending
        parent = self.stack[-1][0] if self.stack else -1
        if parent >= 0 and nodes[parent]["end_site"]:
            raise FormatError(path, decl, "an End Site cannot have children")
        if len(nodes) == MAX_NODES:
            raise FormatError(path, decl, f"more than {MAX_NODES:,} nodes (End Sites included) in the hierarchy")
        nodes.append(dict(name=name, parent=parent, offset=None, channels=(), column=self.column, line=decl,
                          end_site=end_site))
        self.stack.append((len(nodes) - 1, no))
        self.pending = None

    def close(self, no: int) -> None:
        """A ``}``: the end of the innermost open block."""
        if not self.stack:
            raise FormatError(self.path, no, "unbalanced braces: '}' closes nothing")
        node = self.nodes[self.stack[-1][0]]
        if node["offset"] is None:
            what = "End Site" if node["end_site"] else f"joint {node['name']!r}"
            raise FormatError(self.path, node["line"], f"{what} has no OFFSET")
        self.stack.pop()

    def field(self, i: int, tok: str, word: str, no: int) -> int:
        """``OFFSET`` or ``CHANNELS`` of the innermost open node at token ``i``; the index after it."""
        path = self.path
        if not self.stack:
            raise FormatError(path, no, f"unexpected {tok!r} outside the ROOT's braces")
        idx = self.stack[-1][0]
        node = self.nodes[idx]
        if word == "OFFSET":
            values, i = self.line_rest(i)
            if node["offset"] is not None:
                raise FormatError(path, no, f"second OFFSET in {node['name']!r}")
            node["offset"] = _numbers(values, 3, "OFFSET", path, no)
            self.offset_line[idx] = no
            return i
        if word == "CHANNELS":
            values, i = self.line_rest(i)
            if node["end_site"]:
                raise FormatError(path, no, "an End Site has no CHANNELS")
            if node["channels"]:
                raise FormatError(path, no, f"second CHANNELS line in {node['name']!r}")
            if idx + 1 < len(self.nodes):
                raise FormatError(path, no, f"CHANNELS of {node['name']!r} after its child joints")
            node["channels"], node["column"] = _channels(values, path, no), self.column
            self.column += len(node["channels"])
            return i
        raise FormatError(path, no, f"unexpected {tok!r} in the hierarchy")


def _check_reach(nodes: list[dict], offset_line: dict[int, int], path: str) -> None:
    """Refuse offsets so large that a node's place overflows: every node's
    summed ``|OFFSET|`` from the root (the farthest any pose can put it) must
    be finite, as it is when the sum over all nodes is (one sum for the usual file)."""
    with np.errstate(over="ignore"):
        if np.isfinite(np.abs(np.array([node["offset"] for node in nodes])).sum()):
            return
        reach = np.zeros(len(nodes))
        for k, node in enumerate(nodes):
            reach[k] = np.abs(node["offset"]).sum() + (reach[node["parent"]] if node["parent"] >= 0 else 0.0)
            if not np.isfinite(reach[k]):
                raise FormatError(path, offset_line[k], f"OFFSET of {node['name']!r} is too large: its place overflows")


def _numbers(tokens: list[str], n: int, what: str, path: str, line: int) -> np.ndarray:
    if len(tokens) != n:
        raise FormatError(path, line, f"{what} needs {n} numbers, found {len(tokens)}")
    values = [to_float(t) for t in tokens]
    if None in values:
        raise FormatError(path, line, f"{what}: not a number in {shown(' '.join(tokens))}")
    if not all(map(math.isfinite, values)):
        raise FormatError(path, line, f"{what}: non-finite value in {shown(' '.join(tokens))}")
    return np.array(values)


def _channels(tokens: list[str], path: str, line: int) -> tuple[str, ...]:
    if not tokens or not is_whole(tokens[0]):
        raise FormatError(path, line, "CHANNELS needs a count, then that many channel names")
    count, names = to_whole(tokens[0]), tokens[1:]
    if count is None:
        raise FormatError(path, line, f"CHANNELS {shown(tokens[0])}: at most 6 channels per joint")
    if count != len(names):
        raise FormatError(path, line, f"CHANNELS says {count} but names {len(names)}")
    if count > 6:
        raise FormatError(path, line, f"CHANNELS {count}: at most 6 channels per joint")
    out = []
    for name in names:
        canonical = _CHANNELS.get(name.lower())
        if canonical is None:
            raise FormatError(path, line, f"unknown channel {name!r} (want {', '.join(CHANNEL_NAMES)})")
        if canonical in out:
            raise FormatError(path, line, f"channel {canonical} listed twice")
        out.append(canonical)
    return tuple(out)


def _read_motion_header(data: bytes, line0: int, path: str, fps_given: bool) -> tuple[tuple[int, int], float, int, bytes]:
    """``((frames, line of Frames:), frame_time, line of the first row, bytes
    from that row on)``; ``data`` starts at the ``MOTION`` line, line ``line0``."""
    frames = frame_time = None
    frames_line = 0
    pos, no = 0, line0
    while frames is None or frame_time is None:
        end = data.find(b"\n", pos)
        raw = data[pos:] if end < 0 else data[pos:end]
        text = raw.decode("latin-1").strip()
        if no == line0:
            text = text[len("MOTION"):].strip()
        if text:
            m_frames, m_time = _FRAMES.match(text), _FRAME_TIME.match(text)
            if m_frames and frames is None:
                value = m_frames.group(1)
                if not is_whole(value):
                    raise FormatError(path, no, f"Frames: wants a whole number, found {shown(value)}")
                frames, frames_line = to_whole(value), no
                if frames is None:
                    raise FormatError(path, no, f"Frames: {shown(value)} is too large")
                if frames == 0:
                    raise FormatError(path, no, "no frames (Frames: 0)")
            elif m_time and frame_time is None:
                value = m_time.group(1)
                frame_time = to_float(value)
                if frame_time is None:
                    raise FormatError(path, no, f"Frame Time: wants a number of seconds, found {shown(value)}")
                if not fps_given:
                    if not (np.isfinite(frame_time) and frame_time > 0):
                        raise FormatError(path, no, f"Frame Time: {shown(value)} is not a positive number of seconds "
                                                    "(give the rate with --fps)")
                    if not 1.0 / frame_time <= MAX_RATE:
                        raise FormatError(path, no, f"Frame Time: {shown(value)} s is a rate of over {MAX_RATE:,.0f} Hz "
                                                    "(give the rate with --fps)")
            else:
                want = "Frames:" if frames is None else "Frame Time:"
                raise FormatError(path, no, f"expected {want} after MOTION, found {text[:40]!r}")
        if end < 0:
            if frames is None or frame_time is None:
                raise FormatError(path, None, f"the MOTION section has no {'Frames:' if frames is None else 'Frame Time:'} line")
            return (frames, frames_line), frame_time, no + 1, b""
        pos, no = end + 1, no + 1
    return (frames, frames_line), frame_time, no, data[pos:]


def _read_rows(body: bytes, line0: int, n_channels: int, frames: tuple[int, int], path: str) -> np.ndarray:
    """The frame rows ``(frames, n_channels)`` of ``body`` (its first line is
    file line ``line0``); ``frames`` is the ``Frames:`` count and its line."""
    frames, frames_line = frames
    values = _rows_fast(body, n_channels)
    if values is None:
        values = _rows_by_line(body, line0, n_channels, path)
    if len(values) < frames:
        raise FormatError(path, frames_line, f"Frames: says {frames}, but the file holds only {len(values)} row(s) of values")
    if len(values) > frames:
        warnings.warn(f"{path}: {len(values) - frames} row(s) after the {frames} of Frames: are ignored")
        values = values[:frames]
    return values


def _check_magnitude(values: np.ndarray, skeleton: BVHSkeleton, body: bytes, line0: int) -> None:
    """Refuse a row value beyond :data:`MAX_VALUE`, naming its line, row, joint and channel."""
    big = np.abs(values) > MAX_VALUE
    if not big.any():
        return
    row, column = (int(k) for k in np.argwhere(big)[0])
    joint = next(j for j in skeleton.joints if j.column <= column < j.column + len(j.channels))
    rows = (no for no, raw in enumerate(body.split(b"\n"), line0) if raw.strip())
    line = next(no for k, no in enumerate(rows) if k == row)
    raise FormatError(skeleton.path, line, f"{joint.channels[column - joint.column]} of {joint.name!r} in frame row "
                                           f"{row + 1} is {values[row, column]:.6g}: beyond ±{MAX_VALUE:.0e}")


def _rows_fast(body: bytes, n_channels: int) -> np.ndarray | None:
    """Every non-blank line holds ``n_channels`` finite numbers: all parsed at
    once (the AMC reader's compiled parser), or None."""
    c = np.frombuffer(body, dtype=np.uint8)
    ws = c <= 32
    starts = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))
    ends = np.flatnonzero(~ws & np.concatenate((ws[1:], [True]))) + 1
    counts = np.bincount(np.searchsorted(np.flatnonzero(c == 10), starts))
    counts = counts[counts > 0]
    if n_channels == 0 or not np.all(counts == n_channels):
        return None
    numbers = np.empty(len(starts))
    if parse_numbers(c, starts, ends, numbers) >= 0 or not np.all(np.isfinite(numbers)):
        return None
    return numbers.reshape(-1, n_channels)


def _rows_by_line(body: bytes, line0: int, n_channels: int, path: str) -> np.ndarray:
    """Line-by-line parse that names the line of the first problem."""
    rows = []
    for no, raw in enumerate(body.split(b"\n"), line0):
        toks = raw.decode("latin-1").split()
        if not toks:
            continue
        if len(toks) != n_channels:
            raise FormatError(path, no, f"{len(toks)} values in frame row {len(rows) + 1}, expected {n_channels} (one per channel)")
        vals = [to_float(t) for t in toks]
        if None in vals:
            bad = toks[vals.index(None)]
            raise FormatError(path, no, f"non-numeric value {shown(bad)} in frame row {len(rows) + 1}")
        if not all(np.isfinite(vals)):
            bad = next(t for t, v in zip(toks, vals) if not np.isfinite(v))
            raise FormatError(path, no, f"non-finite value {shown(bad)} in frame row {len(rows) + 1}")
        rows.append(vals)
    return np.array(rows, dtype=np.float64).reshape(len(rows), n_channels)


def bvh_bytes(skeleton: BVHSkeleton, motion: BVHMotion, data: bytes | None = None, digits: int | None = None) -> bytes:
    """A BVH file of ``motion`` (a :class:`BVHMotion` of ``skeleton``, or a
    :meth:`~BVHMotion.slice` of one): ``HIERARCHY``, then ``MOTION`` with
    ``Frames:`` the motion's rows and ``Frame Time:`` the file's own (``1 /
    fps`` when the rate was given instead).

    With ``data``, the bytes of the file ``motion`` was read from: its
    hierarchy text and the motion's rows (file rows ``first_frame …``) are
    copied as written.  Without (or if ``data`` is not that file), the
    hierarchy is written from the joints (tab-indented ``ROOT``, ``JOINT``,
    ``End Site``) and every value as the shortest text of the same number
    (or to ``digits`` significant digits)."""
    frame_time = motion.frame_time
    if not (np.isfinite(frame_time) and frame_time > 0 and _rate(frame_time) == motion.fps):
        frame_time = 1.0 / motion.fps
    if data is not None:
        cut = _cut_rows(skeleton, motion, data, frame_time)
        if cut is not None:
            return cut
    lines = ["HIERARCHY"]
    children: dict[int, list[int]] = {}
    for i, joint in enumerate(skeleton.joints):
        children.setdefault(joint.parent, []).append(i)
    columns: list[int] = []

    def emit(i: int, depth: int) -> None:
        joint, pad = skeleton.joints[i], "\t" * depth
        lines.append(pad + ("End Site" if joint.end_site else f"{'ROOT' if joint.parent < 0 else 'JOINT'} {joint.name}"))
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {' '.join(number_text(v, digits) for v in joint.offset)}")
        if joint.channels:
            lines.append(f"{pad}\tCHANNELS {len(joint.channels)} {' '.join(joint.channels)}")
            columns.extend(range(joint.column, joint.column + len(joint.channels)))
        for child in children.get(i, []):
            emit(child, depth + 1)
        lines.append(pad + "}")

    for root in children.get(-1, []):
        emit(root, 0)
    lines += ["MOTION", f"Frames: {motion.n_frames}", f"Frame Time: {number_text(frame_time)}"]
    rows = np.asarray(motion.values, dtype=np.float64)[:, columns].tolist()
    lines += [" ".join(number_text(v, digits) for v in row) for row in rows]
    return ("\n".join(lines) + "\n").encode("latin-1")


def _cut_rows(skeleton: BVHSkeleton, motion: BVHMotion, data: bytes, frame_time: float) -> bytes | None:
    """The hierarchy text of the BVH file ``data`` and its rows ``first_frame
    …`` of ``motion`` as written, under a new ``MOTION`` header; ``None`` if
    ``data`` does not hold those rows of ``skeleton``'s channels."""
    try:
        parsed, _, _, _, body = _parse(motion.path, False, data)
    except FormatError:
        return None
    if parsed.n_channels != skeleton.n_channels:
        return None
    data = _line_feeds(data)
    header = data[:_MOTION.search(data).start()]
    newline = b"\r\n" if b"\r\n" in header else b"\n"
    rows = [line.rstrip(b"\r") for line in body.split(b"\n") if line.strip()]
    first = motion.first_frame - 1
    picked = rows[first:first + motion.n_frames]
    if first < 0 or len(picked) != motion.n_frames or any(len(r.split()) != skeleton.n_channels for r in picked):
        return None
    head = [b"MOTION", f"Frames: {motion.n_frames}".encode(), f"Frame Time: {number_text(frame_time)}".encode()]
    return header + newline.join(head + picked) + newline
