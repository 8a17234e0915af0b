"""Shared pieces of the benchmarks: data sets, features, timing, the results file."""
from __future__ import annotations

import atexit
import datetime as _dt
import os
import platform
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

import smofinder
from smofinder.motions.load import load_skeleton

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("SMOFINDER_DATA", ROOT / "data"))
RESULTS = ROOT / "bench" / "RESULTS.md"


def scratch(prefix: str) -> Path:
    """A new folder under the system's temporary folder for a benchmark's indexes,
    removed when the benchmark's process exits (a grown index takes 0.8 GB)."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


@dataclass
class Clip:
    """One motion file of a labelled set."""

    name: str
    label: str | None
    actor: str
    amc: Path
    asf: Path


def hdm05() -> list[Clip]:
    root = DATA / "hdm05"
    clips = []
    for line in (root / "labels.tsv").read_text().splitlines()[1:]:
        file, label, actor, _, _ = line.split("\t")
        clips.append(Clip(Path(file).stem, label, actor, root / file, root / "asf" / f"HDM_{actor}.asf"))
    return clips


def cmu() -> list[Clip]:
    root = DATA / "cmu"
    labels = dict(line.split("\t") for line in (root / "classes.tsv").read_text().splitlines()[1:])
    clips = []
    for line in (root / "trials.tsv").read_text().splitlines()[1:]:
        trial, subject = line.split("\t")[:2]
        clips.append(Clip(trial, labels.get(trial), subject, root / subject / f"{trial}.amc", root / subject / f"{subject}.asf"))
    return clips


def _features(amc: Path, asf: Path, kind: str) -> np.ndarray:
    sk = load_skeleton(asf)
    return smofinder.features(sk, smofinder.read_amc(amc, sk), kind).astype(np.float64)


def all_features(clips: list[Clip], kind: str, jobs: int = 2) -> list[np.ndarray]:
    """All-frame features of every clip, ``(n_frames, D)`` each."""
    return Parallel(n_jobs=jobs)(delayed(_features)(c.amc, c.asf, kind) for c in clips)


def weights(clip: Clip, kind: str) -> np.ndarray:
    return smofinder.feature_weights(load_skeleton(clip.asf), kind)


def warped_copy(rng: np.random.Generator, landmarks: np.ndarray, spread: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A grown motion (``bench.index_search``, ``bench.scale``): ``landmarks``
    ``(n, D)`` time-warped by a random factor in [0.7, 1.4] (resampled at
    ``t``), plus a per-copy style offset (a quarter of ``spread`` times a
    standard normal) and per-landmark noise (5 % of ``spread``): ``(copy, t, factor)``."""
    factor = rng.uniform(0.7, 1.4)
    t = np.linspace(0, len(landmarks) - 1, max(2, int(len(landmarks) * factor)))
    warped = np.array([np.interp(t, np.arange(len(landmarks)), landmarks[:, d]) for d in range(landmarks.shape[1])]).T
    copy = warped + rng.normal(size=landmarks.shape[1]) * spread / 4 + rng.normal(size=warped.shape) * spread * 0.05
    return copy, t, factor


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0


def machine() -> str:
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor()
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return f"{os.cpu_count()} cores ({model}), {mem:.0f} GiB, Python {platform.python_version()}"


def commit() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!bench/RESULTS.md"], cwd=ROOT,
                               capture_output=True, text=True).stdout.strip()
        return rev + ("+changes" if dirty else "")
    except OSError:
        return "unknown"


def append_results(title: str, body: str, quick: bool) -> None:
    """Print a section and append it, with machine, date and commit, to bench/RESULTS.md."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    section = (f"\n## {title}{' (quick)' if quick else ''}\n\n"
               f"{stamp}, commit {commit()}, {machine()}\n\n{body.rstrip()}\n")
    print(section)
    with open(RESULTS, "a") as f:
        f.write(section)


def table(header: list[str], rows: list[list]) -> str:
    def fmt(v):
        return f"{v:.3f}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
