"""The ahead-of-time kernels (smofinder/core/compiled.py): the same answers as the JIT,
chosen only when built from the running sources, and the JIT for any call
they were not built for."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

import smofinder
from smofinder.core import compiled
from smofinder.demo import unpack_demo_library

ROOT = Path(__file__).resolve().parents[2]


def _run(code: str, mode: str = "auto") -> str:
    env = {**os.environ, "SMOFINDER_COMPILED": mode}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return done.stdout


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("compiled")
    library = unpack_demo_library(root)
    smofinder.build_index(library, root / "shards", jobs=1)
    return library, root / "shards"


@pytest.fixture(scope="module")
def built() -> None:
    """The optional ahead-of-time module of these sources (built here, about a minute, if they
    changed since ``make aot``); skipped without the ``aot`` extra (numba's pycc needs setuptools)."""
    pytest.importorskip("setuptools", reason="the aot extra (setuptools) is not installed: no ahead-of-time build")
    if compiled.stale_reason() is not None:
        subprocess.run([sys.executable, "-m", "smofinder.warmup", "--aot"], check=True, capture_output=True, cwd=ROOT)
    assert compiled.stale_reason() is None


VALUES = [
    np.zeros((3, 4)), np.zeros((3, 4), dtype=np.float32), np.zeros((3, 4), order="F"), np.zeros((4, 6))[:, ::2],
    np.zeros(5, dtype=np.int64), np.zeros(0), np.zeros((2, 3, 4), dtype=np.uint8), np.arange(6.0)[::2],
    3, 2.5, True, np.float32(1.5), np.int32(7), np.float64(2.0),
]


@pytest.mark.parametrize("value", VALUES, ids=[f"{type(v).__name__}{i}" for i, v in enumerate(VALUES)])
def test_the_key_of_a_value_is_the_key_of_numbas_type_for_it(value):
    assert compiled.arg_key(value) == compiled._numba_key(numba.typeof(value))
    if isinstance(value, np.ndarray):
        readonly = value.copy(order="K") if value.flags.c_contiguous or value.flags.f_contiguous else value.copy()
        readonly.flags.writeable = False
        assert compiled.arg_key(readonly) == compiled._numba_key(numba.typeof(readonly))


QUERY = """
import json, sys
import smofinder
from smofinder.core import compiled
compiled.prefer_ahead_of_time()
with smofinder.open_index("{shards}") as index:
    matches = index.query("{clip}", 100, 340, k=5)
print(json.dumps({{"mode": compiled._mode, "numba": "numba" in sys.modules,
                  "matches": [[m.motion, m.start, m.end, m.distance] for m in matches]}}))
"""


@pytest.mark.slow
def test_a_query_gives_the_same_answer_ahead_of_time_as_with_the_jit(built, demo):
    library, shards = demo
    code = QUERY.format(shards=shards, clip=library / "49" / "49_06.amc")
    aot, jit = json.loads(_run(code, "auto")), json.loads(_run(code, "jit"))
    assert (aot["mode"], aot["numba"]) == ("aot", False)  # a fresh process never loads numba
    assert (jit["mode"], jit["numba"]) == ("jit", True)
    assert len(aot["matches"]) == 5
    assert [m[:3] for m in aot["matches"]] == [m[:3] for m in jit["matches"]]  # motions and frames
    # fastmath kernels (feature/distance.py) may round the last bit differently for other processors
    assert [m[3] for m in aot["matches"]] == pytest.approx([m[3] for m in jit["matches"]], rel=1e-12, abs=1e-15)


@pytest.mark.slow
def test_a_call_the_build_did_not_see_goes_to_the_jit(built):
    out = json.loads(_run("""
import json, sys
import numpy as np
from smofinder.core import compiled
compiled.prefer_ahead_of_time()
from smofinder.feature.distance import code_distances
rng = np.random.default_rng(1)
a, codes = rng.random((6, 4)), rng.integers(0, 2 ** 16, (6, 4)).astype(np.uint16)
offset, scale, owner, rows = rng.random((2, 4)), rng.random((2, 4)) * 1e-4, np.array([0, 1, 1, 0, 1, 0]), np.arange(6)
seen = code_distances(a, codes, offset, scale, owner, rows)  # the types every query gives it: ahead of time
before = [compiled._mode, "numba" in sys.modules]
unseen = code_distances(a.astype(np.float32), codes, offset, scale, owner, rows)  # float32: never built
b = offset[owner] + scale[owner] * codes[rows]
ref = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1))
print(json.dumps({"before": before, "after": [compiled._mode, "numba" in sys.modules],
                  "seen": float(abs(seen - ref).max()), "unseen": float(abs(unseen - ref).max())}))
"""))
    assert out["before"] == ["aot", False] and out["after"] == ["jit", True]
    assert out["seen"] < 1e-12 and out["unseen"] < 1e-5


@pytest.mark.slow
def test_a_module_built_from_other_sources_is_not_used(built, tmp_path):
    table = json.loads(compiled.TABLE.read_text())
    table["sources"] = "0" * 64
    stale = tmp_path / "_kernels.json"
    stale.write_text(json.dumps(table))
    out = _run(f"""
from pathlib import Path
import sys
from smofinder.core import compiled
compiled.prefer_ahead_of_time()
compiled.TABLE = Path({str(stale)!r})
print(compiled.stale_reason())
from smofinder.query.dtw import dtw_exact
import numpy as np
dtw_exact(np.zeros((4, 2)), np.ones((5, 2)), 0.5)
print(compiled._mode, "numba" in sys.modules)
""")
    assert out.splitlines() == [f"{compiled.TABLE.name} was built from other sources", "jit True"]


@pytest.mark.slow
def test_the_query_command_starts_without_numba_and_the_api_keeps_the_jit(built, demo):
    library, shards = demo
    clip = str(library / "49" / "49_06.amc")
    cli = _run(f"""
import sys
from smofinder.cli import query_main
query_main(["--shards", {str(shards)!r}, {clip!r}, "--frames", "120:360", "-k", "3"], standalone_mode=False)
print("numba" in sys.modules)
""")
    assert "49_06" in cli and cli.splitlines()[-1] == "False"
    api = _run(f"""
import sys
import smofinder
from smofinder.core import compiled
with smofinder.open_index({str(shards)!r}) as index:
    index.query({clip!r}, 120, 360, k=3)
print(compiled._mode, "numba" in sys.modules)
""")
    assert api.split() == ["jit", "True"]


def test_without_the_ahead_of_time_module_the_query_command_runs_on_the_jit(demo, tmp_path):
    """AOT is an optional fast path: with no module (no ``make aot``), a short command that asks for a
    fast start falls back to numba's JIT, silently, with the same answers as the Python API's."""
    library, shards = demo
    clip = str(library / "49" / "49_06.amc")
    out = _run(f"""
import sys
from pathlib import Path
from smofinder.core import compiled
compiled.TABLE = Path({str(tmp_path / "none" / "_kernels.json")!r})
from smofinder.cli import query_main
query_main(["--shards", {str(shards)!r}, {clip!r}, "--frames", "120:360", "-k", "3", "--json"], standalone_mode=False)
print(compiled._mode, "numba" in sys.modules)
""")
    answer, mode = out.rsplit("\n", 2)[0], out.split("\n")[-2]
    assert mode == "jit True"
    api = _run(f"""
import json
import smofinder
with smofinder.open_index({str(shards)!r}) as index:
    print(json.dumps([m.to_dict() for m in index.query({clip!r}, 120, 360, k=3)], indent=2))
""", "jit")
    assert json.loads(answer) == json.loads(api)


def test_the_ahead_of_time_build_is_an_optional_extra_and_numba_is_bounded():
    """pycc needs setuptools, which Python 3.12+ venvs lack: the aot extra declares it; numba has an upper bound."""
    text = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^aot = \[.*"setuptools>=', text, re.M)
    assert re.search(r'"numba>=[0-9.]+,<[0-9.]+"', text)
