"""The README's sample query output is what the real command prints now.

The default feature and the query's rules change; when they do, this fails
until the sample is regenerated: ``.venv/bin/python docs/readme_sample.py
--shards shards/ --write`` (``shards/`` an index of data/cmu)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("readme_sample", ROOT / "docs" / "readme_sample.py")
readme_sample = importlib.util.module_from_spec(spec)
spec.loader.exec_module(readme_sample)


def test_the_readme_sample_output_is_a_fresh_run(cmu, cmu_index):
    fresh = readme_sample.sample(cmu_index.directory, cmu)
    assert readme_sample.in_readme() == fresh, (
        "README.md's sample output is not what smofinder-query prints now; regenerate it with "
        "'.venv/bin/python docs/readme_sample.py --shards shards/ --write'\n" + fresh)
