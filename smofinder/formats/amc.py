"""Reader for Acclaim Motion Capture files (AMC).

An AMC file holds optional header lines (``#`` comments, ``:FULLY-SPECIFIED``,
``:DEGREES`` / ``:RADIANS``), then frames: a line with the frame number alone,
then one line per moving bone, ``name v1 v2 …``, in the order of that bone's
ASF ``dof`` line (the root: its ``order`` line).

:func:`read_amc` has two paths that give the same result:

* a fast path for the usual file whose frames all list the same bones in the
  same order: one compiled pass over the bytes checks every frame's layout
  and bone names against the first frame's and parses the numbers straight
  into one table (:func:`smofinder.formats.textfile.plain_decimal` 8 bytes at a time for the usual
  token, :func:`~smofinder.formats.textfile.scan_number` for the others; exact as ``float()``);
* a line-by-line path for everything else (bones in a different order from
  frame to frame) and for finding the exact file line of any problem.

Problems raise :class:`FormatError` naming file and line.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smofinder.core.compiled import njit
from smofinder.core.constants import DEFAULT_FPS
from smofinder.formats.asf import Skeleton
from smofinder.core.errors import FormatError
from smofinder.formats.textfile import (MAX_VALUE, POW10, TOKEN_HARD, TOKEN_OK, hard_number, is_whole, number_text,
                                        plain_decimal, read_text_bytes, scan_number, shown, to_float, to_whole)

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
    fps: float = DEFAULT_FPS

    @property
    def n_frames(self) -> int:
        return len(self.values["root"])

    def slice(self, start: int, stop: int) -> "Motion":
        """Rows ``start:stop`` (0-based) as a new :class:`Motion`."""
        values = {name: v[start:stop] for name, v in self.values.items()}
        return Motion(self.path, values, self.angle_unit, self.first_frame + start, self.fps)


def _channels(skeleton: Skeleton) -> dict[str, tuple[str, ...]]:
    """Bone -> the channel names an AMC line of that bone carries."""
    return {name: ch for j, (name, ch) in enumerate(skeleton.joint_channels) if ch or j == 0}


def read_amc(path: str | Path, skeleton: Skeleton, fps: float = DEFAULT_FPS, data: bytes | None = None) -> Motion:
    """Read an AMC file of ``skeleton`` into a :class:`Motion` (``data``: the
    file's bytes, if the caller has read them already)."""
    path = str(path)
    data = read_text_bytes(path, "AMC", data)
    chans = _channels(skeleton)
    m = _FRAME_LINE.search(data)
    unit = None
    if m is not None:
        header = data[: m.start()]
        unit = _header_unit([ln.decode("latin-1") for ln in header.splitlines()], path)
        values = _read_fast(data, m, chans)
        if values is not None:
            first, values, largest = values
            if largest > MAX_VALUE:
                _check_magnitude(values, chans, first, path)
            return Motion(path, values, unit or skeleton.angle_unit, first, fps)
    first, values, unit = _read_lines(data, chans, path)
    _check_magnitude(values, chans, first, path)
    return Motion(path, values, unit or skeleton.angle_unit, first, fps)


def _check_magnitude(values: dict[str, np.ndarray], chans: dict[str, tuple[str, ...]], first: int, path: str) -> None:
    """Refuse a value beyond :data:`~smofinder.formats.textfile.MAX_VALUE`, naming its frame, bone and channel."""
    for bone, array in values.items():
        big = np.abs(array) > MAX_VALUE
        if big.any():
            row, column = (int(k) for k in np.argwhere(big)[0])
            raise FormatError(path, None, f"{bone} {chans[bone][column]} in frame {first + row} is "
                                          f"{array[row, column]:.6g}: beyond ±{MAX_VALUE:.0e}")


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


def _read_fast(data: bytes, first_line: re.Match,
               chans: dict[str, tuple[str, ...]]) -> tuple[int, dict[str, np.ndarray], float] | None:
    """Parse the frames from ``first_line`` (the first frame-number line) on
    if they all repeat the first frame's layout, or return None:
    ``(first frame number, values, the largest magnitude of a value)``.

    One compiled pass over the bytes (:func:`_frames_kernel`) checks every
    token against the first frame's layout and parses the numbers straight
    into a ``(frames, values)`` table; tokens outside the parser's exact
    range are then parsed by ``float()``."""
    at = first_line.start()
    second = _FRAME_LINE.search(data, first_line.end())
    layout = _first_frame_layout(data[at:second.start() if second else len(data)], chans)
    if layout is None:
        return None
    first_frame = to_whole(first_line.group().strip())
    if first_frame is None:  # too many digits: the line-by-line path says where
        return None
    c = np.frombuffer(data, dtype=np.uint8)[at:]  # no copy of the bytes
    names = [name.encode() for name, _ in layout]
    name_len = np.array([len(b) for b in names], dtype=np.int64)
    name_start = np.concatenate(([0], np.cumsum(name_len)[:-1])).astype(np.int64)
    counts = np.array([k for _, k in layout], dtype=np.int64)
    name_bytes = np.frombuffer(b"".join(names), dtype=np.uint8)
    n_values = int(counts.sum())
    # The fewest bytes a frame can take: its number, then every name and value
    # with one separator each.
    min_frame = 2 + int(name_len.sum()) + len(names) + 2 * n_values
    table = np.empty((len(c) // min_frame + 1, n_values))
    hard_start = np.empty(64, dtype=np.int64)
    while True:
        hard_end, hard_index = np.empty_like(hard_start), np.empty_like(hard_start)
        status, n, n_hard, largest = _frames_kernel(c, name_bytes, name_start, name_len, counts, float(first_frame),
                                                    table, hard_start, hard_end, hard_index, POW10)
        if status != _HARD_FULL:
            break
        hard_start = np.empty(len(c) // 2 + 1, dtype=np.int64)  # room for every token
    if status != _OK:
        return None
    if n_hard:
        flat = table.reshape(-1)
        for k in range(n_hard):
            flat[hard_index[k]] = hard_number(data[at + hard_start[k]:at + hard_end[k]])
        finite = np.all(np.isfinite(flat[hard_index[:n_hard]]))
        largest = max(largest, float(np.abs(flat[hard_index[:n_hard]]).max()))
        del flat  # no view of the table may outlive its resize below
        if not finite:
            return None
    table.resize((n, n_values), refcheck=False)  # give back the rows not needed (in place: no copy)
    # Column blocks of one table (views, not copies): forward kinematics reads the table itself.
    values, col = {}, 0
    for name, k in layout:
        values[name] = table[:, col:col + k]
        col += k
    return first_frame, values, largest


_OK, _MISMATCH, _HARD_FULL = 0, 1, 2


@njit(cache=True, nogil=True, inline="always")
def _skip_space(buf, pos):
    n = buf.shape[0]
    while pos < n and buf[pos] <= 32:
        pos += 1
    return pos


@njit(cache=True, nogil=True, inline="always")
def _is_name(byte):
    """Whether a token starting with ``byte`` is a name (an ASCII letter or ``_``) rather than a number."""
    lower = byte | 0x20
    return (97 <= lower <= 122) or byte == 95


@njit(cache=True, nogil=True, error_model="numpy")  # no zero test on the divisions by powers of ten
def _frames_kernel(buf, name_bytes, name_start, name_len, counts, first_frame, table,
                   hard_start, hard_end, hard_index, pow10):
    """Whitespace-separated tokens of ``buf``, frame after frame: the frame's
    number (``first_frame`` + frame index), then per bone of the layout its
    name and ``counts`` numbers, into row ``frame`` of ``table``.  Numbers
    beyond the exact parser go to ``hard_*`` (start, end, flat index into
    ``table``).  Returns ``(status, n_frames, n_hard, the largest |value|
    parsed)``: ``_MISMATCH`` for any token that does not fit, ``_HARD_FULL``
    if ``hard_*`` ran out of room."""
    n = buf.shape[0]
    n_values = table.shape[1]
    frame, n_hard, pos, largest = 0, 0, 0, 0.0
    while True:
        pos = _skip_space(buf, pos)
        if pos == n:
            return _OK, frame, n_hard, largest
        if frame == table.shape[0] or _is_name(buf[pos]):
            return _MISMATCH, frame, n_hard, largest
        status, value, pos = scan_number(buf, pos, pow10)
        if status != TOKEN_OK or value != first_frame + frame:
            return _MISMATCH, frame, n_hard, largest
        col = 0
        for b in range(counts.shape[0]):
            pos = _skip_space(buf, pos)
            length, at = name_len[b], name_start[b]
            if pos + length > n or (pos + length < n and buf[pos + length] > 32):
                return _MISMATCH, frame, n_hard, largest
            for k in range(length):
                if buf[pos + k] != name_bytes[at + k]:
                    return _MISMATCH, frame, n_hard, largest
            pos += length
            for _ in range(counts[b]):
                pos = _skip_space(buf, pos)
                if pos == n or _is_name(buf[pos]):
                    return _MISMATCH, frame, n_hard, largest
                start = pos
                status, value, pos = plain_decimal(buf, pos, pow10)  # the usual token, 8 bytes at a time
                if status != TOKEN_OK:
                    status, value, pos = scan_number(buf, start, pow10)
                if status == TOKEN_OK:
                    table[frame, col] = value
                    largest = max(largest, abs(value))
                elif status == TOKEN_HARD:
                    if n_hard == hard_start.shape[0]:
                        return _HARD_FULL, frame, n_hard, largest
                    hard_start[n_hard], hard_end[n_hard], hard_index[n_hard] = start, pos, frame * n_values + col
                    n_hard += 1
                else:
                    return _MISMATCH, frame, n_hard, largest
                col += 1
        frame += 1


def _first_frame_layout(body: bytes, chans: dict[str, tuple[str, ...]]) -> list[tuple[str, int]] | None:
    """``[(bone, n_values), …]`` of the first frame (``body``: its lines, from its number's), if it is complete and valid."""
    layout: list[tuple[str, int]] = []
    for line in body.splitlines()[1:]:
        toks = line.split()
        if not toks:
            continue
        name = toks[0].decode("latin-1")
        if name not in chans or len(toks) - 1 != len(chans[name]) or any(b == name for b, _ in layout):
            return None
        layout.append((name, len(toks) - 1))
    return layout if len(layout) == len(chans) else None


def _read_lines(data: bytes, chans: dict[str, tuple[str, ...]], path: str) -> tuple[int, dict[str, np.ndarray], str | None]:
    """Line-by-line parse with exact error locations (any bone order)."""
    lines = data.splitlines()
    header_end = next((i for i, ln in enumerate(lines) if is_whole(ln.strip())), None)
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
        if len(toks) == 1 and is_whole(toks[0]):
            number = to_whole(toks[0])
            if number is None:
                raise FormatError(path, no, f"frame number {shown(toks[0])} is too large")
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
        vals = [to_float(t) for t in toks[1:]]
        if None in vals:
            bad = toks[1 + vals.index(None)]
            raise FormatError(path, no, f"non-numeric value {shown(bad)} for bone {name!r}")
        if not all(np.isfinite(vals)):
            bad = next(t for t, v in zip(toks[1:], vals) if not np.isfinite(v))
            raise FormatError(path, no, f"non-finite value {shown(bad)} for bone {name!r}")
        rows[name].append(vals)
        seen.add(name)
    close_frame()
    values = {name: np.array(r, dtype=np.float64).reshape(-1, len(chans[name])) for name, r in rows.items()}
    return first_frame, values, unit



def amc_bytes(skeleton: Skeleton, motion: Motion, data: bytes | None = None, digits: int | None = None) -> bytes:
    """An AMC file of ``motion`` (a :class:`Motion` of ``skeleton``, or a
    :meth:`~Motion.slice` of one), its frames numbered from 1.

    With ``data``, the bytes of the file ``motion`` was read from: the file's
    header lines (comments, ``:FULLY-SPECIFIED``, ``:DEGREES``) and the lines
    of the motion's frames are copied as written, only the frame numbers
    change.  Without (or if ``data`` is not that file), the values are
    written: every number as the shortest text of the same value (or to
    ``digits`` significant digits), bones in the order of ``motion.values``,
    with the header ``:FULLY-SPECIFIED`` and the angle unit."""
    if data is not None:
        cut = _cut_frames(data, motion.first_frame, motion.n_frames)
        if cut is not None:
            return cut
    lines = ["# AMC motion written by SMoFinder", ":FULLY-SPECIFIED", ":DEGREES" if motion.angle_unit == "deg" else ":RADIANS"]
    columns = {name: values.tolist() for name, values in motion.values.items()}
    for i in range(motion.n_frames):
        lines.append(str(i + 1))
        for name, rows in columns.items():
            lines.append(" ".join([name, *(number_text(v, digits) for v in rows[i])]))
    return ("\n".join(lines) + "\n").encode("latin-1")


def _cut_frames(data: bytes, first: int, n_frames: int) -> bytes | None:
    """The header of the AMC file ``data`` and the lines of its frames
    ``first .. first + n_frames - 1`` (file numbers), renumbered from 1;
    ``None`` if ``data`` does not hold those frames."""
    if b"\n" not in data:
        data = data.replace(b"\r", b"\n")  # CR-only line ends
    marks = list(_FRAME_LINE.finditer(data))
    if not marks:
        return None
    file_first = to_whole(marks[0].group().strip())
    at = None if file_first is None else first - file_first
    if at is None or at < 0 or at + n_frames > len(marks):
        return None
    newline = b"\r\n" if marks[0].group().endswith(b"\r") else b"\n"
    out = [data[:marks[0].start()]]
    for k in range(n_frames):
        mark = marks[at + k]
        end = marks[at + k + 1].start() if at + k + 1 < len(marks) else len(data)
        if to_whole(mark.group().strip()) != first + k:
            return None  # not the numbers the reader read: not that file
        cr = b"\r" if mark.group().endswith(b"\r") else b""
        out.append(str(k + 1).encode() + cr + data[mark.end():end])
    if not out[-1].endswith(b"\n"):
        out.append(newline)
    return b"".join(out)
