"""The numbers the docs' prose states of the code's constants are the code's: each pattern below
must be found in its page (so that a rewording cannot drop it unchecked) and every number it
captures there must equal the constant (the sample stride, the query's step, deltas, penalties,
the query's knobs, the web API's limits)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _checks() -> list[tuple[str, str, object]]:
    from smofinder.core.constants import DEFAULT_FEATURE, FEATURE_DELTAS, SAMPLE_STEP, WARP_PENALTIES
    from smofinder.query import scoring
    from smofinder.query.settings import DEFAULTS
    from smofinder.service import min_clip_frames
    from smofinder.web import uploads, validation

    return [
        ("docs/storage.md", r"sampled every\s+`stride` frames.*?every (\d+) frames at 120 Hz \(`SAMPLE_STEP`\)", SAMPLE_STEP),
        ("docs/storage.md", r"frames between two samples: (\d+) at 120 Hz", SAMPLE_STEP),
        ("docs/storage.md", r"frames between two samples: \d+ at 120 Hz, `max\(1, round\((\d+) ·", SAMPLE_STEP),
        ("smofinder/core/constants.py", r"first-stage step \(``QuerySettings.step``, (\d+)\)", DEFAULTS.step),
        ("docs/python-api.md", r"(\d+) at 120 Hz with the default step \d+", min_clip_frames(120.0, DEFAULTS.step)),
        ("docs/python-api.md", r"\d+ at 120 Hz with the default step (\d+)", DEFAULTS.step),
        ("docs/benchmarks.md", r"Defaults: feature `(\w+)`", DEFAULT_FEATURE),
        ("docs/benchmarks.md", r"Defaults: feature `\w+`, δ = ([\d.]+)", FEATURE_DELTAS[DEFAULT_FEATURE]),
        ("docs/benchmarks.md", r"`angles28` at δ = ([\d.]+)", FEATURE_DELTAS["angles28"]),
        ("docs/benchmarks.md", r"`posH93` at ([\d.]+) beside it", FEATURE_DELTAS["posH93"]),
        ("docs/benchmarks.md", r"ε = ([\d.]+), \d+\s+anchors", DEFAULTS.epsilon),
        ("docs/benchmarks.md", r"ε = [\d.]+, (\d+)\s+anchors per end", DEFAULTS.n_candidates),
        ("docs/benchmarks.md", r"exact open-end DTW every (\d+)th frame", DEFAULTS.step),
        ("docs/benchmarks.md", r"on every (\d+)nd\s+frame sample", scoring.EVERY),
        ("docs/method.md", r"anchor's passage on every (\d+)nd of them", scoring.EVERY),
        ("docs/method.md", r"at step (\d+) \(52", DEFAULTS.step),
        ("docs/web-api.md", r'"k": (\d+) \(1–\d+\)', DEFAULTS.k),
        ("docs/web-api.md", r'"k": \d+ \(1–(\d+)\)', validation.MAX_K),
        ("docs/web-api.md", r'"epsilon": ([\d.]+) \(0–\d+\)', DEFAULTS.epsilon),
        ("docs/web-api.md", r'"epsilon": [\d.]+ \(0–(\d+)\)', validation.MAX_EPSILON),
        ("docs/web-api.md", r"`step` \(1–(\d+), default", validation.MAX_STEP),
        ("docs/web-api.md", r"the (\d+) most recently used uploads", uploads.MAX_UPLOADS),
        ("docs/web-api.md", r"holding at most (\d+) MB of parsed motions", uploads.MAX_UPLOAD_BYTES >> 20),
        ("docs/web-api.md", r"the indexed motions it has read \((\d+), \d+ MB\)", uploads.MAX_SOURCES),
        ("docs/web-api.md", r"the indexed motions it has read \(\d+, (\d+) MB\)", uploads.MAX_SOURCE_BYTES >> 20),
    ] + [("docs/cli.md", rf"default: [^\]]*?([\d.]+) for {kind}\b", value) for kind, value in FEATURE_DELTAS.items()] \
      + [("docs/method.md", rf"warping path adds λ.*?([\d.]+) for `{kind}`", WARP_PENALTIES[kind])
         for kind in ("angles28up", "angles28", "posH93", "posH93rel")] \
      + [("docs/method.md", r"warping path adds λ.*?for `angles28`\s+and `angles28vel`", None)]


@pytest.mark.parametrize("page, pattern, value", _checks(), ids=lambda v: str(v)[:40])
def test_a_constant_the_docs_state_is_the_codes(page, pattern, value):
    text = (ROOT / page).read_text()
    found = list(re.finditer(pattern, text, re.S))
    assert found, f"{page} no longer says /{pattern}/: say the number again, or change this test with it"
    for m in found if value is not None else []:
        said = m.group(1)
        assert (said == value if isinstance(value, str) else float(said) == float(value)), \
            f"{page} says {said} where the code has {value} (/{pattern}/)"
