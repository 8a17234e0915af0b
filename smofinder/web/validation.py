"""What the JSON API accepts: :class:`ApiError`, the checks of a request's values (numbers, strings, fields, the query's knobs) and the search words of the motion filter."""
from __future__ import annotations

import re
import reprlib

import numpy as np

from smofinder.core.constants import DTW_KINDS
from smofinder.query.coordinator import DEFAULTS


MAX_K = 100


MAX_EPSILON = 10.0


MAX_STEP = 120


UPLOAD_ID = re.compile(r"[0-9a-f]{16}")


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 80
_REPR.maxlong = 40
_REPR.maxlevel = 2


def shown(value) -> str:
    """``repr(value)``, short: a client's value as an error message quotes it."""
    try:
        return _REPR.repr(value)
    except Exception:  # an int too long for repr, say
        return f"<a {type(value).__name__}>"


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
    if isinstance(value, UrlText) and re.fullmatch(r"-?[0-9]{1,12}", value):
        value = int(value)
    if not isinstance(value, int) or isinstance(value, bool):
        raise ApiError(400, f"{name} must be an integer, got {shown(value)}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ApiError(400, f"{name} must be {within(lo, hi)}, got {value}")
    return value


def within(lo, hi) -> str:
    """``within 1..100``, ``at least 0``, ``at most 9``: a range as a message says it."""
    if lo is not None and hi is not None:
        return f"within {lo}..{hi}"
    return f"at least {lo}" if lo is not None else f"at most {hi}"


_WORD = re.compile(r"[a-z0-9]+")


def word_stem(word: str) -> str:
    """A word's plain form, so that "jumps", "jumping", "jumped" and "jump" match:
    plural and -ing/-ed endings dropped, a doubled last consonant ("running") and
    a final "e" ("dance", "dancing") too."""
    w = word.lower()
    if len(w) > 4 and w.endswith("ies"):
        w = w[:-3] + "y"
    elif len(w) > 3 and w.endswith("s") and not w.endswith("ss"):
        w = w[:-1]
    for ending in ("ing", "ed"):
        if len(w) >= len(ending) + 3 and w.endswith(ending):
            w = w[:-len(ending)]
            if len(w) > 3 and w[-1] == w[-2] and w[-1] not in "aeiouls":
                w = w[:-1]
            break
    if len(w) > 3 and w.endswith("e"):
        w = w[:-1]
    return w


# Past forms that no ending rule reaches: "ran" finds "run", "running" and "runs".
IRREGULAR = {"ran": "run", "threw": "throw", "thrown": "throw", "sat": "sit", "stood": "stand", "fell": "fall",
             "fallen": "fall", "swam": "swim", "leapt": "leap", "went": "go", "rode": "ride", "spun": "spin",
             "caught": "catch", "struck": "strike", "got": "get", "drank": "drink", "ate": "eat"}


def matches_words(text: str, words: list[str]) -> bool:
    """Whether every word of a filter is in ``text``: as the start of a word of it
    (``49_0``, ``cart``; "ran" does not match "tourrant"), or in another form of a
    word of it (``jumps`` finds "jump", "jumping" finds "jumps", "ran" finds "run")."""
    text = text.lower()
    stems = {word_stem(w) for w in _WORD.findall(text)}

    def found(w: str) -> bool:
        if re.search(r"(?<![a-z0-9])" + re.escape(w), text):
            return True
        return word_stem(w) in stems or word_stem(IRREGULAR.get(w, w)) in stems
    return all(found(w) for w in words)


def require_float(value, name: str, lo: float, hi: float) -> float:
    """``value`` (a JSON number) as a finite float within ``lo..hi``."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value):
        raise ApiError(400, f"{name} must be a number, got {shown(value)}")
    if not lo <= value <= hi:
        raise ApiError(400, f"{name} must be within {lo}..{hi}, got {value}")
    return float(value)


def require_str(value, name: str, max_len: int) -> str:
    if not isinstance(value, str):
        raise ApiError(400, f"{name} must be a string")
    if len(value) > max_len:
        raise ApiError(400, f"{name} is longer than {max_len} characters")
    return value


def one_line_short(text: str, limit: int = 300) -> str:
    """``text`` on one line, at most ``limit`` characters."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit - 1] + "…"


def query_knobs(body: dict) -> tuple[int, float, str, dict]:
    """``k``, ``epsilon``, ``dtw`` and the result rules of a query body, checked."""
    k = require_int(body.get("k", DEFAULTS.k), "k", 1, MAX_K)
    rules = result_rules(body)
    epsilon = require_float(body.get("epsilon", DEFAULTS.epsilon), "epsilon", 0.0, MAX_EPSILON)
    dtw = body.get("dtw", DEFAULTS.dtw)
    if dtw not in DTW_KINDS:
        raise ApiError(400, f"dtw must be one of {', '.join(map(repr, DTW_KINDS))}, got {shown(dtw)}")
    return k, epsilon, dtw, rules


def result_rules(body: dict) -> dict:
    """``per_motion`` and ``exclude_motion`` of a query body, as :meth:`Index.query` takes them."""
    per_motion = body.get("per_motion")
    exclude = body.get("exclude_motion", False)
    if not isinstance(exclude, bool):
        raise ApiError(400, f"exclude_motion must be true or false, got {shown(exclude)}")
    return {"per_motion": None if per_motion is None else require_int(per_motion, "per_motion", 1, MAX_K),
            "exclude_motion": exclude}


def only_fields(body: dict, allowed: set[str], what: str = "body") -> None:
    unknown = sorted(set(body) - allowed)
    if unknown:
        raise ApiError(400, f"unknown field(s) in the {what}: {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")
