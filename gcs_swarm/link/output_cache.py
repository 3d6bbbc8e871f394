"""What the ground station already knows of its fleet, for the observers on its outputs.

An observer's read requests (:mod:`.output_session`) are answered from here rather than sent
on to the fleet, so that a QGroundControl or MAVProxy joining never adds traffic to the
vehicles' links, nor changes what they stream:

* :class:`FrameCache`: the latest frame of every message type of every vehicle, as it was
  received (its signature, if any, intact), for MAV_CMD_REQUEST_MESSAGE and its kin
  (AUTOPILOT_VERSION, HOME_POSITION, GPS_GLOBAL_ORIGIN, ...);
* :class:`CachedVehicle`: the parameters the ground station has read or written, from each
  vehicle's :class:`~.params.ParamProtocol` (``values``: the latest PARAM_VALUE of each).

:func:`split_frames` cuts a datagram into its frames by their headers (no CRC check: frames
are forwarded as they came, the observer checks them).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from .params import ParamValue

__all__ = ["CachedVehicle", "FrameCache", "RawFrame", "split_frames"]

_STX_V2, _STX_V1 = 0xFD, 0xFE

#: (frame bytes, source system, source component, message id); message id -1: bytes that are
#: not a whole MAVLink frame (forwarded as they came, never cached)
RawFrame = tuple[bytes, int, int, int]


def split_frames(data: bytes) -> list[RawFrame]:
    """The MAVLink 1 and 2 frames in ``data``, in order, by their headers (see :data:`RawFrame`)."""
    out: list[RawFrame] = []
    n = len(data)
    off = 0
    while off < n:
        stx = data[off]
        if stx == _STX_V2 and off + 10 <= n:
            end = off + 12 + data[off + 1] + (13 if data[off + 2] & 1 else 0)
            if end > n:
                break
            out.append((data[off:end], data[off + 5], data[off + 6],
                        data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16)))
        elif stx == _STX_V1 and off + 6 <= n:
            end = off + 8 + data[off + 1]
            if end > n:
                break
            out.append((data[off:end], data[off + 3], data[off + 4], data[off + 5]))
        else:
            break
        off = end
    if off < n:
        out.append((data[off:], 0, 0, -1))
    return out


class FrameCache:
    """The latest frame of each (system, component, message id) seen from the fleet."""

    def __init__(self) -> None:
        self._latest: dict[tuple[int, int, int], bytes] = {}

    def take(self, frames: Iterable[RawFrame]) -> None:
        """Remember ``frames`` (each replaces the one before of its sender and type)."""
        latest = self._latest
        for frame, sysid, compid, msgid in frames:
            if msgid >= 0:
                latest[(sysid, compid, msgid)] = frame

    def latest(self, sysid: int, msgid: int) -> bytes | None:
        """The latest frame of message ``msgid`` from system ``sysid`` (its autopilot, component
        1, first; else any of its components), or None."""
        got = self._latest.get((sysid, 1, msgid))
        if got is not None:
            return got
        for (s, _, m), frame in self._latest.items():
            if s == sysid and m == msgid:
                return frame
        return None


@dataclass(frozen=True, slots=True)
class CachedVehicle:
    """One fleet vehicle as an output sees it: its ids and the parameters known of it.

    Attributes
    ----------
    sysid, compid : int
    params : mapping of str to ParamValue
        The latest PARAM_VALUE of each parameter the ground station read or wrote.
    bytewise : bool
        PX4's integer encoding of ``param_value`` (:attr:`~.params.ParamProtocol.bytewise`).
    """

    sysid: int
    compid: int
    params: Mapping[str, ParamValue]
    bytewise: bool = False

    def param_list(self) -> list[ParamValue]:
        """The known parameters in the vehicle's order (its ``param_index``)."""
        return sorted(self.params.values(), key=lambda p: (p.index, p.name))
