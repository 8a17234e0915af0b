"""From clone to answers (issue 31): ``python -m bench.install`` (``make bench-install``).

In one run, from the same pip cache and the same Python, it times

* *plain*: ``python -m venv`` and ``pip install`` of the runtime dependencies
  of pyproject.toml (what any venv with them costs here), and
* *demo*: ``make demo`` in a fresh ``git clone`` of this repository's HEAD
  (a new venv, the install, the first run's compilation, the printed answers),
  step by step (the lines make prints), then a second ``make demo`` (nothing
  left to install or compile),

and prints both, with the target: demo within 2.5 x plain + 30 s.  The clone is
of the committed HEAD (commit first); its folder is removed afterwards unless
``--keep``.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def runtime_dependencies() -> list[str]:
    """``[project] dependencies`` of pyproject.toml (read without tomllib, which Python 3.10 lacks)."""
    block = re.search(r"^dependencies = \[(.*?)^\]", (ROOT / "pyproject.toml").read_text(), re.S | re.M).group(1)
    return re.findall(r'^\s*"([^"]+)"', block, re.M)


def _timed(cmd: list[str], cwd: Path, env: dict) -> tuple[float, list[tuple[float, str]]]:
    """Run ``cmd``; returns its seconds and each output line with the second it appeared at."""
    t0 = time.perf_counter()
    lines = []
    with subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) as p:
        for line in p.stdout:
            lines.append((time.perf_counter() - t0, line.rstrip()))
    seconds = time.perf_counter() - t0
    if p.returncode:
        sys.exit("\n".join(text for _, text in lines[-30:]) + f"\n{' '.join(cmd)} failed ({p.returncode})")
    return seconds, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", default="python3", help="the Python of both venvs")
    ap.add_argument("--ref", default="HEAD", help="the commit to clone (default HEAD)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch folder")
    ap.add_argument("--make-args", default="", help="extra make arguments for the demo, e.g. AOT=1")
    args = ap.parse_args(argv)
    scratch = Path(tempfile.mkdtemp(prefix="smofinder-install-"))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "NUMBA_CACHE_DIR")}
    try:
        plain = _timed([args.python, "-m", "venv", "plain"], scratch, env)[0]
        plain += _timed(["plain/bin/pip", "install", "--quiet", *runtime_dependencies()], scratch, env)[0]
        ref = subprocess.run(["git", "rev-parse", args.ref], cwd=ROOT, capture_output=True, text=True, check=True)
        subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", "--no-checkout", str(ROOT), "clone"],
                       cwd=scratch, check=True)
        subprocess.run(["git", "checkout", "--quiet", ref.stdout.strip()], cwd=scratch / "clone", check=True)
        make = ["make", "demo", f"PYTHON={args.python}", *args.make_args.split()]
        demo, lines = _timed(make, scratch / "clone", env)
        again, _ = _timed(make, scratch / "clone", env)
    finally:
        if args.keep:
            print(f"kept: {scratch}")
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    limit = 2.5 * plain + 30
    version = subprocess.run([args.python, "-V"], capture_output=True, text=True).stdout.strip()
    print(f"{version}, load {os.getloadavg()[0]:.1f} at the end, {os.cpu_count()} cores")
    print("make demo on a fresh clone, step by step (second the line appeared):")
    for at, text in lines:
        if not re.match(r"\s+\d+\s", text):  # the answers are printed below
            print(f"  {at:6.1f} s  {text[:110]}")
    print("the answers:")
    for _, text in lines:
        if re.match(r"(rank|\s+\d+\s)", text):
            print("  " + text)
    print(f"plain venv + runtime dependencies: {plain:.1f} s")
    print(f"make demo, fresh clone:            {demo:.1f} s  (target: 2.5 x {plain:.1f} + 30 = {limit:.1f} s: "
          f"{'met' if demo <= limit else 'NOT met'})")
    print(f"make demo, second time:            {again:.1f} s")
    return 0 if demo <= limit else 1


if __name__ == "__main__":
    sys.exit(main())
