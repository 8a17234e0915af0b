"""Motion text files: reading their bytes, and the compiled number parser
shared by the AMC and BVH readers."""
from __future__ import annotations

from pathlib import Path

import numba
import numpy as np

from smofinder.errors import FormatError


def read_text_bytes(path: str, kind: str, data: bytes | None = None) -> bytes:
    """The bytes of a motion text file (``data``: its bytes, read already);
    :class:`FormatError` if it cannot be read, is empty, or holds NUL bytes
    (a binary file)."""
    if data is None:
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


POW10 = np.array([10.0 ** k for k in range(23)])


def parse_numbers(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, out: np.ndarray) -> int:
    """Parse the decimal numbers ``buf[starts[i]:ends[i]]`` (bytes; each a
    whole white-space-separated token: the bytes around it are ≤ 32) into ``out``.

    Takes ``[+-]digits[.digits][(e|E)[+-]digits]``.  Returns -1, or the
    index of the first token that is not such a number.  Every value equals
    what ``float()`` gives (see :func:`scan_number`)."""
    hard = np.empty(len(starts), dtype=np.int64)
    bad, n_hard = _parse_kernel(buf, starts, ends, out, hard, POW10)
    for i in hard[:n_hard]:
        out[i] = float(bytes(buf[starts[i]:ends[i]]))
    return bad


#: :func:`scan_number` results: a parsed value, a token to hand to ``float()``, not a number.
TOKEN_OK, TOKEN_HARD, TOKEN_BAD = 0, 1, 2


@numba.njit(cache=True, nogil=True, error_model="numpy")  # no zero test on the divisions by powers of ten
def _parse_kernel(buf, starts, ends, out, hard, pow10):
    n_hard = 0
    for i in range(starts.shape[0]):
        status, value, end = scan_number(buf, starts[i], pow10)
        if status == TOKEN_BAD or end != ends[i]:
            return i, n_hard
        if status == TOKEN_HARD:
            hard[n_hard] = i
            n_hard += 1
            continue
        out[i] = value
    return -1, n_hard


@numba.njit(cache=True, nogil=True, inline="always")
def _digit_run(buf, pos, mantissa, digits, exp10, fraction):
    """Digits from ``pos`` into the first 18 significant digits of ``mantissa``
    (``digits`` counts them; ``exp10`` follows the decimal point: −1 for each
    kept digit of a ``fraction``, +1 for each dropped digit before the point):
    ``(pos, mantissa, digits, exp10, any digit seen)``."""
    n, seen = buf.shape[0], False
    while pos < n:
        d = np.int64(buf[pos]) - 48
        if d < 0 or d > 9:
            break
        if digits < 18:
            mantissa = mantissa * 10 + d
            digits += mantissa > 0
            if fraction:
                exp10 -= 1
        elif not fraction:
            exp10 += 1
        seen = True
        pos += 1
    return pos, mantissa, digits, exp10, seen


@numba.njit(cache=True, nogil=True, inline="always")
def scan_number(buf, pos, pow10):
    """``(status, value, end)`` of the token that starts at ``buf[pos]`` (not
    white space) and ends at ``end``, the next byte ≤ 32 or the end of ``buf``
    (compiled code only).

    ``status`` is :data:`TOKEN_OK` if the token is ``[+-]digits[.digits]
    [(e|E)[+-]digits]`` with up to 15 significant digits and a decimal
    exponent within ±22: then it is one exact integer times or divided by an
    exact power of ten, one correctly rounded IEEE operation, so ``value``
    is what ``float()`` gives.  :data:`TOKEN_HARD`: a valid number outside
    that range (ask ``float()``); :data:`TOKEN_BAD`: not a number."""
    n = buf.shape[0]
    negative = buf[pos] == 45  # '-'
    if buf[pos] == 45 or buf[pos] == 43:  # '-' or '+'
        pos += 1
    pos, mantissa, digits, exp10, seen = _digit_run(buf, pos, 0, 0, 0, False)
    if pos < n and buf[pos] == 46:  # '.'
        pos, mantissa, digits, exp10, more = _digit_run(buf, pos + 1, mantissa, digits, exp10, True)
        seen = seen or more
    if pos < n and (buf[pos] == 101 or buf[pos] == 69) and seen:  # 'e' or 'E'
        pos += 1
        sign = 1
        if pos < n and (buf[pos] == 45 or buf[pos] == 43):
            sign = -1 if buf[pos] == 45 else 1
            pos += 1
        e, e_digits = 0, 0
        while pos < n:
            d = np.int64(buf[pos]) - 48
            if d < 0 or d > 9:
                break
            e = min(e * 10 + d, 100000)
            e_digits += 1
            pos += 1
        if e_digits == 0:
            seen = False
        exp10 += sign * e
    if not seen or (pos < n and buf[pos] > 32):
        while pos < n and buf[pos] > 32:
            pos += 1
        return TOKEN_BAD, 0.0, pos
    if digits > 15 or exp10 > 22 or exp10 < -22:
        return TOKEN_HARD, 0.0, pos
    value = float(mantissa)
    if exp10 > 0:
        value *= pow10[exp10]
    elif exp10 < 0:
        value /= pow10[-exp10]
    return TOKEN_OK, -value if negative else value, pos
