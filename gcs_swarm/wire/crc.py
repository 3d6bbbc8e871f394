"""CRC-16/MCRF4XX, MAVLink's checksum (X.25 with init 0xFFFF, no final xor): one buffer, or many
frames of one length at once."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

__all__ = ["CRC_TABLE", "crc16", "crc_mcrf4xx", "crc_rows"]


def _crc_table() -> NDArray[np.uint16]:
    # reflected polynomial 0x8408 (0x1021 bit-reversed), init 0xFFFF, no final xor
    table = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table[i] = crc
    return table


#: The byte-wise lookup table of CRC-16/MCRF4XX.
CRC_TABLE = _crc_table()
_CRC_TABLE_LIST = [int(x) for x in CRC_TABLE]


def crc_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data``, continuing from ``crc``; pure Python, table-driven."""
    table = _CRC_TABLE_LIST
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


crc16: Callable[[bytes], int]
try:  # the C implementation pymavlink itself uses when installed
    from fastcrc.crc16 import mcrf4xx as crc16
except ImportError:  # pragma: no cover - same result, slower
    crc16 = crc_mcrf4xx

#: Below this many rows, :func:`crc_rows` loops over rows (a column-wise NumPy pass costs the
#: same for 1 row as for ~24).
_NUMPY_MIN_ROWS = 24


def crc_rows(rows: NDArray[np.uint8], extra: int) -> NDArray[np.uint16]:
    """The CRC-16/MCRF4XX of every row of ``rows`` (shape (N, L)) followed by the byte ``extra``
    (a message's CRC_EXTRA): column-wise with the table for many rows, one row at a time for few."""
    n = rows.shape[0]
    if n < _NUMPY_MIN_ROWS:
        tail = bytes((extra,))
        return np.fromiter((crc16(r.tobytes() + tail) for r in rows), dtype=np.uint16, count=n)
    cols = np.ascontiguousarray(rows.T).astype(np.uint16)
    crc = np.full(n, 0xFFFF, dtype=np.uint16)
    table = CRC_TABLE
    for col in cols:
        crc = (crc >> 8) ^ table[(crc ^ col) & 0xFF]
    return (crc >> 8) ^ table[(crc ^ extra) & 0xFF]
