"""The motions the API keeps read: an indexed motion or an upload (:class:`Source`), the uploads (:class:`Uploads`), and the bounds on both."""
from __future__ import annotations

import logging
import secrets
import shutil
import tempfile
import threading
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from smofinder.core.errors import FormatError, SkeletonMismatch
from smofinder.formats.amc import read_amc
from smofinder.formats.asf import read_asf
from smofinder.formats.gltf import GLTF_SUFFIXES, external_buffers
from smofinder.motions.load import AnyMotion, AnySkeleton, format_of, read_bvh
from smofinder.core.constants import DEFAULT_FPS
from smofinder.render import Figure, figure
from smofinder.web.validation import UPLOAD_ID, ApiError, one_line_short, shown

log = logging.getLogger("smofinder.web")


MAX_UPLOADS = 16


MAX_UPLOAD_BYTES = 256 << 20  # parsed motions and joint positions of all uploads


MAX_SOURCES = 32


MAX_SOURCE_BYTES = 256 << 20  # the same of the indexed motions kept read


KEEP_POSITIONS = 4  # of each: uploads, indexed motions




MAX_UPLOAD_WORK = 4_000_000  # frames × joints of an upload's motion (what its positions and features cost)




POINTS_BLOCK = 1 << 20  # joint positions computed at once for a larger one
MIN_FPS, MAX_FPS = 1.0, 100_000.0  # the frame rates an upload may have (a query samples the clip by time)


@dataclass
class Source:
    """A motion the API can play or query with: an indexed one or an upload."""

    key: str
    name: str
    skeleton: AnySkeleton
    motion: AnyMotion
    description: str = ""

    @property
    def format(self) -> str:
        return format_of(self.skeleton)

    @property
    def motion_id(self) -> int | None:
        """The indexed motion's id; ``None`` for an upload."""
        return int(self.key[1:]) if self.key.startswith("m") else None

    @cached_property
    def figure(self) -> Figure:
        """What is drawn of the skeleton, and how it is turned y-up."""
        return figure(self.skeleton)

    @cached_property
    def points(self) -> np.ndarray:
        """World positions (y up, file units) of the figure's joints in every frame (computed once)."""
        return self.figure.points(self.skeleton, self.motion)

    @cached_property
    def values_nbytes(self) -> int:
        values = self.motion.values
        return sum(v.nbytes for v in values.values()) if isinstance(values, dict) else values.nbytes

    def rows_points(self, rows: np.ndarray) -> np.ndarray:
        """The figure's points of array rows ``rows`` (ascending, evenly spaced), computed a
        block of about :data:`POINTS_BLOCK` joint positions at a time (none kept)."""
        step = int(rows[1] - rows[0]) if len(rows) > 1 else 1
        per_block = max(1, POINTS_BLOCK // (len(self.skeleton.joint_names) * step))
        blocks = []
        for i in range(0, len(rows), per_block):
            first, last = int(rows[i]), int(rows[min(i + per_block, len(rows)) - 1])
            blocks.append(self.figure.points(self.skeleton, self.motion.slice(first, last + 1))[::step])
        return np.concatenate(blocks)

    def nbytes(self) -> int:
        """Bytes of the motion's values and, once computed, of its joint positions."""
        points = self.__dict__.get("points")
        return self.values_nbytes + (points.nbytes if points is not None else 0)

    def drop_points(self) -> None:
        """Forget the joint positions (computed again when next asked for)."""
        self.__dict__.pop("points", None)

    @property
    def last_frame(self) -> int:
        return self.motion.first_frame + self.motion.n_frames - 1

    def check_range(self, start: int, end: int) -> None:
        if start > end:
            raise ApiError(400, f"frame range {start}:{end} is reversed")
        if start < self.motion.first_frame or end > self.last_frame:
            raise ApiError(400, f"frame range {start}:{end} is outside {self.name}'s frames "
                                f"{self.motion.first_frame}..{self.last_frame}")


def trim(items: OrderedDict, max_count: int, max_bytes: int) -> list:
    """Forget the joint positions of all but the :data:`KEEP_POSITIONS` last
    sources of ``items`` (and of more, oldest first, while they hold more than
    ``max_bytes``), then drop the first ones until at most ``max_count`` are
    left holding at most ``max_bytes`` (the last one always stays); the
    dropped keys."""
    sources = list(items.values())
    for source in sources[:-KEEP_POSITIONS]:
        source.drop_points()
    total = sum(source.nbytes() for source in sources)
    for source in sources[:-1]:  # over budget: forget positions first, the oldest first
        if total <= max_bytes:
            break
        total -= source.nbytes()
        source.drop_points()
        total += source.nbytes()
    dropped = []
    while len(items) > 1 and (len(items) > max_count or total > max_bytes):
        key, old = items.popitem(last=False)
        total -= old.nbytes()
        dropped.append(key)
    return dropped


def gone(name: str) -> ApiError:
    """The 410 of an indexed motion whose file is no longer what was indexed (no path in it)."""
    return ApiError(410, f"{name}: its file has changed since it was indexed, or is gone; rebuild the index")


def megabytes(n: int) -> str:
    return f"{n / (1 << 20):.3g} MB"


def encoded(text: str, field: str) -> bytes:
    try:
        return text.encode("utf-8")
    except UnicodeEncodeError as e:
        raise ApiError(400, f"upload refused: '{field}' holds {shown(e.object[e.start:e.end])} at character "
                            f"{e.start}, which is not text (a lone surrogate)") from None


class Uploads:
    """Uploaded clips (an AMC with its ASF, a BVH file, or a glTF or GLB file), read from a private
    temporary folder; at most ``max_count`` (:data:`MAX_UPLOADS`) holding at
    most ``max_bytes`` (:data:`MAX_UPLOAD_BYTES`) of motion data and joint
    positions are kept (the least recently used is dropped first)."""

    def __init__(self, max_count: int = MAX_UPLOADS, max_bytes: int = MAX_UPLOAD_BYTES):
        self.folder = Path(tempfile.mkdtemp(prefix="smofinder-uploads-"))
        self.max_count = max_count
        self.max_bytes = max_bytes
        self._items: OrderedDict[str, Source] = OrderedDict()
        self._lock = threading.Lock()

    def add(self, name: str, motion_text: str | bytes, asf_text: str | None = None, mapping_text: str | None = None,
            mapping_name: str = "mapping.json", fbx: bool = False) -> Source:
        """Store and read a clip: an AMC text with its ASF text, or (no
        ``asf_text``) a BVH text, or the bytes of a glTF or GLB file (GLB when
        they begin ``glTF``; a ``.gltf`` must embed its buffers as ``data:``
        URIs: no file beside it is opened) or of an FBX file (``fbx``: its
        first take that moves), read as :func:`smofinder.read_bvh`
        reads a file by default (T-pose row, up axis and shipped mapping found),
        with the mapping file ``mapping_text`` (JSON, or TOML when
        ``mapping_name`` ends in ``.toml``) tried first when given.  Any failure
        to read it is a 400 (413: too large to keep) with a one-line message
        naming no path of the server; so is a rig no mapping fits (its query
        could not work)."""
        gltf = isinstance(motion_text, bytes)
        motion_data = motion_text if gltf else encoded(motion_text, "bvh" if asf_text is None else "amc")
        asf_data = None if asf_text is None else encoded(asf_text, "asf")
        mapping_data = None if mapping_text is None else encoded(mapping_text, "mapping")
        token = secrets.token_hex(8)
        folder = self.folder / token
        folder.mkdir()
        clip = "clip.fbx" if fbx else ("clip.glb" if motion_data[:4] == b"glTF" else "clip.gltf") if gltf else \
            "clip.bvh" if asf_text is None else "clip.amc"
        asf_path, motion_path = folder / "skeleton.asf", folder / clip
        mapping_path = folder / ("mapping.toml" if mapping_name.lower().endswith(".toml") else "mapping.json")
        try:
            motion_path.write_bytes(motion_data)
            del motion_data
            if asf_data is not None:
                asf_path.write_bytes(asf_data)
            if mapping_data is not None:
                mapping_path.write_bytes(mapping_data)
            skeleton, motion = self._read(name, motion_path, None if asf_data is None else asf_path,
                                          None if mapping_data is None else (mapping_path, mapping_name))
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        work = motion.n_frames * len(skeleton.joint_names)
        if work > MAX_UPLOAD_WORK:
            raise ApiError(413, f"upload refused: {name} has {motion.n_frames:,} frames of {len(skeleton.joint_names):,} "
                                f"joints ({work:,} joint positions); an upload may have at most {MAX_UPLOAD_WORK:,}")
        source = Source(token, name, skeleton, motion)
        if source.values_nbytes > self.max_bytes // 2:
            raise ApiError(413, f"upload refused: {name}'s motion data take {megabytes(source.values_nbytes)}; "
                                f"an upload may take at most {megabytes(self.max_bytes // 2)}")
        with self._lock:
            self._items[token] = source
            trim(self._items, self.max_count, self.max_bytes)
        return source

    def _read(self, name: str, motion_path: Path, asf_path: Path | None,
              mapping: tuple[Path, str] | None = None) -> tuple[AnySkeleton, AnyMotion]:
        """The clip's skeleton and motion (read directly: no reader's cache keeps them)."""
        def clean(text: str) -> str:
            for path, shown_as in ((asf_path, "ASF"), (mapping and mapping[0], mapping and mapping[1]),
                                   (motion_path, name), (motion_path.parent, "upload"), (self.folder, "uploads")):
                if path is not None:
                    text = text.replace(str(path), shown_as)
            return text

        outside = []
        try:
            if motion_path.suffix in GLTF_SUFFIXES:
                outside = external_buffers(motion_path)  # checked before any buffer is read
        except FormatError as e:
            raise ApiError(400, f"upload refused: {clean(str(e))}") from None
        if outside:
            raise ApiError(400, f"upload refused: {name}: its buffer {shown(outside[0])} is a file of its own, "
                                "which an upload cannot bring: upload a .glb, or a .gltf with its buffers "
                                "embedded (data: URIs)")
        try:
            if asf_path is None:
                skeleton, motion = read_bvh(motion_path, mapping_file=None if mapping is None else mapping[0])
            else:
                skeleton = read_asf(asf_path)
                motion = read_amc(motion_path, skeleton, fps=DEFAULT_FPS)
        except (FormatError, SkeletonMismatch, ValueError) as e:
            raise ApiError(400, f"upload refused: {clean(str(e))}") from None
        except Exception as e:  # a reader's defect: still the client's file it cannot read
            message = clean(f"{type(e).__name__}: {e}")
            log.warning("upload %s refused by an unexpected reader error: %s", name, message)
            raise ApiError(400, f"upload refused: {name}: the file cannot be read ({message})") from None
        if motion.n_frames < 1:
            raise ApiError(400, f"upload refused: {name}: the file has no frames")
        if not MIN_FPS <= motion.fps <= MAX_FPS:  # NaN too
            raise ApiError(400, f"upload refused: {name}: its frame rate, {motion.fps:g} Hz, is not within "
                                f"{MIN_FPS:g}..{MAX_FPS:,.0f} Hz (check its Frame Time)")
        if asf_path is None and skeleton.mapping is None:
            root = skeleton.joints[0].name if skeleton.joints else "?"
            given = f"the mapping file {mapping[1]} does not fit it either ({one_line_short(clean(skeleton.mapping_problem))})" \
                if mapping else \
                "upload a mapping file (JSON or TOML: canonical bone = joint name) with it"
            raise ApiError(400, f"upload refused: {name}: no skeleton mapping fits its rig (root {root!r}, "
                                f"{len(skeleton.joints)} nodes), so it cannot be queried; {given}")
        return skeleton, motion

    def get(self, token: str) -> Source:
        if not isinstance(token, str) or not UPLOAD_ID.fullmatch(token):
            raise ApiError(400, f"upload id must be 16 hex digits, got {shown(token)}")
        with self._lock:
            if token not in self._items:
                raise ApiError(404, f"no upload {token} (the server keeps the {self.max_count} last used uploads, "
                                    f"at most {megabytes(self.max_bytes)} of them, until it stops)")
            self._items.move_to_end(token)
            return self._items[token]

    def trim(self) -> None:
        """Bound the kept uploads again (after joint positions were computed)."""
        with self._lock:
            trim(self._items, self.max_count, self.max_bytes)

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
