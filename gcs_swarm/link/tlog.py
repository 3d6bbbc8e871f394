"""Telemetry logs (.tlog) and a mirror of the traffic to another ground station.

A .tlog is what Mission Planner and MAVProxy write: every MAVLink frame prefixed by its
arrival time as an 8-byte big-endian count of microseconds since the UNIX epoch. pymavlink
reads it back with ``mavutil.mavlink_connection(path)`` (and ``mavlogdump.py``).
"""

from __future__ import annotations

import os
import socket
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ..errors import LinkError
from .endpoints import parse_endpoint

__all__ = ["TlogWriter", "TrafficMirror"]

_STAMP = struct.Struct(">Q")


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

    def write(self, frame: bytes, unix_time_s: float) -> None:
        """Log one complete frame that was received or sent at ``unix_time_s`` [s since epoch]."""
        self._file.write(_STAMP.pack(int(unix_time_s * 1e6)) + bytes(frame))
        self.frames += 1

    def write_many(self, frames: Sequence[bytes], unix_times_s: ArrayLike) -> None:
        """Log many frames at once, as :meth:`write` one after another (same bytes); frames of
        one length (a fleet's batch of one message type) go in one NumPy record array."""
        if not frames:
            return
        size = len(frames[0])
        if any(len(f) != size for f in frames):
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


class TrafficMirror:
    """Copy every vehicle frame to another GCS over UDP (``--forward HOST:PORT``).

    One-way: the other station sees the fleet but what it sends back is ignored, so only
    this ground station commands the vehicles.
    """

    def __init__(self, target: str) -> None:
        (ep,) = parse_endpoint(target if "://" in target else f"udp://{target}")
        if ep.scheme != "udp":
            raise LinkError(f"forward target {target!r}: must be HOST:PORT (UDP)")
        self.target = (ep.host, ep.port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.frames = 0
        self.dropped = 0

    def send(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self.target)
            self.frames += 1
        except OSError:  # nobody listening yet, buffer full: a mirror must never stop the fleet
            self.dropped += 1

    def close(self) -> None:
        self._sock.close()
