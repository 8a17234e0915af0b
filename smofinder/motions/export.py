"""Exporting a passage of a motion, or a whole motion, as a motion file: an
AMC file with its ASF skeleton beside it, or a BVH file.

The frames ``start..end`` are the source file's own numbers, 1-based and
inclusive, as everywhere (a BVH file's rows: row 1 is not there when its
T-pose row was dropped).  The exported file holds just those frames,
numbered from 1 (an AMC file's frame ``k`` is the source's frame ``start +
k - 1``; a BVH file has no numbers, its rows count from 1), and the skeleton
unchanged:

* AMC → AMC: the source's header lines and the lines of its frames as
  written (only the frame numbers change), and beside it the ASF file's
  text unchanged (an upload, whose files are gone, is written from what the
  readers parsed: the same numbers);
* BVH → BVH: the source's hierarchy text and its rows as written, under
  ``Frames:`` the number of rows and ``Frame Time:`` the source's;
* AMC → BVH and BVH → AMC + ASF: converted (:mod:`smofinder.kinematics.convert`),
  the joints in the same places in every frame;
* a glTF or FBX take → BVH (or AMC + ASF): the skeleton and frames it is
  read into (the BVH shapes, :mod:`smofinder.formats.gltf`, :mod:`smofinder.formats.fbx`),
  written as a BVH file (or converted as a BVH file is).

Files are written atomically (:func:`smofinder.formats.textfile.write_atomic`):
a reader never sees half a file, and a failed export changes nothing.  An
export never replaces its source motion or skeleton file, nor any existing
file unless ``force``.  Problems raise :class:`ExportError` with one line.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from smofinder.core.errors import ExportError
from smofinder.formats.amc import amc_bytes
from smofinder.formats.asf import asf_text
from smofinder.formats.bvh import BVHOptions, bvh_bytes
from smofinder.formats.textfile import write_atomic
from smofinder.kinematics.convert import asf_to_bvh, bvh_to_asf
from smofinder.formats.library import MULTI_TAKE, file_of
from smofinder.motions.load import AnyMotion, AnySkeleton, format_of, read_clip

#: Output suffix -> the format written.
SUFFIXES = {".amc": "amc", ".bvh": "bvh"}
#: ``(from, to)`` formats an export converts between (same-format exports copy the text).
CONVERSIONS = (("amc", "amc"), ("bvh", "bvh"), ("amc", "bvh"), ("bvh", "amc"))
#: Significant digits of a converted file's numbers (a point moves by about 1e-12 of the body's size).
CONVERTED_DIGITS = 12


@dataclass(frozen=True)
class Exported:
    """What :func:`export_passage` wrote: ``files`` (the motion file, then an
    AMC's ASF), its ``format``, the source's frames ``start..end`` and
    whether the motion was ``converted`` from the other format."""

    files: tuple[Path, ...]
    format: str
    start: int
    end: int
    converted: bool

    @property
    def n_frames(self) -> int:
        return self.end - self.start + 1


def frame_range(motion: AnyMotion, start: int | None, end: int | None, name: str | None = None) -> tuple[int, int]:
    """``start..end`` (default: the first and last frame) checked against the
    motion's frames (file numbers), or :class:`ExportError`."""
    first, last = motion.first_frame, motion.first_frame + motion.n_frames - 1
    start = first if start is None else int(start)
    end = last if end is None else int(end)
    if start > end:
        raise ExportError(f"frame range {start}:{end} is reversed")
    if start < first or end > last:
        hint = (" (row 1, a T-pose, was dropped: read it with tpose 'keep' to export it)"
                if start < first and getattr(motion, "tpose_dropped", False) else "")
        raise ExportError(f"frame range {start}:{end} is outside {name or Path(motion.path).name}'s frames "
                          f"{first}..{last}{hint}")
    return start, end


def passage_files(skeleton: AnySkeleton, motion: AnyMotion, start: int, end: int, fmt: str,
                  data: bytes | None = None, asf_data: bytes | None = None) -> dict[str, bytes]:
    """The files of frames ``start..end`` (file numbers) of a motion in
    format ``fmt``: ``{"amc": …, "asf": …}`` or ``{"bvh": …}``.  ``data``
    are the bytes of the motion's file, ``asf_data`` those of an AMC's
    skeleton file: a same-format export copies their text (without, it
    writes the parsed values, the same numbers)."""
    source = format_of(skeleton)
    if source in MULTI_TAKE:  # a glTF or FBX take, read into the BVH shapes: written as a BVH file would be
        source, data = "bvh", None
    if (source, fmt) not in CONVERSIONS:
        raise ExportError(f"unknown export format {fmt!r} (exports: "
                          + ", ".join(f"{a.upper()} to {b.upper()}" for a, b in CONVERSIONS) + ")")
    start, end = frame_range(motion, start, end)
    clip = motion.slice(start - motion.first_frame, end - motion.first_frame + 1)
    if source == fmt == "amc":
        return {"amc": amc_bytes(skeleton, clip, data),
                "asf": asf_data if asf_data is not None else asf_text(skeleton).encode("latin-1")}
    if source == fmt == "bvh":
        return {"bvh": bvh_bytes(skeleton, clip, data)}
    if fmt == "bvh":
        return {"bvh": bvh_bytes(*asf_to_bvh(skeleton, clip), digits=CONVERTED_DIGITS)}
    asf, amc = bvh_to_asf(skeleton, clip)
    return {"amc": amc_bytes(asf, amc, digits=CONVERTED_DIGITS), "asf": asf_text(asf).encode("latin-1")}


def output_paths(out: str | Path) -> dict[str, Path]:
    """The files an export to ``out`` writes: ``{"bvh": OUT.bvh}``, or
    ``{"amc": OUT.amc, "asf": OUT.asf}`` (:class:`ExportError` for another suffix)."""
    out = Path(out)
    fmt = SUFFIXES.get(out.suffix.lower())
    if fmt is None:
        raise ExportError(f"{out}: the suffix says the format: .amc (its .asf is written beside it) or .bvh, "
                          f"not {out.suffix or 'none'!r}")
    return {"bvh": out} if fmt == "bvh" else {"amc": out, "asf": out.with_suffix(".asf")}


def _same_file(a: Path, b: str | Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == Path(b).resolve()


def export_motion(skeleton: AnySkeleton, motion: AnyMotion, start: int | None, end: int | None, out: str | Path, *,
                  force: bool = False, data: bytes | None = None, asf_data: bytes | None = None) -> Exported:
    """Write frames ``start..end`` (file numbers; ``None``: the first, the
    last) of a motion read already to ``out`` (``.amc``, with ``OUT.asf``
    beside it, or ``.bvh``); ``data`` and ``asf_data``: see :func:`passage_files`."""
    paths = output_paths(out)
    sources = [motion.path, skeleton.path]
    for path in paths.values():
        if any(_same_file(path, s) for s in sources):
            raise ExportError(f"{path} is the source's own file: an export never replaces it (choose another name)")
        if path.is_dir():
            raise ExportError(f"{path} is a folder")
        if not path.parent.is_dir():
            raise ExportError(f"{path}: no folder {path.parent}")
        if path.exists() and not force:
            raise ExportError(f"{path} exists (force replaces it: --force)")
    fmt = next(iter(paths))
    start, end = frame_range(motion, start, end)
    files = passage_files(skeleton, motion, start, end, fmt, data, asf_data)
    try:
        write_atomic({paths[kind]: files[kind] for kind in paths})
    except OSError as e:
        raise ExportError(f"cannot write {out}: {e.strerror or e}") from None
    return Exported(tuple(paths.values()), fmt, start, end, converted=fmt != format_of(skeleton))  # glTF, FBX: always


def export_passage(source: str | Path, start: int | None, end: int | None, out: str | Path,
                   asf: str | Path | None = None, *, fps: float | None = None, bvh: BVHOptions | None = None,
                   force: bool = False) -> Exported:
    """Export frames ``start..end`` (the file's numbers, 1-based, inclusive;
    a BVH file's rows; ``None``: the first, the last) of the motion file
    ``source`` (AMC or BVH) to ``out``: ``OUT.amc`` and ``OUT.asf``, or
    ``OUT.bvh``, the format from the suffix (module docstring).  ``asf`` is
    an AMC's skeleton (default: the ``.asf`` beside it), ``fps`` and ``bvh``
    how the source is read (:func:`smofinder.motions.load.read_clip`); ``force``
    replaces existing files (never the source's)."""
    source = Path(source)
    output_paths(out)  # a bad suffix is said before the source is read
    try:
        data = Path(file_of(source)).read_bytes()
    except OSError as e:
        raise ExportError(f"cannot read {source}: {e.strerror or e}") from None
    skeleton, motion = read_clip(source, None, asf, fps, bvh)
    asf_data = None
    if format_of(skeleton) == "amc":
        try:
            asf_data = Path(skeleton.path).read_bytes()
        except OSError:
            asf_data = None  # written from the parsed skeleton
    return export_motion(skeleton, motion, start, end, out, force=force, data=data, asf_data=asf_data)
