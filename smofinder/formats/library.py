"""Finding the motions of a library folder and the skeleton of each.

An AMC file's skeleton is, in this order of preference:

1. an ``.asf`` in the same folder whose name (without extension) begins the
   AMC's name, the longest such (``16.asf`` for ``16_01.amc``);
2. the same rule in ``asf_dir`` (for layouts like HDM05's, where skeletons
   live apart: ``HDM_bd.asf`` for ``HDM_bd_cartwheel…_001_120.amc``);
3. the same rule over every ``.asf`` below the library folder;
4. the only ``.asf`` of the AMC's folder, if there is exactly one.

A BVH, glTF (``.gltf``, ``.glb``) or FBX file holds its own skeleton: its
"skeleton file" is itself.
Extensions are matched without regard to case.

A glTF or FBX file may hold several *takes* (glTF animations, FBX animation
stacks).  A take of a file that has several is the motion path
``FILE:TAKE`` (:func:`take_path`, :func:`split_take`), named ``STEM:TAKE``;
a file with one take is its plain path.  Such a motion is named with its
file's extension (``Robot.fbx:Dance``, ``walk.glb``): a BVH file and its GLB
conversion are two motions.
"""
from __future__ import annotations

import os
from pathlib import Path

import re

from smofinder.core.errors import FormatError


def _files(folder: Path, ext: str, recursive: bool) -> list[Path]:
    if not folder.is_dir():
        return []
    it = folder.rglob("*") if recursive else folder.iterdir()
    return sorted(p for p in it if p.suffix.lower() == ext and p.is_file())


MOTION_SUFFIXES = (".amc", ".bvh", ".gltf", ".glb", ".fbx")
SELF_CONTAINED = ("bvh", "gltf", "fbx")
"""The formats whose files hold their own skeleton."""
MULTI_TAKE = ("gltf", "fbx")
"""The formats whose files may hold several takes."""
_TAKE = re.compile(r"^(.*?\.(?:fbx|glb|gltf)):(.*)$", re.I | re.S)


def split_take(path: str | Path) -> tuple[str, str | None]:
    """``(file, take)`` of a motion path: ``("a/Robot.fbx", "Dance")`` for ``a/Robot.fbx:Dance``,
    ``(path, None)`` for a plain file path."""
    m = _TAKE.match(str(path))
    return (m.group(1), m.group(2)) if m else (str(path), None)


def take_path(file: str | Path, take: str | None) -> str:
    """The motion path of take ``take`` of ``file`` (``file`` itself for ``None``)."""
    return str(file) if take is None else f"{file}:{take}"


def file_of(path: str | Path) -> str:
    """The file a motion path is in (:func:`split_take`)."""
    return split_take(path)[0]


def resolved(path: str | Path) -> str:
    """A motion path with its file's path made absolute (as an index stores it)."""
    file, take = split_take(path)
    return take_path(Path(file).resolve(), take)


def motion_format(path: str | Path) -> str:
    """``"amc"``, ``"bvh"``, ``"gltf"`` (``.gltf``, ``.glb``) or ``"fbx"``, from the file name of a
    motion path (any other name is taken as AMC)."""
    suffix = Path(file_of(path)).suffix.lower()
    return {".bvh": "bvh", ".gltf": "gltf", ".glb": "gltf", ".fbx": "fbx"}.get(suffix, "amc")


def find_motion_files(root: str | Path) -> list[Path]:
    """Every ``.amc``, ``.bvh``, ``.gltf``, ``.glb`` and ``.fbx`` file below ``root`` (or ``root`` itself if it is a file), sorted."""
    root = Path(root)
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise FileNotFoundError(f"no such folder: {root}")
    return sorted(p for p in root.rglob("*") if p.suffix.lower() in MOTION_SUFFIXES and p.is_file())


def _longest_prefix(amc: Path, candidates: list[Path]) -> Path | None:
    name = amc.stem.lower()
    best = [c for c in candidates if name.startswith(c.stem.lower())]
    return max(best, key=lambda c: len(c.stem)) if best else None


class SkeletonFinder:
    """Pairs AMC files with their ASF skeleton (rules in the module docstring);
    a BVH, glTF or FBX motion is its own skeleton file."""

    def __init__(self, root: str | Path | None = None, asf_dir: str | Path | None = None):
        self.asf_dir = _files(Path(asf_dir), ".asf", recursive=False) if asf_dir else []
        if asf_dir and not Path(asf_dir).is_dir():
            raise FileNotFoundError(f"no such skeleton folder: {asf_dir}")
        self.tree = _files(Path(root), ".asf", recursive=True) if root and Path(root).is_dir() else []
        self._folders: dict[Path, list[Path]] = {}

    def __call__(self, motion: str | Path) -> Path:
        motion = Path(motion)
        if motion_format(motion) in SELF_CONTAINED:
            return motion
        folder = self._folders.setdefault(motion.parent, _files(motion.parent, ".asf", recursive=False))
        found = (_longest_prefix(motion, folder) or _longest_prefix(motion, self.asf_dir)
                 or _longest_prefix(motion, self.tree) or (folder[0] if len(folder) == 1 else None))
        if found is None:
            where = [str(motion.parent)] + (["--asf-dir"] if self.asf_dir else [])
            raise FormatError(motion, None, f"missing skeleton: no .asf whose name begins {motion.stem!r} in {' or '.join(where)} (give one with --asf / --asf-dir)")
        return found


def relative_name(path: str | Path) -> str:
    """The motion's name: an AMC or BVH file's name without extension (``16_01``); a glTF or FBX
    file's name, with its take where it has several (``Robot.fbx:Dance``), so that it is told
    apart from the BVH it was made from and from its other takes."""
    file, take = split_take(path)
    base = os.path.basename(file)
    name = base if motion_format(file) in MULTI_TAKE else os.path.splitext(base)[0]
    return name if take is None else f"{name}:{take}"
