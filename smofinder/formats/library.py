"""Finding the motions of a library folder and the skeleton of each.

An AMC file's skeleton is, in this order of preference:

1. an ``.asf`` in the same folder whose name (without extension) begins the
   AMC's name, the longest such (``16.asf`` for ``16_01.amc``);
2. the same rule in ``asf_dir`` (for layouts like HDM05's, where skeletons
   live apart: ``HDM_bd.asf`` for ``HDM_bd_cartwheel…_001_120.amc``);
3. the same rule over every ``.asf`` below the library folder;
4. the only ``.asf`` of the AMC's folder, if there is exactly one.

A BVH or glTF (``.gltf``, ``.glb``) file holds its own skeleton: its
"skeleton file" is itself.
Extensions are matched without regard to case.
"""
from __future__ import annotations

import os
from pathlib import Path

from smofinder.errors import FormatError


def _files(folder: Path, ext: str, recursive: bool) -> list[Path]:
    if not folder.is_dir():
        return []
    it = folder.rglob("*") if recursive else folder.iterdir()
    return sorted(p for p in it if p.suffix.lower() == ext and p.is_file())


MOTION_SUFFIXES = (".amc", ".bvh", ".gltf", ".glb")
SELF_CONTAINED = ("bvh", "gltf")
"""The formats whose files hold their own skeleton."""


def motion_format(path: str | Path) -> str:
    """``"amc"``, ``"bvh"`` or ``"gltf"`` (``.gltf``, ``.glb``), from the file name (any other name is taken as AMC)."""
    suffix = Path(path).suffix.lower()
    return "bvh" if suffix == ".bvh" else "gltf" if suffix in (".gltf", ".glb") else "amc"


def find_motion_files(root: str | Path) -> list[Path]:
    """Every ``.amc``, ``.bvh``, ``.gltf`` and ``.glb`` file below ``root`` (or ``root`` itself if it is a file), sorted."""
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
    a BVH or glTF file is its own skeleton file."""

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
    """The motion's name: its file name without extension (``16_01``)."""
    return os.path.splitext(os.path.basename(str(path)))[0]
