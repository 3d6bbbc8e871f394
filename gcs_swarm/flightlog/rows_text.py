"""One tick's rows of flight.csv as text: a compiled fixed-point writer and its printf twin.

A tick of 43 uavs is 43 rows of 11 fixed-point numbers: printf-style formatting (``%`` with one
template of 600 fields) cost ~120 us a tick, the largest part of the offline flight's time after
the controller, and ~2 ms a tick at 1,000 uavs in the live loop. :func:`format_tick` writes the
same text with a loop compiled by numba (cached on disk): each number is rounded half to even
at its column's decimals (:data:`~.format._DECIMALS`) and its digits written out.

The text is printf's (:func:`format_tick_printf`, the twin) except where ``x * 10**d`` lands
within a rounding error of a half (one value in ~10^8): printf rounds the exact binary value,
the writer the product, which is also what :class:`~.kept.KeptRows` (``np.round``) keeps, so the
summary of the kept rows is the file's to the bit. Values too large for 64-bit fixed point
(|x| >= 1e14) and non-finite ones take printf's route or spelling (``nan``, ``inf``);
``tests/test_flightlog.py`` compares the two.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .format import _DECIMALS

__all__ = ["RowText", "format_tick", "format_tick_printf", "warm_up"]

# the recorder's row: tick, t, x, y, z, vx, vy, vz, ax, ay, az, err, alive, saturated
_FLOAT_COLS = ("t", "x", "y", "z", "vx", "vy", "vz", "ax_cmd", "ay_cmd", "az_cmd", "err")
_DIGITS = np.array([_DECIMALS[c] for c in _FLOAT_COLS], dtype=np.int64)
_LARGEST = 1e14  # |x| * 10**4 stays exact in int64 far below this
_WIDTH = 24  # the widest fixed-point number below _LARGEST: sign, 14 + 1 + 4 digits


class RowText:
    """The constant parts of a log's rows: per uav ``",{uav},{sysid},{group},{role},"`` (after
    ``t``), and the printf templates of the twin."""

    def __init__(self, middles: list[str]) -> None:
        raw = [m.encode("utf-8") for m in middles]
        self.n = len(raw)
        self.middle = np.frombuffer(b"".join(raw), dtype=np.uint8) if raw else np.zeros(0, np.uint8)
        self.offsets = np.cumsum([0, *map(len, raw)]).astype(np.int64)
        self.middles = list(middles)
        d = _DECIMALS
        head = "%d,%." + str(d["t"]) + "f"
        nums = ",".join(f"%.{d[c]}f" for c in _FLOAT_COLS[1:])
        self._templates = [(head + m.replace("%", "%%") + nums + ",") for m in middles]
        self._longest_middle = max(map(len, raw), default=0)

    def capacity(self, stage_bytes: int) -> int:
        """Bytes enough for one tick's rows."""
        return self.n * (2 * 21 + 11 * _WIDTH + self._longest_middle + stage_bytes + 16)

    def printf_template(self, stage: str) -> str:
        """The twin's template of a whole tick for ``stage``."""
        safe = stage.replace("%", "%%")
        return "".join(t + safe + ",%d,%d\n" for t in self._templates)


def format_tick(text: RowText, row: NDArray[np.float64], stage: str) -> str:
    """The rows of one tick (``row`` (N, 14), the recorder's columns) as flight.csv text, by the
    compiled writer (see the module); printf's for a tick with a value it cannot write."""
    stage_b = np.frombuffer(stage.encode("utf-8"), dtype=np.uint8)
    buf = np.empty(text.capacity(stage_b.size), dtype=np.uint8)
    used = _write_tick(buf, np.ascontiguousarray(row, dtype=np.float64), text.middle, text.offsets, stage_b, _DIGITS,
                       _POW10)
    if used < 0:
        return format_tick_printf(text, row, stage)
    return buf[:used].tobytes().decode("utf-8")


def warm_up() -> None:
    """Load the compiled writer and the summary's closest-approach loop now (numba's first call
    in a process costs ~0.5 s): a recorder does before its first tick."""
    from .closest import closest_pair_small

    format_tick(RowText([",0,1,0,leader,"]), np.zeros((1, 14)), "-")
    closest_pair_small(np.zeros((1, 2, 3)), np.ones((1, 2), dtype=np.bool_))


def format_tick_printf(text: RowText, row: NDArray[np.float64], stage: str) -> str:
    """:func:`format_tick` by printf-style formatting (the general twin)."""
    return text.printf_template(stage) % tuple(row.ravel().tolist())


_POW10 = np.array([10 ** k for k in range(20)], dtype=np.uint64)


@njit(cache=True, nogil=True)
def _put_digits(buf, p, v, width, ten):
    """Write the last ``width`` decimal digits of ``v`` (uint64, zero-padded) at ``buf[p]``;
    the next position."""
    for k in range(width - 1, -1, -1):
        q = v // ten
        buf[p + k] = np.uint8(48 + (v - q * ten))
        v = q
    return p + width


@njit(cache=True, nogil=True)
def _put_uint(buf, p, v, pow10):
    """Write the decimal digits of ``v`` (uint64) at ``buf[p]``; the next position."""
    n = 1
    while n < 20 and v >= pow10[n]:
        n += 1
    return _put_digits(buf, p, v, n, np.uint64(10))


@njit(cache=True, nogil=True)
def _put_fixed(buf, p, x, decimals, pow10):
    """Write ``x`` with ``decimals`` digits after the point (half to even), as ``%.{d}f`` spells
    it (``-0.000`` for a small negative, ``nan``, ``inf``, ``-inf``); -1 if too large."""
    if x != x:
        buf[p] = 110
        buf[p + 1] = 97
        buf[p + 2] = 110
        return p + 3
    if np.signbit(x):
        buf[p] = 45
        p += 1
        x = -x
    if x == math.inf:
        buf[p] = 105
        buf[p + 1] = 110
        buf[p + 2] = 102
        return p + 3
    if x >= _LARGEST:
        return -1
    scale = pow10[decimals]
    y = x * float(scale)
    f = math.floor(y)
    r = y - f
    k = np.uint64(f)
    if r > 0.5 or (r == 0.5 and (k & np.uint64(1)) == np.uint64(1)):
        k += np.uint64(1)
    whole = k // scale
    p = _put_uint(buf, p, whole, pow10)
    buf[p] = 46
    p += 1
    return _put_digits(buf, p, k - whole * scale, decimals, np.uint64(10))


@njit(cache=True, nogil=True)
def _write_tick(buf, row, middle, offsets, stage, digits, pow10):
    """Every uav's line of one tick into ``buf``; the bytes used, or -1 (a value too large)."""
    p = 0
    for i in range(row.shape[0]):
        p = _put_uint(buf, p, np.uint64(row[i, 0]), pow10)
        buf[p] = 44
        p = _put_fixed(buf, p + 1, row[i, 1], digits[0], pow10)
        if p < 0:
            return -1
        for b in range(offsets[i], offsets[i + 1]):
            buf[p] = middle[b]
            p += 1
        for c in range(1, 11):
            p = _put_fixed(buf, p, row[i, c + 1], digits[c], pow10)
            if p < 0:
                return -1
            buf[p] = 44
            p += 1
        for b in range(stage.shape[0]):
            buf[p] = stage[b]
            p += 1
        buf[p] = 44
        p = _put_uint(buf, p + 1, np.uint64(row[i, 12]), pow10)
        buf[p] = 44
        p = _put_uint(buf, p + 1, np.uint64(row[i, 13]), pow10)
        buf[p] = 10
        p += 1
    return p
