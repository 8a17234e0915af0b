"""Motion text files: reading their bytes, the rule of what a number is,
and the compiled number parser shared by the AMC and BVH readers.

A number of an AMC, ASF or BVH file is ``[+-]digits[.digits][(e|E)[+-]digits]``
in ASCII digits (:func:`is_number`; :func:`scan_number` applies the same rule
in compiled code), a count or frame number ASCII digits alone (:func:`is_whole`).
``float()`` and ``int()`` take more (``1_0``, the digits of other scripts,
white space around; ``str.isdigit()`` takes ``²``) and raise where a reader
must not (``int()`` of over 4,300 digits): the readers apply them only to
tokens the rule has let through (:func:`to_float`, :func:`to_whole`)."""
from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import numpy as np

from smofinder.core.compiled import njit
from smofinder.core.errors import FormatError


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


#: A number as the motion formats write them: ``[+-]digits[.digits][(e|E)[+-]digits]``,
#: ASCII digits only, what :func:`scan_number` takes (``float()`` takes more:
#: ``1_0``, the digits of other scripts, ``nan``, ``infinity``, white space around).
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
_NUMBER_BYTES = re.compile(_NUMBER.pattern.encode())
#: The words ``float()`` reads as NaN or infinity: numbers of no format, but
#: reported as non-finite values (the readers refuse those) rather than as text.
_NON_FINITE = frozenset(("nan", "inf", "infinity"))
#: The most digits of a whole number (a frame number or a count): 10^18 fits in 64 bits.
MAX_WHOLE_DIGITS = 18
#: The largest magnitude of a motion value (file units or angle units) the BVH and AMC readers take:
#: beyond it a pose's arithmetic overflows or loses all precision (1e154 squared is not finite).
MAX_VALUE = 1e9


def is_number(token: str | bytes) -> bool:
    """Whether ``token`` is a decimal number as the AMC, ASF and BVH formats
    write them: ``[+-]digits[.digits][(e|E)[+-]digits]`` (at least one digit
    before the exponent), ASCII digits only.  The one rule of the Python
    paths; the compiled :func:`scan_number` applies the same one."""
    return (_NUMBER_BYTES if isinstance(token, bytes) else _NUMBER).match(token) is not None


def to_float(token: str | bytes) -> float | None:
    """``float(token)`` if ``token`` :func:`is_number` (possibly ±inf: ``1e999``),
    NaN or ±inf for the words ``nan``, ``inf`` and ``infinity`` (so that the
    reader reports a non-finite value), else ``None``: not a number."""
    if (_NUMBER_BYTES if isinstance(token, bytes) else _NUMBER).match(token) is not None:  # is_number, inlined
        return float(token)
    word = (token.decode("latin-1") if isinstance(token, bytes) else token).lower().lstrip("+-")
    if word in _NON_FINITE and len(token) - len(word) <= 1:
        return float(token)
    return None


def is_whole(token: str | bytes) -> bool:
    """Whether ``token`` is a whole number: ASCII digits only (no sign), any
    number of them (``str.isdigit`` also takes ``²`` and other scripts' digits)."""
    return len(token) > 0 and token.isascii() and token.isdigit()


def to_whole(token: str | bytes) -> int | None:
    """The value of a whole number (:func:`is_whole`) of at most
    :data:`MAX_WHOLE_DIGITS` significant digits, else ``None`` (``int()``
    would refuse over 4,300 digits, and no count or frame number is that large)."""
    if not is_whole(token) or len(token.lstrip(b"0" if isinstance(token, bytes) else "0")) > MAX_WHOLE_DIGITS:
        return None
    return int(token)


def shown(token: str, limit: int = 40) -> str:
    """``repr(token)`` for an error message, cut to ``limit`` characters (a
    token of 5,000 digits is named by its start and its length)."""
    return repr(token) if len(token) <= limit else f"{token[:limit] + '…'!r} ({len(token)} characters)"


def number_text(value: float, digits: int | None = None) -> str:
    """The shortest decimal text that reads back as ``value`` (``repr`` of the
    float: ``-0.5``, ``1e-14``), or ``value`` to ``digits`` significant
    digits: what the writers write, which :func:`is_number` takes."""
    return repr(float(value)) if digits is None else format(float(value), f".{digits}g")


def write_atomic(files: dict[Path, bytes]) -> None:
    """Write each ``path: bytes`` of ``files`` so that no reader ever sees a
    half-written file: every file goes to a temporary file in its folder
    (flushed and fsynced) first, and only when all are written are they
    renamed over their names, one after the other.  On an error the
    temporary files are removed, and so are the files of this call renamed
    already that did not exist before (one that replaced a file stays)."""
    temps: list[tuple[str, Path]] = []
    created: list[Path] = []
    try:
        for path, data in files.items():
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            temps.append((tmp, path))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o666 & ~_umask())
        for tmp, path in temps:
            new = not os.path.lexists(path)
            os.replace(tmp, path)
            if new:
                created.append(path)
    except BaseException:
        for path in created:
            try:
                os.unlink(path)
            except OSError:
                pass
        raise
    finally:
        for tmp, _ in temps:
            if os.path.exists(tmp):
                os.unlink(tmp)


def _umask() -> int:
    """The process's umask, read without changing it (``os.umask`` would set it
    for every thread a moment): Linux's ``/proc/self/status``, else 022."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o022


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
        out[i] = hard_number(bytes(buf[starts[i]:ends[i]]))
    return bad


def hard_number(token: bytes) -> float:
    """The value of a token :func:`scan_number` calls :data:`TOKEN_HARD`:
    ``float(token)``, which is safe there, as the token has passed the
    compiled check of the number rule (:func:`is_number`'s) already."""
    return float(token)


#: :func:`scan_number` results: a parsed value, a token to hand to ``float()``, not a number.
TOKEN_OK, TOKEN_HARD, TOKEN_BAD = 0, 1, 2


@njit(cache=True, nogil=True, error_model="numpy")  # no zero test on the divisions by powers of ten
def _parse_kernel(buf, starts, ends, out, hard, pow10):
    n_hard = 0
    for i in range(starts.shape[0]):
        status, value, end = plain_decimal(buf, starts[i], pow10)  # the usual token, 8 bytes at a time
        if status != TOKEN_OK:
            status, value, end = scan_number(buf, starts[i], pow10)
        if status == TOKEN_BAD or end != ends[i]:
            return i, n_hard
        if status == TOKEN_HARD:
            hard[n_hard] = i
            n_hard += 1
            continue
        out[i] = value
    return -1, n_hard


@njit(cache=True, nogil=True, inline="always")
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


_ZEROS, _HIGH_BITS = np.uint64(0x3030303030303030), np.uint64(0x8080808080808080)


@njit(cache=True, nogil=True, inline="always")
def _eight(buf, pos):
    """Bytes ``pos … pos + 7`` as one little-endian 64-bit word (the first byte lowest)."""
    return (np.uint64(buf[pos]) | np.uint64(buf[pos + 1]) << np.uint64(8) | np.uint64(buf[pos + 2]) << np.uint64(16)
            | np.uint64(buf[pos + 3]) << np.uint64(24) | np.uint64(buf[pos + 4]) << np.uint64(32)
            | np.uint64(buf[pos + 5]) << np.uint64(40) | np.uint64(buf[pos + 6]) << np.uint64(48)
            | np.uint64(buf[pos + 7]) << np.uint64(56))


@njit(cache=True, nogil=True, inline="always")
def _digit_count(word):
    """How many ASCII digits begin ``word`` (its low bytes), up to 8: a byte ``b``
    is a digit when ``b − '0'`` neither wraps below 0 nor reaches 10 (``+ 0x76``
    carries it into bit 7), tested in all 8 bytes at once."""
    t = word - _ZEROS  # a borrow only reaches the bytes after the first non-digit
    other = (t | (t + np.uint64(0x7676767676767676))) & _HIGH_BITS
    if other == 0:
        return 8
    first = (other & (np.uint64(0) - other)) >> np.uint64(7)  # 1 in the first non-digit byte: 2^(8 i)
    return np.int64((first * np.uint64(0x0001020304050607)) >> np.uint64(56))  # byte 7 of the product holds i


@njit(cache=True, nogil=True, inline="always")
def _digits_value(word, count):
    """The value of the ``count`` (1 to 7) ASCII digits that begin ``word``."""
    t = (word - _ZEROS) << np.uint64(8 * (8 - count))  # the digits to the top, as if led by zeros
    t = (t * np.uint64(10) + (t >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)  # pairs of digits
    t = (t * np.uint64(100) + (t >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)  # fours
    t = (t * np.uint64(10000) + (t >> np.uint64(32))) & np.uint64(0xFFFFFFFF)  # all of them
    return np.int64(t)


@njit(cache=True, nogil=True, inline="always")
def plain_decimal(buf, pos, pow10):
    """:func:`scan_number` of a ``[+-]digits[.digits]`` token of up to 7
    digits before the point and 7 after (an exact integer over an exact power
    of ten), 8 bytes at a time; any other token, or one within 17 bytes of the
    end of ``buf``, gives :data:`TOKEN_BAD` here, for :func:`scan_number` to read in full.
    A kernel calls the two itself, one after the other: inside :func:`scan_number`, or in a
    wrapper of the two, the kernel compiled to code slower for every token (the CMU set's
    numbers parsed in 0.84–1.10 s against 0.59–0.77 s, interleaved runs)."""
    if pos + 17 > buf.shape[0]:  # room for the two words read
        return TOKEN_BAD, 0.0, pos
    negative = buf[pos] == 45  # '-'
    if buf[pos] == 45 or buf[pos] == 43:  # '-' or '+'
        pos += 1
    word = _eight(buf, pos)
    whole = _digit_count(word)
    if whole == 8:
        return TOKEN_BAD, 0.0, pos
    mantissa = _digits_value(word, whole) if whole else 0
    pos += whole
    fraction = 0
    if buf[pos] == 46:  # '.'
        pos += 1
        word = _eight(buf, pos)
        fraction = _digit_count(word)
        if fraction == 8:
            return TOKEN_BAD, 0.0, pos
        if fraction:
            mantissa = mantissa * np.int64(pow10[fraction]) + _digits_value(word, fraction)
        pos += fraction
    if whole + fraction == 0 or buf[pos] > 32:
        return TOKEN_BAD, 0.0, pos
    value = float(mantissa)
    if fraction:
        value /= pow10[fraction]
    return TOKEN_OK, -value if negative else value, pos


@njit(cache=True, nogil=True, inline="always")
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
