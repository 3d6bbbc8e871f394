"""Telemetry logs (.tlog): every frame, both directions (the other ground stations: :mod:`.outputs`).

A .tlog is what Mission Planner and MAVProxy write: every MAVLink frame prefixed by its
arrival time as an 8-byte big-endian count of microseconds since the UNIX epoch. pymavlink
reads it back with ``mavutil.mavlink_connection(path)`` (and ``mavlogdump.py``).

SETUP_SIGNING frames carry a signing key in clear: a tlog never holds one (they are left out
and counted in :attr:`TlogWriter.redacted`). Signed frames the ground station verified are
logged as their unsigned twins (:mod:`gcs_swarm.wire.signing`), which pymavlink reads without
the key.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ..errors import LinkError

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")
_SETUP_SIGNING = 256  # MAVLINK_MSG_ID_SETUP_SIGNING: its payload is a key


def _is_setup_signing(frame: bytes) -> bool:
    return len(frame) > 9 and frame[0] == 0xFD and frame[7] == 0 and frame[8] == 1 and frame[9] == 0


class TlogWriter:
    """Append MAVLink frames to a .tlog file.

    Parameters
    ----------
    path : str or Path
        The file (created, or truncated).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        except OSError as exc:
            raise LinkError(f"tlog {self.path}: cannot open for writing: {exc}") from exc
        self.frames = 0
        self.redacted = 0  # SETUP_SIGNING frames left out

    def write(self, frame: bytes, unix_time_s: float) -> None:
        """Log one complete frame that was received or sent at ``unix_time_s`` [s since epoch]
        (a SETUP_SIGNING frame is left out: its payload is a key)."""
        if _is_setup_signing(frame):
            self.redacted += 1
            return
        self._file.write(_STAMP.pack(int(unix_time_s * 1e6)) + bytes(frame))
        self.frames += 1

    def write_many(self, frames: Sequence[bytes], unix_times_s: ArrayLike) -> None:
        """Log many frames at once, as :meth:`write` one after another (same bytes); frames of
        one length (a fleet's batch of one message type) go in one NumPy record array."""
        if not frames:
            return
        size = len(frames[0])
        if any(len(f) != size for f in frames) \
                or _any_setup_signing(b"".join(frames), size):
            for f, t in zip(frames, np.asarray(unix_times_s, dtype=np.float64).tolist(), strict=True):
                self.write(f, t)
            return
        rec = np.empty(len(frames), dtype=[("t", ">u8"), ("frame", f"V{size}")])
        rec["t"] = (np.asarray(unix_times_s, dtype=np.float64) * 1e6).astype(np.uint64)  # truncated, as int()
        rec["frame"] = np.frombuffer(b"".join(frames), dtype=f"V{size}")
        self._file.write(rec.tobytes())
        self.frames += len(frames)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _any_setup_signing(joined: bytes, size: int) -> bool:
    a = np.frombuffer(joined, dtype=np.uint8).reshape(-1, size)
    if size < 10:
        return False
    return bool(((a[:, 0] == 0xFD) & (a[:, 7] == 0) & (a[:, 8] == 1) & (a[:, 9] == 0)).any())
