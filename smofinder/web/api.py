"""What the web app's JSON API does, on parameters checked here.

:class:`App` holds the open :class:`~smofinder.service.Index` (reopened after
every build), the trial descriptions, the uploaded clips and the background
index builder.  Each endpoint is one method taking plain values (parsed from
the URL or the JSON body by :mod:`smofinder.web.server`) and returning a
JSON-ready dict; bad input raises :class:`ApiError` with an HTTP status and a
one-line message.  Motions are addressed only by their index motion id, or by
the id of an upload: no path from a client is ever opened but a library folder
to build and the files of ``query-file``, which must lie inside the server's
library root; no answer names a folder of the server's (:meth:`App.scrub`,
:meth:`App.relative`).

What the app keeps is bounded (:mod:`smofinder.web.uploads`): at most ``MAX_UPLOADS`` uploads holding
at most ``MAX_UPLOAD_BYTES`` of parsed motion data and joint positions
(an upload alone at most half of it), the same for the indexed motions read
(``MAX_SOURCES``, ``MAX_SOURCE_BYTES``), and the joint positions of
only the ``KEEP_POSITIONS`` most recently used of each.
"""
from __future__ import annotations

import base64
import binascii
import os
import threading
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from smofinder.core.errors import ExportError, FormatError, SkeletonMismatch
from smofinder.motions.export import passage_files
from smofinder.formats.gltf import GLTF_SUFFIXES
from smofinder.service import Index, QueryError
from smofinder.index.manifest import ManifestError
from smofinder.render import ELEVATION, ground_level, view_azimuth
from smofinder.index.shard import ShardError
from smofinder.formats.trials import find_trials
from smofinder.web.builder import MODES, IndexBuilder
from smofinder.web.validation import ApiError, matches_words, only_fields, query_knobs, require_float, require_int, require_str, shown
from smofinder.web.downloads import EXPORT_FORMATS, RESULT_FORMATS, Download, file_stem, results_csv
from smofinder.web.uploads import MAX_SOURCE_BYTES, MAX_SOURCES, MAX_UPLOAD_WORK, Source, Uploads, gone, trim

POSITIONS_BUDGET = 1_000_000  # joint positions (frames × joints) of one positions answer
KEEP_POINTS = MAX_UPLOAD_WORK  # frames × joints of a motion whose joint positions are computed whole and kept


class App:
    """State and endpoints of the web app (docs/web-api.md documents each route)."""

    def __init__(self, shards: str | Path, library_root: str | Path | None = None, jobs: int = 2,
                 trials: str | Path | None = None):
        self.shards = Path(shards)
        self.root = None if library_root is None else Path(library_root).resolve()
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
        if self.root is None:
            self.root = built_from(self.index.motions() if self.index else [])

    def reload(self) -> None:
        """(Re)open the index in ``shards`` and reread the trials tables."""
        try:
            index = Index.open(self.shards, jobs=self.jobs)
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
            raise ApiError(409, "there is no index yet: build one first")
        return index

    # -- what answers may say of the server's files ----------------------
    def relative(self, path: str | Path) -> str:
        """A file's name for a client: its path relative to the library root (its
        name alone when it lies outside the root)."""
        path = Path(path)
        return path.relative_to(self.root).as_posix() if path.is_relative_to(self.root) else path.name

    def scrub(self, text: str) -> str:
        """``text`` with the server's folders (library root, index folder, uploads)
        replaced by what a client may see: files below the root by their relative names."""
        folders = [(self.uploads.folder, "uploads"), (self.shards.resolve(), "the index folder"),
                   (self.shards, "the index folder")]
        if len(self.root.parts) > 1:  # a root of "/" is every path: no name to hide
            folders.append((self.root, "the library root"))
        for folder, shown_as in folders:
            text = text.replace(f"{folder}{os.sep}", "" if shown_as == "the library root" else f"{shown_as}/")
            text = text.replace(str(folder), shown_as)
        return text

    # -- motions ----------------------------------------------------------
    def _entry(self, m: dict) -> dict:
        return {"id": m["id"], "name": m["name"], "description": self.descriptions.get(m["name"], ""),
                "format": m["format"], "n_frames": m["n_frames"], "first_frame": m["first_frame"], "fps": m["fps"],
                "seconds": round(m["n_frames"] / m["fps"], 3)}

    def list_motions(self, q: str = "", limit: int = 200, offset: int = 0) -> dict:
        """Indexed motions whose name or description holds every word of ``q`` (in any
        of its forms: :func:`matches_words`)."""
        index = self._index()
        words = q.lower().split()
        entries = [self._entry(m) for m in index.motions()]
        hits = [e for e in entries if matches_words(f"{e['name']} {e['description']}", words)]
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
        except (QueryError, FormatError):
            raise gone(rec["name"]) from None
        source = Source(f"m{motion_id}", rec["name"], skeleton, motion, self.descriptions.get(rec["name"], ""))
        with self._lock:
            if self.index is index:
                self._sources[motion_id] = source
                trim(self._sources, MAX_SOURCES, MAX_SOURCE_BYTES)
        return source

    def _trim_caches(self) -> None:
        self.uploads.trim()
        with self._lock:
            trim(self._sources, MAX_SOURCES, MAX_SOURCE_BYTES)

    def source(self, body: dict) -> Source:
        """The clip source a JSON body names: ``motion_id`` or ``upload_id`` (exactly one)."""
        if ("motion_id" in body) == ("upload_id" in body):
            raise ApiError(400, "give exactly one of motion_id and upload_id")
        if "motion_id" in body:
            return self.indexed_source(require_int(body["motion_id"], "motion_id", 0))
        return self.uploads.get(body["upload_id"])

    def positions(self, source: Source, start: int | None, end: int | None, step: int | None) -> dict:
        """Joint positions (y up, file units) of frames ``start..end`` (file
        numbers) every ``step``-th frame, with what a viewer needs to draw them;
        ``positions`` is the array ``(frames, joints, 3)`` (the server streams it
        as a flat list).  At most :data:`POSITIONS_BUDGET` joint positions: the
        default step grows to stay within it, a given one above it is a 413."""
        m = source.motion
        start = m.first_frame if start is None else start
        end = source.last_frame if end is None else end
        source.check_range(start, end)
        joints, frames = len(source.figure.joints), end - start + 1
        least = -(-frames * joints // POSITIONS_BUDGET)  # the smallest step within the budget
        if step is None:
            step = max(1, round(m.fps / 30), least)
        elif step < least:
            raise ApiError(413, f"{frames} frames of {joints} joints every {step} frame(s) are more than the "
                                f"{POSITIONS_BUDGET:,} joint positions an answer may hold: ask for a step of at least "
                                f"{least}, or fewer frames")
        rows = np.arange(start - m.first_frame, end - m.first_frame + 1, step)
        fig = source.figure
        if m.n_frames * len(source.skeleton.joint_names) <= KEEP_POINTS:  # all its points, kept (the floor: the motion's)
            points = source.points
            self._trim_caches()
            part, ground, view = points[rows], points, points[start - m.first_frame:end - m.first_frame + 1]
        else:  # only the frames sent are computed, a block at a time
            part = source.rows_points(rows)
            ground = view = part
        return {
            "name": source.name, "description": source.description, "format": source.format, "fps": m.fps,
            "first_frame": m.first_frame, "n_frames": m.n_frames, "start": start, "end": end, "step": step,
            "frames": (rows + m.first_frame).tolist(), "joints": list(fig.joints),
            "edges": fig.edges.tolist(), "sides": fig.sides, "ground": ground_level(ground),
            "azimuth": view_azimuth(view, fig.hips),
            "elevation": round(float(ELEVATION), 6),
            "positions": part,
        }

    # -- uploads ----------------------------------------------------------
    def upload(self, body: dict) -> dict:
        """Store a clip: ``{"name", "amc", "asf"}`` (an AMC file's text and its
        ASF skeleton's; ``asf_name`` the ASF file's name), ``{"name", "bvh"}``
        (a BVH file's text) or ``{"name", "gltf"}`` (a glTF or GLB file's
        bytes, base64); with a BVH or glTF file, ``mapping`` a mapping file's
        text and ``mapping_name`` its name.  ``warnings``: what may be wrong
        with a clip that was read."""
        only_fields(body, {"name", "amc", "asf", "asf_name", "bvh", "gltf", "fbx", "mapping", "mapping_name"})
        rig = [k for k in ("bvh", "gltf", "fbx") if k in body]
        if (len(rig) > 1 or "amc" in body or "asf" in body) if rig else not {"amc", "asf"} <= body.keys():
            raise ApiError(400, "an upload needs the texts of an AMC file ('amc') and its ASF skeleton ('asf'), "
                                "of a BVH file ('bvh'), or the bytes of a glTF or GLB file ('gltf') or of an FBX "
                                "file ('fbx') in base64")
        if not rig and ("mapping" in body or "mapping_name" in body):
            raise ApiError(400, "a mapping file is for a BVH or glTF upload; an AMC file's skeleton is its ASF")
        default = {"bvh": "upload.bvh", "gltf": "upload.glb", "fbx": "upload.fbx"}[rig[0]] if rig else "upload.amc"
        name = os.path.basename(require_str(body.get("name", default), "name", 200)) or default
        warnings = []
        if rig:
            mapping_name = os.path.basename(require_str(body.get("mapping_name", "mapping.json"), "mapping_name", 200))
            mapping = require_str(body["mapping"], "mapping", 1 << 20) if "mapping" in body else None
            if rig[0] in ("gltf", "fbx"):
                encoded = require_str(body[rig[0]], rig[0], 1 << 30)
                try:
                    motion: str | bytes = base64.b64decode(encoded, validate=True)
                except (binascii.Error, ValueError):
                    raise ApiError(400, f"upload refused: {rig[0]!r} is not base64 (the "
                                        f"{'glTF or GLB' if rig[0] == 'gltf' else 'FBX'} file's bytes, encoded)") from None
                del encoded
            else:
                motion = require_str(body["bvh"], "bvh", 1 << 30)
            source = self.uploads.add(Path(name).stem, motion, None, mapping, mapping_name or "mapping.json",
                                      fbx=rig[0] == "fbx")
        else:
            source = self.uploads.add(Path(name).stem, require_str(body["amc"], "amc", 1 << 30),
                                      require_str(body["asf"], "asf", 1 << 30))
            asf_name = os.path.basename(require_str(body.get("asf_name", ""), "asf_name", 200))
            asf_stem = Path(asf_name).stem
            if asf_stem and not Path(name).stem.lower().startswith(asf_stem.lower()):
                warnings.append(f"{asf_name} may not be {Path(name).stem}'s skeleton: its name does not begin the "
                                f"AMC's, which is how the command line pairs them (the bones and values fit, "
                                f"but bone lengths may not)")
        m = source.motion
        return {"id": source.key, "name": source.name, "format": source.format, "n_frames": m.n_frames,
                "first_frame": m.first_frame, "fps": m.fps, "warnings": warnings}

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

    def query(self, body: dict) -> dict | Download:
        """The ``k`` passages of the index most like a clip (SPEC §7); with
        ``"format": "csv"`` the results as a CSV file (:func:`results_csv`)."""
        only_fields(body, {"motion_id", "upload_id", "start", "end", "k", "epsilon", "dtw", "per_motion", "exclude_motion",
                     "format"})
        fmt = body.get("format", "json")
        if fmt not in RESULT_FORMATS:
            raise ApiError(400, f"format must be one of {', '.join(map(repr, RESULT_FORMATS))}, got {shown(fmt)}")
        answer = self._query(body)
        if fmt == "csv":
            q = answer["query"]
            return Download(f"{file_stem(q['name'])}_{q['start']}-{q['end']}_results.csv", results_csv(answer),
                            "text/csv; charset=utf-8")
        return answer

    def _query(self, body: dict) -> dict:
        k, epsilon, dtw, rules = query_knobs(body)
        t0 = time.perf_counter()
        with self._query_lock:  # one query at a time, on the index of the moment (a build's reload waits)
            index = self._index()
            source, start, end, feats = self._clip(body, index)
            own = (source.motion_id, start, end) if source.motion_id is not None else None
            matches = index.query_features(feats, k=k, epsilon=epsilon, dtw=dtw, clip_fps=source.motion.fps,
                                           source=own, **rules)
        results = []
        for m in matches:
            r = self._match(m)
            r["description"] = self.descriptions.get(m.motion, "")
            r["seconds"] = list(m.seconds)
            rec = index.motion(m.motion_id)
            r["motion_frames"] = [int(rec["first_frame"]), int(rec["first_frame"]) + int(rec["n_frames"]) - 1]
            results.append(r)
        return {"query": {"name": source.name, "start": start, "end": end, "k": k, "epsilon": epsilon, "dtw": dtw,
                          **rules},
                "results": results, "elapsed": round(time.perf_counter() - t0, 4)}

    # -- export -----------------------------------------------------------
    def export(self, motion_id: int | None, upload_id: str | None, start: int | None, end: int | None,
               fmt: str) -> Download:
        """Frames ``start..end`` (file numbers; default: all) of an indexed
        motion or an upload as a file of format ``fmt`` (:data:`EXPORT_FORMATS`;
        ``asf``: the skeleton of the ``amc`` export), as :mod:`smofinder.motions.export`
        writes it: an indexed motion's text copied as written when the format
        is its own (its file checked against the index: 410 if it changed),
        an upload's from its parsed values; the other format converted."""
        if (motion_id is None) == (upload_id is None):
            raise ApiError(400, "give exactly one of motion_id and upload")
        if fmt not in EXPORT_FORMATS:
            raise ApiError(400, f"format must be one of {', '.join(EXPORT_FORMATS)}, got {shown(fmt)}")
        source = self.indexed_source(motion_id) if motion_id is not None else self.uploads.get(upload_id)
        start = source.motion.first_frame if start is None else start
        end = source.last_frame if end is None else end
        source.check_range(start, end)
        kind = "bvh" if fmt == "bvh" else "amc"
        data = asf_data = None
        if motion_id is not None and kind == source.format:
            index = self._index()
            try:
                data = index.motion_bytes(motion_id)
                if kind == "amc":
                    asf_data = Path(index.motion(motion_id)["skeleton"]).read_bytes()
            except KeyError:
                raise ApiError(404, f"no motion {motion_id} in the index") from None
            except QueryError:
                raise gone(source.name) from None
            except OSError as e:
                raise ApiError(410, f"{source.name}: cannot read its skeleton file ({e.strerror or e})") from None
        try:
            files = passage_files(source.skeleton, source.motion, start, end, kind, data, asf_data)
        except (ExportError, SkeletonMismatch) as e:
            raise ApiError(400, str(e).replace(str(source.motion.path), source.name)) from None
        return Download(f"{file_stem(source.name)}_{start}-{end}.{fmt}", files[fmt])

    def query_file(self, body: dict) -> dict:
        """A query on a motion file of this machine, as ``smofinder-query --server`` sends it:
        ``{"path", "start", "end"}`` (absolute, or relative to the library root), optionally
        ``k``, ``epsilon``, ``dtw``, ``asf``, ``fps``, ``tpose``, ``up``, ``mapping`` as on the
        command line; every file it names must be one the server may read (:meth:`_local_file`).
        The answer is :meth:`Index.query`'s matches, each file named by :meth:`relative`."""
        from smofinder.formats.bvh import BVHOptions

        only_fields(body, {"path", "start", "end", "k", "epsilon", "dtw", "asf", "fps", "tpose", "up", "mapping",
                     "per_motion", "exclude_motion"})
        k, epsilon, dtw, rules = query_knobs(body)
        start, end = require_int(body.get("start"), "start"), require_int(body.get("end"), "end")
        fps = require_float(body["fps"], "fps", 1e-3, 1e5) if "fps" in body else None
        reading = {key: require_str(body[key], key, 10) for key in ("tpose", "up") if key in body}
        t0 = time.perf_counter()
        with self._query_lock:
            index = self._index()
            files = {key: self._local_file(index, body[key], key) for key in ("path", "asf", "mapping") if key in body}
            if "path" not in files:
                raise ApiError(400, "give the motion file's path ('path')")
            bvh = None
            if reading or "mapping" in files:
                bvh = BVHOptions(None, reading.get("tpose", "auto"), reading.get("up", "auto"),
                                 str(files["mapping"]) if "mapping" in files else None)
            matches = index.query(files["path"], start, end, k=k, asf=files.get("asf"), epsilon=epsilon, dtw=dtw,
                                  fps=fps, bvh=bvh, **rules)
        return {"results": [self._match(m) for m in matches], "elapsed": round(time.perf_counter() - t0, 4)}

    def _match(self, match) -> dict:
        """A match as an answer gives it: ``file`` (:meth:`relative`) instead of the server's ``path``."""
        r = match.to_dict()
        r["file"] = self.relative(r.pop("path"))
        return r

    def _local_file(self, index, value, name: str) -> Path:
        """A file a request names (absolute, or relative to the library root) that the server
        may read: one below the library root (symbolic links followed), or for ``path`` an
        indexed motion.  Any other name, of a missing file or of one outside, is the same 403,
        which tells nothing of the files outside."""
        text = require_str(value, name, 4096)
        try:
            path = Path(os.path.realpath(self.root / text)) if "\x00" not in text else None
            ok = path is not None and (path.is_relative_to(self.root)
                                       or (name == "path" and index.indexed(path) is not None)) and path.is_file()
        except (OSError, ValueError):
            ok = False
        if not ok:
            raise ApiError(403, f"{name}: no such file in the library (the server reads only the files below its "
                                f"library root, and indexed motions)")
        return path

    def align(self, body: dict) -> dict:
        """For every clip frame, the frame of a result passage DTW matches it with."""
        only_fields(body, {"motion_id", "upload_id", "start", "end", "result"})
        index = self._index()
        source, start, end, feats = self._clip(body, index)
        result = body.get("result")
        if not isinstance(result, dict):
            raise ApiError(400, "result must be an object with motion_id, start and end")
        only_fields(result, {"motion_id", "start", "end"}, "result")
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
        """The index's figures and the build's state, naming no folder of the server
        (the build's folder relative to the library root)."""
        with self._lock:
            index = self.index
        build = self.builder.status()
        if build["folder"] is not None:
            build["folder"] = Path(build["folder"]).relative_to(self.root).as_posix()
        build["message"] = self.scrub(build["message"])
        build["failures"] = [self.scrub(f) for f in build["failures"]]
        return {"stats": index.stats() if index else None, "build": build}

    def library_folder(self, folder: str) -> Path:
        """A folder a client names, relative to the library root; never outside it."""
        folder = require_str(folder, "folder", 1000)
        if "\x00" in folder:
            raise ApiError(400, f"folder {shown(folder)} is not a folder name (it holds a NUL character)")
        try:
            path = (self.root / folder).resolve()
            inside = path == self.root or path.is_relative_to(self.root)
            found = inside and path.is_dir()
        except (OSError, ValueError) as e:  # a name the system cannot take: not Unicode, too long …
            raise ApiError(400, f"folder {shown(folder)} is not a folder name ({type(e).__name__})") from None
        if not inside:
            raise ApiError(400, f"folder {shown(folder)} is outside the library root")
        if not found:
            raise ApiError(400, f"no folder {shown(folder)} in the library root")
        return path

    def build(self, body: dict) -> dict:
        """Start building or updating the index from a library folder, in the background."""
        only_fields(body, {"folder", "mode"})
        if "folder" not in body:
            raise ApiError(400, "give the library folder to index ('folder', relative to the library root)")
        path = self.library_folder(body["folder"])
        mode = body.get("mode", "reindex")
        if mode not in MODES:
            raise ApiError(400, f"mode must be one of {', '.join(MODES)}, got {shown(mode)}")
        if not self.builder.start(path, mode):
            raise ApiError(409, "an index build is already running")
        return self.index_status()

    def folders(self, limit: int = 500) -> dict:
        """Folders below the library root (three levels at most, relative to it) that hold .amc,
        .bvh, .gltf or .glb files."""
        found = []
        for dirpath, dirnames, filenames in os.walk(self.root):
            rel = Path(dirpath).relative_to(self.root)
            dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and len(rel.parts) < 3)
            if any(f.lower().endswith((".amc", ".bvh") + GLTF_SUFFIXES) for f in filenames):
                found.append(rel.as_posix())
            if len(found) >= limit:
                break
        # A folder whose subfolders hold motions is a library too.
        libraries = sorted({"/".join(Path(f).parts[:i]) or "." for f in found for i in range(len(Path(f).parts) + 1)})
        return {"folders": libraries[:limit]}


def built_from(motions: list[dict]) -> Path:
    """The folder holding every motion file of an index (its library), or the
    current folder for an empty index: the library root ``--library`` defaults to."""
    folders = [str(Path(m["path"]).parent) for m in motions]
    try:
        return Path(os.path.commonpath(folders)).resolve() if folders else Path.cwd().resolve()
    except ValueError:  # paths on different drives
        return Path.cwd().resolve()


