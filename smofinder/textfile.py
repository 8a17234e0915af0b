"""Motion text files: reading their bytes, and the compiled number parser
shared by the AMC and BVH readers."""
from __future__ import annotations

from pathlib import Path

import numba
import numpy as np

from .errors import FormatError


def read_text_bytes(path: str, kind: str) -> bytes:
    """The bytes of a motion text file; :class:`FormatError` if it cannot be
    read, is empty, or holds NUL bytes (a binary file)."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise FormatError(path, None, f"cannot read motion: {e.strerror or e}") from None
    if not data.strip():
        raise FormatError(path, None, "empty file")
    if b"\0" in data[:4096]:
        raise FormatError(path, None, f"binary data, not a{'n' if kind[0] in 'AEIOU' else ''} {kind} text file")
    return data


def is_float(token: str) -> bool:
    """Whether ``float()`` takes ``token`` (for naming the bad value in an error)."""
    try:
        float(token)
        return True
    except ValueError:
        return False


_POW10 = np.array([10.0 ** k for k in range(23)])


def parse_numbers(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, out: np.ndarray) -> int:
    """Parse the decimal numbers ``buf[starts[i]:ends[i]]`` (bytes) into ``out``.

    Takes ``[+-]digits[.digits][(e|E)[+-]digits]``.  Returns -1, or the
    index of the first token that is not such a number.  Every value equals
    what ``float()`` gives: with up to 15 significant digits and a decimal
    exponent within ±22 it is one exact integer times or divided by an exact
    power of ten (one correctly rounded IEEE operation); the rare other
    tokens are handed to ``float()``."""
    hard = np.empty(len(starts), dtype=np.int64)
    bad, n_hard = _parse_kernel(buf, starts, ends, out, hard, _POW10)
    for i in hard[:n_hard]:
        out[i] = float(bytes(buf[starts[i]:ends[i]]))
    return bad


@numba.njit(cache=True, nogil=True)
def _parse_kernel(buf, starts, ends, out, hard, pow10):
    n_hard = 0
    for i in range(starts.shape[0]):
        pos, end = starts[i], ends[i]
        negative = buf[pos] == 45  # '-'
        if buf[pos] == 45 or buf[pos] == 43:  # '-' or '+'
            pos += 1
        mantissa, digits, exp10, seen = 0, 0, 0, False
        while pos < end and 48 <= buf[pos] <= 57:
            if digits < 18:
                mantissa = mantissa * 10 + (buf[pos] - 48)
                digits += mantissa > 0
            else:
                exp10 += 1
            seen = True
            pos += 1
        if pos < end and buf[pos] == 46:  # '.'
            pos += 1
            while pos < end and 48 <= buf[pos] <= 57:
                if digits < 18:
                    mantissa = mantissa * 10 + (buf[pos] - 48)
                    digits += mantissa > 0
                    exp10 -= 1
                seen = True
                pos += 1
        if not seen:
            return i, n_hard
        if pos < end and (buf[pos] == 101 or buf[pos] == 69):  # 'e' or 'E'
            pos += 1
            sign = 1
            if pos < end and (buf[pos] == 45 or buf[pos] == 43):
                sign = -1 if buf[pos] == 45 else 1
                pos += 1
            if pos == end:
                return i, n_hard
            e = 0
            while pos < end and 48 <= buf[pos] <= 57:
                e = min(e * 10 + (buf[pos] - 48), 100000)
                pos += 1
            exp10 += sign * e
        if pos != end:
            return i, n_hard
        if digits > 15 or exp10 > 22 or exp10 < -22:
            hard[n_hard] = i
            n_hard += 1
            continue
        value = float(mantissa)
        if exp10 > 0:
            value *= pow10[exp10]
        elif exp10 < 0:
            value /= pow10[-exp10]
        out[i] = -value if negative else value
    return -1, n_hard
