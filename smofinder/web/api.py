"""What the web app's JSON API does, on parameters checked here.

:class:`App` holds the open :class:`~smofinder.service.Index` (reopened after
every build), the trial descriptions, the uploaded clips and the background
index builder.  Each endpoint is one method taking plain values (parsed from
the URL or the JSON body by :mod:`smofinder.web.server`) and returning a
JSON-ready dict; bad input raises :class:`ApiError` with an HTTP status and a
one-line message.  Motions are addressed only by their index motion id, or by
the id of an upload: no path from a client is ever opened, except the
library folder of a build, which must lie inside the server's library root.
"""
from __future__ import annotations

import os
import re
import secrets
import shutil
import tempfile
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from smofinder.errors import FormatError, SkeletonMismatch
from smofinder.load import AnyMotion, AnySkeleton, format_of, read_motion
from smofinder.service import QueryError, open_index
from smofinder.index.manifest import ManifestError
from smofinder.constants import DTW_KINDS
from smofinder.query.coordinator import DEFAULTS
from smofinder.render import Figure, figure, ground_level, view_azimuth
from smofinder.index.shard import ShardError
from smofinder.formats.trials import find_trials
from .builder import MODES, IndexBuilder

MAX_K = 100
MAX_EPSILON = 10.0
MAX_STEP = 120
MAX_UPLOADS = 16
MAX_SOURCES = 32
UPLOAD_ID = re.compile(r"^[0-9a-f]{16}$")


class UrlText(str):
    """A parameter's text from a URL (where numbers come as text, unlike in JSON)."""


class ApiError(Exception):
    """A request the API refuses: ``status`` (4xx) and a one-line message."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


def require_int(value, name: str, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` (a JSON number, or a URL parameter's text) as an int within ``lo..hi``."""
    if isinstance(value, UrlText) and re.fullmatch(r"-?\d{1,12}", value):
        value = int(value)
    if not isinstance(value, int) or isinstance(value, bool):
        raise ApiError(400, f"{name} must be an integer, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ApiError(400, f"{name} must be within {lo}..{hi}, got {value}")
    return value


def require_float(value, name: str, lo: float, hi: float) -> float:
    """``value`` (a JSON number) as a finite float within ``lo..hi``."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value):
        raise ApiError(400, f"{name} must be a number, got {value!r}")
    if not lo <= value <= hi:
        raise ApiError(400, f"{name} must be within {lo}..{hi}, got {value}")
    return float(value)


def require_str(value, name: str, max_len: int) -> str:
    if not isinstance(value, str):
        raise ApiError(400, f"{name} must be a string")
    if len(value) > max_len:
        raise ApiError(400, f"{name} is longer than {max_len} characters")
    return value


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

    @cached_property
    def figure(self) -> Figure:
        """What is drawn of the skeleton, and how it is turned y-up."""
        return figure(self.skeleton)

    @cached_property
    def points(self) -> np.ndarray:
        """World positions (y up, file units) of the figure's joints in every frame (computed once)."""
        return self.figure.points(self.skeleton, self.motion)

    @property
    def last_frame(self) -> int:
        return self.motion.first_frame + self.motion.n_frames - 1

    def check_range(self, start: int, end: int) -> None:
        if start > end:
            raise ApiError(400, f"frame range {start}:{end} is reversed")
        if start < self.motion.first_frame or end > self.last_frame:
            raise ApiError(400, f"frame range {start}:{end} is outside {self.name}'s frames "
                                f"{self.motion.first_frame}..{self.last_frame}")


class Uploads:
    """Uploaded clips (an AMC with its ASF, or a BVH file), kept in a private
    temporary folder, at most :data:`MAX_UPLOADS` (the oldest is dropped)."""

    def __init__(self):
        self.folder = Path(tempfile.mkdtemp(prefix="smofinder-uploads-"))
        self._items: OrderedDict[str, Source] = OrderedDict()
        self._lock = threading.Lock()

    def add(self, name: str, motion_text: str, asf_text: str | None = None) -> Source:
        """Store and read a clip: an AMC text with its ASF text, or (no
        ``asf_text``) a BVH text, read as :func:`smofinder.read_bvh` reads a file
        by default (T-pose row, up axis and shipped mapping found)."""
        token = secrets.token_hex(8)
        folder = self.folder / token
        folder.mkdir()
        asf_path, motion_path = folder / "skeleton.asf", folder / ("clip.bvh" if asf_text is None else "clip.amc")
        motion_path.write_text(motion_text, encoding="utf-8")
        if asf_text is not None:
            asf_path.write_text(asf_text, encoding="utf-8")
        try:
            skeleton, motion = read_motion(motion_path, None if asf_text is None else asf_path)
        except (FormatError, SkeletonMismatch, ValueError) as e:
            shutil.rmtree(folder, ignore_errors=True)
            message = str(e).replace(str(asf_path), "ASF").replace(str(motion_path), name)
            raise ApiError(400, f"upload refused: {message}") from None
        source = Source(token, name, skeleton, motion)
        with self._lock:
            self._items[token] = source
            while len(self._items) > MAX_UPLOADS:
                old, _ = self._items.popitem(last=False)
                shutil.rmtree(self.folder / old, ignore_errors=True)
        return source

    def get(self, token: str) -> Source:
        if not isinstance(token, str) or not UPLOAD_ID.match(token):
            raise ApiError(400, f"upload id must be 16 hex digits, got {token!r}")
        with self._lock:
            if token not in self._items:
                raise ApiError(404, f"no upload {token} (uploads are kept until the server stops, at most {MAX_UPLOADS})")
            return self._items[token]

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


class App:
    """State and endpoints of the web app (docs/web-api.md documents each route)."""

    def __init__(self, shards: str | Path, library_root: str | Path, jobs: int = 2,
                 trials: str | Path | None = None):
        self.shards = Path(shards)
        self.root = Path(library_root).resolve()
        self.jobs = jobs
        self.trials_file = Path(trials) if trials else None
        self.uploads = Uploads()
        self._lock = threading.Lock()
        self._query_lock = threading.Lock()
        self._sources: OrderedDict[int, Source] = OrderedDict()
        self.index = None
        self.descriptions: dict[str, str] = {}
        self.builder = IndexBuilder(self.shards, jobs=jobs, on_done=self.reload)
        self.reload()

    def reload(self) -> None:
        """(Re)open the index in ``shards`` and reread the trials tables."""
        try:
            index = open_index(self.shards, jobs=self.jobs)
        except (ManifestError, ShardError, FileNotFoundError):
            index = None
        motions = index.motions() if index else []
        if self.trials_file:
            descriptions = find_trials([self.trials_file], levels=0)
        else:
            descriptions = find_trials(m["path"] for m in motions)
        with self._query_lock, self._lock:
            old, self.index, self.descriptions = self.index, index, descriptions
            self._sources.clear()
        if old is not None:
            old.close()

    def close(self) -> None:
        """Drop the uploads and stop the index's threads."""
        self.uploads.close()
        if self.index is not None:
            self.index.close()

    def _index(self):
        with self._lock:
            index = self.index
        if index is None:
            raise ApiError(409, f"there is no index in {self.shards} yet: build one first")
        return index

    # -- motions ----------------------------------------------------------
    def _entry(self, m: dict) -> dict:
        return {"id": m["id"], "name": m["name"], "description": self.descriptions.get(m["name"], ""),
                "format": m["format"], "n_frames": m["n_frames"], "first_frame": m["first_frame"], "fps": m["fps"],
                "seconds": round(m["n_frames"] / m["fps"], 3)}

    def list_motions(self, q: str = "", limit: int = 200, offset: int = 0) -> dict:
        """Indexed motions whose name or description contains every word of ``q``."""
        index = self._index()
        words = q.lower().split()
        entries = [self._entry(m) for m in index.motions()]
        hits = [e for e in entries if all(w in f"{e['name']} {e['description']}".lower() for w in words)]
        hits.sort(key=lambda e: e["name"])
        return {"total": len(hits), "offset": offset, "motions": hits[offset:offset + limit]}

    def motion_info(self, motion_id: int) -> dict:
        index = self._index()
        try:
            return self._entry(index.motion(motion_id))
        except KeyError:
            raise ApiError(404, f"no motion {motion_id} in the index") from None

    def indexed_source(self, motion_id: int) -> Source:
        """An indexed motion, read from its files (the last :data:`MAX_SOURCES` read are kept)."""
        index = self._index()
        with self._lock:
            if motion_id in self._sources and self.index is index:
                self._sources.move_to_end(motion_id)
                return self._sources[motion_id]
        try:
            rec = index.motion(motion_id)
            skeleton, motion = index.load_motion(motion_id)
        except KeyError:
            raise ApiError(404, f"no motion {motion_id} in the index") from None
        except (QueryError, FormatError) as e:
            raise ApiError(410, str(e)) from None
        source = Source(f"m{motion_id}", rec["name"], skeleton, motion, self.descriptions.get(rec["name"], ""))
        with self._lock:
            if self.index is index:
                self._sources[motion_id] = source
                while len(self._sources) > MAX_SOURCES:
                    self._sources.popitem(last=False)
        return source

    def source(self, body: dict) -> Source:
        """The clip source a JSON body names: ``motion_id`` or ``upload_id`` (exactly one)."""
        if ("motion_id" in body) == ("upload_id" in body):
            raise ApiError(400, "give exactly one of motion_id and upload_id")
        if "motion_id" in body:
            return self.indexed_source(require_int(body["motion_id"], "motion_id", 0))
        return self.uploads.get(body["upload_id"])

    def positions(self, source: Source, start: int | None, end: int | None, step: int | None) -> dict:
        """Joint positions (y up, file units) of frames ``start..end`` (file
        numbers) every ``step``-th frame, with what a viewer needs to draw them."""
        m = source.motion
        start = m.first_frame if start is None else start
        end = source.last_frame if end is None else end
        source.check_range(start, end)
        step = max(1, round(m.fps / 30)) if step is None else step
        rows = np.arange(start - m.first_frame, end - m.first_frame + 1, step)
        points, fig = source.points, source.figure
        part = points[rows]
        return {
            "name": source.name, "description": source.description, "format": source.format, "fps": m.fps,
            "first_frame": m.first_frame, "n_frames": m.n_frames, "start": start, "end": end, "step": step,
            "frames": (rows + m.first_frame).tolist(), "joints": list(fig.joints),
            "edges": fig.edges.tolist(), "sides": fig.sides, "ground": ground_level(points),
            "azimuth": view_azimuth(points[start - m.first_frame:end - m.first_frame + 1], fig.hips),
            "positions": np.round(part.reshape(-1), 3).tolist(),
        }

    # -- uploads ----------------------------------------------------------
    def upload(self, body: dict) -> dict:
        """Store a clip: ``{"name", "amc", "asf"}`` (an AMC file's text and its
        ASF skeleton's) or ``{"name", "bvh"}`` (a BVH file's text)."""
        _only(body, {"name", "amc", "asf", "bvh"})
        is_bvh = "bvh" in body
        if ("amc" in body or "asf" in body) if is_bvh else not {"amc", "asf"} <= body.keys():
            raise ApiError(400, "an upload needs the texts of an AMC file ('amc') and its ASF skeleton ('asf'), "
                                "or of a BVH file ('bvh')")
        default = "upload.bvh" if is_bvh else "upload.amc"
        name = os.path.basename(require_str(body.get("name", default), "name", 200)) or default
        if is_bvh:
            source = self.uploads.add(Path(name).stem, require_str(body["bvh"], "bvh", 1 << 30))
        else:
            source = self.uploads.add(Path(name).stem, require_str(body["amc"], "amc", 1 << 30),
                                      require_str(body["asf"], "asf", 1 << 30))
        m = source.motion
        return {"id": source.key, "name": source.name, "format": source.format, "n_frames": m.n_frames,
                "first_frame": m.first_frame, "fps": m.fps}

    # -- queries ----------------------------------------------------------
    def _clip(self, body: dict, index) -> tuple[Source, int, int, np.ndarray]:
        source = self.source(body)
        start = require_int(body.get("start"), "start")
        end = require_int(body.get("end"), "end")
        source.check_range(start, end)
        try:
            feats = index.motion_features(source.skeleton, source.motion, start, end)
        except (QueryError, SkeletonMismatch) as e:
            raise ApiError(400, str(e).replace(str(source.skeleton.path), source.name)) from None
        return source, start, end, feats

    def query(self, body: dict) -> dict:
        """The ``k`` passages of the index most like a clip (SPEC §7)."""
        _only(body, {"motion_id", "upload_id", "start", "end", "k", "epsilon", "dtw"})
        k = require_int(body.get("k", DEFAULTS.k), "k", 1, MAX_K)
        epsilon = require_float(body.get("epsilon", DEFAULTS.epsilon), "epsilon", 0.0, MAX_EPSILON)
        dtw = body.get("dtw", DEFAULTS.dtw)
        if dtw not in DTW_KINDS:
            raise ApiError(400, f"dtw must be one of {', '.join(map(repr, DTW_KINDS))}, got {dtw!r}")
        t0 = time.perf_counter()
        with self._query_lock:  # one query at a time, on the index of the moment (a build's reload waits)
            index = self._index()
            source, start, end, feats = self._clip(body, index)
            matches = index.query_features(feats, k=k, epsilon=epsilon, dtw=dtw, clip_fps=source.motion.fps)
        results = []
        for m in matches:
            r = m.to_dict()
            r["description"] = self.descriptions.get(m.motion, "")
            r["seconds"] = list(m.seconds)
            results.append(r)
        return {"query": {"name": source.name, "start": start, "end": end, "k": k, "epsilon": epsilon, "dtw": dtw},
                "results": results, "elapsed": round(time.perf_counter() - t0, 4)}

    def align(self, body: dict) -> dict:
        """For every clip frame, the frame of a result passage DTW matches it with."""
        _only(body, {"motion_id", "upload_id", "start", "end", "result"})
        index = self._index()
        source, start, end, feats = self._clip(body, index)
        result = body.get("result")
        if not isinstance(result, dict):
            raise ApiError(400, "result must be an object with motion_id, start and end")
        _only(result, {"motion_id", "start", "end"}, "result")
        motion_id = require_int(result.get("motion_id"), "result.motion_id", 0)
        target = self.indexed_source(motion_id)
        r_start = require_int(result.get("start"), "result.start")
        r_end = require_int(result.get("end"), "result.end")
        target.check_range(r_start, r_end)
        frames = index.alignment(feats, motion_id, r_start, r_end, clip_fps=source.motion.fps)
        return {"start": start, "end": end, "result": {"motion_id": motion_id, "start": r_start, "end": r_end},
                "result_frames": frames.tolist()}

    # -- index ------------------------------------------------------------
    def index_status(self) -> dict:
        with self._lock:
            index = self.index
        return {"shards": str(self.shards), "root": str(self.root),
                "stats": index.stats() if index else None, "build": self.builder.status()}

    def library_folder(self, folder: str) -> Path:
        """A folder a client names, relative to the library root; never outside it."""
        folder = require_str(folder, "folder", 1000)
        path = (self.root / folder).resolve()
        if path != self.root and not path.is_relative_to(self.root):
            raise ApiError(400, f"folder {folder!r} is outside the library root {self.root}")
        if not path.is_dir():
            raise ApiError(400, f"no folder {folder!r} in the library root {self.root}")
        return path

    def build(self, body: dict) -> dict:
        """Start building or updating the index from a library folder, in the background."""
        _only(body, {"folder", "mode"})
        if "folder" not in body:
            raise ApiError(400, "give the library folder to index ('folder', relative to the library root)")
        path = self.library_folder(body["folder"])
        mode = body.get("mode", "reindex")
        if mode not in MODES:
            raise ApiError(400, f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        if not self.builder.start(path, mode):
            raise ApiError(409, "an index build is already running")
        return self.index_status()

    def folders(self, limit: int = 500) -> dict:
        """Folders below the library root (three levels at most) that hold .amc or .bvh files."""
        found = []
        for dirpath, dirnames, filenames in os.walk(self.root):
            rel = Path(dirpath).relative_to(self.root)
            dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and len(rel.parts) < 3)
            if any(f.lower().endswith((".amc", ".bvh")) for f in filenames):
                found.append(rel.as_posix())
            if len(found) >= limit:
                break
        # A folder whose subfolders hold motions is a library too.
        libraries = sorted({"/".join(Path(f).parts[:i]) or "." for f in found for i in range(len(Path(f).parts) + 1)})
        return {"root": str(self.root), "folders": libraries[:limit]}


def _only(body: dict, allowed: set[str], what: str = "body") -> None:
    unknown = sorted(set(body) - allowed)
    if unknown:
        raise ApiError(400, f"unknown field(s) in the {what}: {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")
