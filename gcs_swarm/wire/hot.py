"""The hot messages of a fleet's traffic, decoded and framed without message objects.

Downlink (1,000 vehicles streaming LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE at 10-20 Hz
are 30,000-60,000 frames a second): :data:`TELEMETRY` for :func:`~.framing.scan`,
:func:`local_position` and :func:`global_position_at` for single frames, and
:data:`LPN_FRAME` / :func:`local_position_frame` to decode a run of LOCAL_POSITION_NED frames
with one ``np.frombuffer``. Uplink: :data:`SETPOINT`, the ground station's
SET_POSITION_TARGET_LOCAL_NED stream as the simulator reads it. Every function here checks the
whole frame and its CRC and returns None for anything else, which then goes to pymavlink.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .framing import MessageLayout, layout, layouts

__all__ = [
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "LPN_FRAME",
    "SETPOINT",
    "SET_POSITION_TARGET_LOCAL_NED",
    "TELEMETRY",
    "global_position_at",
    "local_position",
    "local_position_frame",
]

LOCAL_POSITION_NED = layout("LOCAL_POSITION_NED")
GLOBAL_POSITION_INT = layout("GLOBAL_POSITION_INT")
SET_POSITION_TARGET_LOCAL_NED = layout("SET_POSITION_TARGET_LOCAL_NED")
assert LOCAL_POSITION_NED.wire_names == ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz")
assert GLOBAL_POSITION_INT.wire_names == ("time_boot_ms", "lat", "lon", "alt", "relative_alt",
                                          "vx", "vy", "vz", "hdg")

#: The vehicles' telemetry that the ground station decodes without pymavlink, by message id.
TELEMETRY: dict[int, MessageLayout] = layouts(
    ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "SYSTEM_TIME"))
#: The ground station's setpoints, which the simulator decodes without pymavlink, by message id.
SETPOINT: dict[int, MessageLayout] = {SET_POSITION_TARGET_LOCAL_NED.msgid: SET_POSITION_TARGET_LOCAL_NED}


def local_position(data: bytes) -> tuple[int, int, int, tuple[Any, ...], int] | None:
    """The LOCAL_POSITION_NED frame at the start of ``data``, without building a message.

    Returns
    -------
    (sysid, compid, seq, (time_boot_ms, x, y, z, vx, vy, vz), end) or None
        Fields in wire units [ms, m, m/s; the vehicle's local NED]; ``data[end:]`` is the rest.
        None for anything but a whole, CRC-checked, unsigned MAVLink 2 LOCAL_POSITION_NED.
    """
    lay = LOCAL_POSITION_NED
    end = lay.frame_end(data, 0, whole_payload_only=True)
    if end < 0:
        return None
    return data[5], data[6], data[4], lay.fields(data, 0, end), end


#: A LOCAL_POSITION_NED frame with its whole payload, as NumPy reads a run of them
#: (:func:`local_position_frame`): header, ``time_boot_ms`` [ms], ``pos`` [m] and ``vel`` [m/s]
#: in the vehicle's local NED, CRC.
LPN_FRAME = np.dtype([("stx", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"), ("seq", "u1"),
                      ("sysid", "u1"), ("compid", "u1"), ("msgid", "u1", (3,)), ("time_boot_ms", "<u4"),
                      ("pos", "<f4", (3,)), ("vel", "<f4", (3,)), ("crc", "<u2")])
assert LPN_FRAME.itemsize == 12 + LOCAL_POSITION_NED.size


def local_position_frame(data: bytes, sysid: int, compid: int) -> tuple[bytes, int] | None:
    """The LOCAL_POSITION_NED frame of ``(sysid, compid)`` at the start of ``data``, checked as
    :func:`local_position` checks it, for decoding many at once with :data:`LPN_FRAME`.

    Returns
    -------
    (frame, end) or None
        ``frame``: ``LPN_FRAME.itemsize`` bytes (a payload that MAVLink 2 trimmed is padded
        back with its zeros); ``data[:end]`` is the frame as it came, ``data[end:]`` the rest.
    """
    end = LOCAL_POSITION_NED.frame_end(data, 0, whole_payload_only=True)
    if end < 0 or data[5] != sysid or data[6] != compid:
        return None
    full = LPN_FRAME.itemsize
    if end == full:
        return (data if end == len(data) else data[:end]), end
    return data[: end - 2] + bytes(full - end) + data[end - 2 : end], end


def global_position_at(data: bytes, off: int, sysid: int, compid: int) -> tuple[tuple[Any, ...], int] | None:
    """The GLOBAL_POSITION_INT frame of ``(sysid, compid)`` at ``data[off:]`` (checked as
    :func:`local_position` checks its frame), decoded without a message object.

    Returns
    -------
    (fields, end) or None
        ``fields``: (time_boot_ms, lat, lon, alt, relative_alt, vx, vy, vz, hdg) in wire units
        [ms, degE7, degE7, mm, mm, cm/s, cm/s, cm/s, cdeg]; ``data[end:]`` is the rest.
    """
    lay = GLOBAL_POSITION_INT
    end = lay.frame_end(data, off, whole_payload_only=True)
    if end < 0 or data[off + 5] != sysid or data[off + 6] != compid:
        return None
    return lay.fields(data, off, end), end
