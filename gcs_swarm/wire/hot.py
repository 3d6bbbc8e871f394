"""The hot messages of a fleet's traffic, decoded and framed without message objects.

Downlink (1,000 vehicles streaming LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE at 10-20 Hz
are 30,000-60,000 frames a second): :data:`TELEMETRY`, the messages the ground station takes
without pymavlink (:meth:`gcs_swarm.link.codec.PeerCodec.frames`, decoded by their layouts), and
:data:`LPN_FRAME` / :func:`lpn_record` to decode many checked LOCAL_POSITION_NED frames with one
``np.frombuffer``. Uplink: :data:`SETPOINT`, the ground station's SET_POSITION_TARGET_LOCAL_NED
stream as the simulator reads it.
"""

from __future__ import annotations

import numpy as np

from .framing import MessageLayout, layout, layouts

__all__ = [
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "LPN_FRAME",
    "SETPOINT",
    "SET_POSITION_TARGET_LOCAL_NED",
    "TELEMETRY",
    "lpn_record",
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


#: A LOCAL_POSITION_NED frame with its whole payload, as NumPy reads a run of them
#: (:func:`lpn_record`): header, ``time_boot_ms`` [ms], ``pos`` [m] and ``vel`` [m/s]
#: in the vehicle's local NED, CRC.
LPN_FRAME = np.dtype([("stx", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"), ("seq", "u1"),
                      ("sysid", "u1"), ("compid", "u1"), ("msgid", "u1", (3,)), ("time_boot_ms", "<u4"),
                      ("pos", "<f4", (3,)), ("vel", "<f4", (3,)), ("crc", "<u2")])
assert LPN_FRAME.itemsize == 12 + LOCAL_POSITION_NED.size


def lpn_record(frame: bytes) -> bytes:
    """A whole, checked LOCAL_POSITION_NED frame (its payload at most :data:`LPN_FRAME`'s) as an
    :data:`LPN_FRAME` record: a payload that MAVLink 2 trimmed is padded back with its zeros."""
    full = LPN_FRAME.itemsize
    n = len(frame)
    if n == full:
        return frame
    if n > full:
        raise ValueError(f"lpn_record: a LOCAL_POSITION_NED frame of {n} bytes has extensions; at most {full}")
    return frame[:-2] + bytes(full - n) + frame[-2:]
