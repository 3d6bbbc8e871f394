"""CRC-16/MCRF4XX, MAVLink's checksum (X.25 CRC with init 0xFFFF), table-driven."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["CRC_TABLE", "crc_mcrf4xx"]


def _crc_table() -> NDArray[np.uint16]:
    # CRC-16/MCRF4XX (MAVLink's X.25): reflected polynomial 0x8408, init 0xFFFF, no final xor.
    table = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table[i] = crc
    return table


CRC_TABLE = _crc_table()
_CRC_TABLE_LIST = [int(x) for x in CRC_TABLE]


def crc_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` (MAVLink's checksum), table-driven, for one buffer."""
    table = _CRC_TABLE_LIST
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc
