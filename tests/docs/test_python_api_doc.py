"""docs/python-api.md runs as it is: its first code block on the demo library (in a scratch
folder), the second on the shared data when ``make data`` has unpacked it; a ``print`` with a
comment beside it must print that comment, and the public API has the methods the page shows."""
from __future__ import annotations

import inspect
import os
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "python-api.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", PAGE.read_text(), re.S)


def _run(code: str, folder: Path) -> None:
    """Execute ``code`` in ``folder``; every ``print(...)  # expected`` line must print ``expected``."""
    expected = {no: m.group(1).strip() for no, line in enumerate(code.splitlines(), 1)
                if (m := re.match(r"\s*print\(.*\)\s+# (.*)$", line))}
    printed: dict[int, list[str]] = {}

    def recording_print(*args, **kwargs):
        line = inspect.currentframe().f_back.f_lineno
        printed.setdefault(line, []).append(" ".join(map(str, args)))

    cwd = os.getcwd()
    os.chdir(folder)
    try:
        exec(compile(code, str(PAGE), "exec"), {"__name__": "python_api_doc", "print": recording_print})
    finally:
        os.chdir(cwd)
    for no, want in expected.items():
        assert printed.get(no) == [want], f"docs/python-api.md block line {no}: printed {printed.get(no)}, the page says {want!r}"


def test_the_first_block_runs_on_the_demo_library(tmp_path):
    _run(_blocks()[0], tmp_path)
    assert (tmp_path / "result.bvh").is_file() and (tmp_path / "walk.asf").is_file()


def test_the_shared_data_block_runs(tmp_path):
    if not (ROOT / "data" / "cmu").is_dir() or not (ROOT / "data" / "rigs").is_dir():
        pytest.skip("no shared data in data/ (make data)")
    (tmp_path / "data").symlink_to(ROOT / "data")
    _run(_blocks()[1], tmp_path)


def test_one_index_object_with_keyword_options():
    """``Index`` has build, open, ingest, reindex, verify, query and export, and no method
    takes ``**options``; the writers' keywords are :class:`Options`' fields, the query's the
    knobs of :class:`QuerySettings`."""
    from dataclasses import fields

    import smofinder
    from smofinder.pipeline.options import Options
    from smofinder.query.settings import QuerySettings

    index = smofinder.Index
    for name in ("build", "open", "ingest", "reindex", "verify", "query", "export"):
        assert callable(getattr(index, name)), name
    for name, method in inspect.getmembers(index, inspect.isfunction):
        kinds = {p.kind for p in inspect.signature(method).parameters.values()}
        assert inspect.Parameter.VAR_KEYWORD not in kinds, f"Index.{name} takes **"
    write = {f.name for f in fields(Options)}
    assert set(inspect.signature(index.build).parameters) - {"cls", "data_dir", "directory", "query_jobs"} == write
    for method in (index.ingest, index.reindex):
        assert set(inspect.signature(method).parameters) - {"self", "paths", "data_dir"} == write - {"delta", "feature"}
    knobs = {f.name for f in fields(QuerySettings)} - {"jobs"}  # the index's own threads
    for method in (index.query, index.query_features):
        assert knobs <= set(inspect.signature(method).parameters), knobs - set(inspect.signature(method).parameters)


def test_features_default_to_the_feature_of_every_new_index():
    import smofinder
    from smofinder.core.constants import DEFAULT_FEATURE

    assert DEFAULT_FEATURE == "angles28up"
    assert inspect.signature(smofinder.features).parameters["kind"].default == DEFAULT_FEATURE
    assert sys.modules["smofinder"].__version__
