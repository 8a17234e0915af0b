"""Reader for Acclaim Motion Capture files (AMC).

An AMC file holds optional header lines (``#`` comments, ``:FULLY-SPECIFIED``,
``:DEGREES`` / ``:RADIANS``), then frames: a line with the frame number alone,
then one line per moving bone, ``name v1 v2 …``, in the order of that bone's
ASF ``dof`` line (the root: its ``order`` line).

:func:`read_amc` has two paths that give the same result:

* a fast, vectorized path for the usual file whose frames all list the same
  bones in the same order: the bytes are tokenized with numpy, the layout of
  every frame and every bone name are checked against the first frame's, and
  all numbers are parsed by one compiled loop (:func:`smofinder.textfile.parse_numbers`);
* a line-by-line path for everything else (bones in a different order from
  frame to frame) and for finding the exact file line of any problem.

Problems raise :class:`FormatError` naming file and line.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .asf import Skeleton
from .errors import FormatError
from .textfile import is_float, parse_numbers, read_text_bytes

_FRAME_LINE = re.compile(rb"^[ \t]*\d+[ \t]*\r?$", re.M)


@dataclass
class Motion:
    """One AMC recording.

    ``values`` maps each moving bone (and ``"root"``) to its channel values
    ``(n_frames, n_channels)`` as written in the file, columns in the order
    of the bone's ASF ``dof`` line (the root: its ``order`` line).
    ``angle_unit`` (``"deg"`` or ``"rad"``) is the unit of the rotation
    values, from the AMC header or, without one, the ASF.  ``first_frame`` is
    the file's number of its first frame (1 in the CMU and HDM05 files), so
    array row ``i`` is file frame ``first_frame + i``.  ``fps`` is not stored
    in AMC files; it is the reader's setting.
    """

    path: str
    values: dict[str, np.ndarray]
    angle_unit: str
    first_frame: int = 1
    fps: float = 120.0

    @property
    def n_frames(self) -> int:
        return len(self.values["root"])

    def slice(self, start: int, stop: int) -> "Motion":
        """Rows ``start:stop`` (0-based) as a new :class:`Motion`."""
        values = {name: v[start:stop] for name, v in self.values.items()}
        return Motion(self.path, values, self.angle_unit, self.first_frame + start, self.fps)


def _channels(skeleton: Skeleton) -> dict[str, tuple[str, ...]]:
    """Bone -> the channel names an AMC line of that bone carries."""
    chans = {"root": skeleton.root_order}
    chans.update({b.name: b.dof for b in skeleton.bones if b.dof})
    return chans


def read_amc(path: str | Path, skeleton: Skeleton, fps: float = 120.0) -> Motion:
    """Read an AMC file of ``skeleton`` into a :class:`Motion`."""
    path = str(path)
    data = read_text_bytes(path, "AMC")
    chans = _channels(skeleton)
    m = _FRAME_LINE.search(data)
    unit = None
    if m is not None:
        header = data[: m.start()]
        unit = _header_unit(header.decode("latin-1").splitlines(), path)
        values = _read_fast(data[m.start():], chans)
        if values is not None:
            first, values = values
            return Motion(path, values, unit or skeleton.angle_unit, first, fps)
    first, values, unit = _read_lines(data, chans, path)
    return Motion(path, values, unit or skeleton.angle_unit, first, fps)


def _header_unit(lines: list[str], path: str, offset: int = 0) -> str | None:
    """The angle unit a header states (``None`` if none); rejects stray lines."""
    unit = None
    for no, line in enumerate(lines, offset + 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if not s.startswith(":"):
            raise FormatError(path, no, f"unexpected line before the first frame: {s[:40]!r}")
        word = s.split()[0].upper()
        if word == ":DEGREES":
            unit = "deg"
        elif word == ":RADIANS":
            unit = "rad"
    return unit


def _read_fast(body: bytes, chans: dict[str, tuple[str, ...]]) -> tuple[int, dict[str, np.ndarray]] | None:
    """Parse frames that all repeat the first frame's layout, or return None."""
    layout = _first_frame_layout(body, chans)
    if layout is None:
        return None
    c = np.frombuffer(body, dtype=np.uint8)
    ws = c <= 32
    starts = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))
    ends = np.flatnonzero(~ws & np.concatenate((ws[1:], [True]))) + 1
    lower = c[starts] | 0x20  # ASCII letters to lower case
    is_name = ((lower >= ord("a")) & (lower <= ord("z"))) | (c[starts] == ord("_"))

    pattern = [False]
    for _, k in layout:
        pattern += [True] + [False] * k
    per_frame = len(pattern)
    if len(starts) % per_frame:
        return None
    n = len(starts) // per_frame
    if not np.array_equal(is_name.reshape(n, per_frame), np.broadcast_to(pattern, (n, per_frame))):
        return None

    # The names: same lengths and same bytes as the first frame's, in every frame.
    names = [name.encode() for name, _ in layout]
    lengths = np.array([len(b) for b in names])
    name_starts = starts[is_name].reshape(n, len(names))
    name_ends = ends[is_name].reshape(n, len(names))
    if not np.array_equal(name_ends - name_starts, np.broadcast_to(lengths, name_starts.shape)):
        return None
    column = np.repeat(np.arange(len(names)), lengths)
    offset = np.concatenate([np.arange(k) for k in lengths])
    expected = np.frombuffer(b"".join(names), dtype=np.uint8)
    if not np.array_equal(c[name_starts[:, column] + offset], np.broadcast_to(expected, (n, len(expected)))):
        return None

    # Parse every number at once.
    numbers = np.empty(int((~is_name).sum()))
    if parse_numbers(c, starts[~is_name], ends[~is_name], numbers) >= 0 or not np.all(np.isfinite(numbers)):
        return None
    n_values = 1 + sum(k for _, k in layout)
    table = numbers.reshape(n, n_values)
    frames = table[:, 0]
    first_frame = int(frames[0]) if frames[0] == int(frames[0]) else None
    if first_frame is None or not np.array_equal(frames, first_frame + np.arange(n)):
        return None
    values, col = {}, 1
    for name, k in layout:
        values[name] = table[:, col:col + k].copy()
        col += k
    return first_frame, values


def _first_frame_layout(body: bytes, chans: dict[str, tuple[str, ...]]) -> list[tuple[str, int]] | None:
    """``[(bone, n_values), …]`` of the first frame, if it is complete and valid."""
    layout: list[tuple[str, int]] = []
    for line in body[:65536].splitlines()[1:]:
        toks = line.split()
        if not toks:
            continue
        if len(toks) == 1 and toks[0].isdigit():
            break
        name = toks[0].decode("latin-1")
        if name not in chans or len(toks) - 1 != len(chans[name]) or any(b == name for b, _ in layout):
            return None
        layout.append((name, len(toks) - 1))
    return layout if len(layout) == len(chans) else None


def _read_lines(data: bytes, chans: dict[str, tuple[str, ...]], path: str) -> tuple[int, dict[str, np.ndarray], str | None]:
    """Line-by-line parse with exact error locations (any bone order)."""
    lines = data.splitlines()
    header_end = next((i for i, ln in enumerate(lines) if ln.strip().isdigit()), None)
    if header_end is None:
        _header_unit([ln.decode("latin-1") for ln in lines], path)
        raise FormatError(path, None, "no frames (no frame-number line found)")
    unit = _header_unit([ln.decode("latin-1") for ln in lines[:header_end]], path)

    rows: dict[str, list[list[float]]] = {name: [] for name in chans}
    first_frame = None
    frame_no, frame_line, seen = None, 0, set()

    def close_frame() -> None:
        missing = [b for b in chans if b not in seen]
        if missing:
            what = "truncated frame" if len(seen) else "empty frame"
            raise FormatError(path, frame_line, f"{what} {frame_no}: missing bone(s) {', '.join(missing)}")

    for no, raw in enumerate(lines[header_end:], header_end + 1):
        toks = raw.decode("latin-1").split()
        if not toks:
            continue
        if len(toks) == 1 and toks[0].isdigit():
            number = int(toks[0])
            if frame_no is not None:
                close_frame()
                if number != frame_no + 1:
                    raise FormatError(path, no, f"frame {number} follows frame {frame_no} (frames must be contiguous)")
            else:
                first_frame = number
            frame_no, frame_line, seen = number, no, set()
            continue
        name = toks[0]
        if name not in chans:
            if name.startswith("#") or name.startswith(":"):
                raise FormatError(path, no, f"header line inside the frames: {raw.decode('latin-1').strip()[:40]!r}")
            raise FormatError(path, no, f"unknown bone {name!r} (not in the skeleton, or it has no dof)")
        if name in seen:
            raise FormatError(path, no, f"bone {name!r} listed twice in frame {frame_no}")
        want = len(chans[name])
        if len(toks) - 1 != want:
            raise FormatError(path, no, f"bone {name!r} has {len(toks) - 1} values, expected {want} ({' '.join(chans[name])})")
        try:
            vals = [float(t) for t in toks[1:]]
        except ValueError:
            bad = next(t for t in toks[1:] if not is_float(t))
            raise FormatError(path, no, f"non-numeric value {bad!r} for bone {name!r}") from None
        if not all(np.isfinite(vals)):
            raise FormatError(path, no, f"non-finite value for bone {name!r}: {' '.join(toks[1:])}")
        rows[name].append(vals)
        seen.add(name)
    close_frame()
    values = {name: np.array(r, dtype=np.float64).reshape(-1, len(chans[name])) for name, r in rows.items()}
    return first_frame, values, unit

