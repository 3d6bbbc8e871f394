"""SET_POSITION_TARGET_LOCAL_NED framed for a whole fleet at once.

Two schemes (``type_mask``), both ``MAV_FRAME_LOCAL_NED`` and stamped with the vehicle's
``time_boot_ms``; the FORCE bit 0x200 is never set, since ArduCopter treats force +
acceleration as a GUIDED reset and stops:

* ``TYPE_MASK_VEL_ACCEL`` 0x0C07 (position, yaw and yaw rate ignored; velocity and acceleration
  used), the ground station's stream: the velocity of the controller's own reference
  (:mod:`gcs_swarm.control.feedforward`) with the commanded acceleration as feed-forward. The
  autopilot's velocity loop then holds the vehicle on that reference, which ArduCopter's
  acceleration-only mode does not (its jerk-limited shaper integrates a velocity the ground
  station cannot see, and keeps whatever offset the shaping left) and PX4's does not either
  (no loop closes: drag damps it and a hover-thrust error climbs). Measured: see
  ``docs/autopilot_models.md``.
* ``TYPE_MASK_ACCEL_ONLY`` 0x0C3F (acceleration only), the paper's own input, kept for
  tools and for comparison.

pymavlink's encoder builds an object, packs it and runs a pure-Python CRC per message, which a
1,000-vehicle fleet at 20 Hz notices. :class:`AccelSetpointBatch` instead fills a NumPy
structured array laid out exactly as the MAVLink 2 frame (10-byte header, 53-byte payload,
CRC) and computes the CRC of every row at once (:func:`~.crc.crc_rows`). The result is
byte-identical to pymavlink's (tested), for a fraction of the cost
(``benchmarks/link_setpoints.py``; the figures are in ``benchmarks/README.md``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .crc import crc_rows
from .encoder import FrameEncoder
from .framing import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from .hot import SET_POSITION_TARGET_LOCAL_NED

__all__ = [
    "FRAME_LEN",
    "MAV_FRAME_LOCAL_NED",
    "TYPE_MASK_ACCEL_ONLY",
    "TYPE_MASK_VEL_ACCEL",
    "AccelSetpointBatch",
    "encode_accel_setpoint",
]

#: Ignore x, y, z (0x7), vx, vy, vz (0x38), yaw (0x400), yaw_rate (0x800); use afx, afy, afz.
TYPE_MASK_ACCEL_ONLY = 0x0C3F
#: Ignore x, y, z (0x7), yaw (0x400), yaw_rate (0x800); use vx, vy, vz and afx, afy, afz.
TYPE_MASK_VEL_ACCEL = 0x0C07
MAV_FRAME_LOCAL_NED = 1

_SP = SET_POSITION_TARGET_LOCAL_NED
_PAYLOAD_LEN = 53  # <IfffffffffffHBBB, never trimmed: its last byte (frame = 1) is non-zero
assert _SP.size == _PAYLOAD_LEN

_FRAME_DTYPE = np.dtype([
    ("stx", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"), ("seq", "u1"),
    ("sysid", "u1"), ("compid", "u1"), ("msgid", "<u2"), ("msgid_hi", "u1"),
    ("time_boot_ms", "<u4"), ("pos", "<f4", (3,)), ("vel", "<f4", (3,)), ("acc", "<f4", (3,)),
    ("yaw", "<f4"), ("yaw_rate", "<f4"), ("type_mask", "<u2"), ("target_system", "u1"),
    ("target_component", "u1"), ("frame", "u1"), ("crc", "<u2"),
])
#: Bytes of one setpoint frame (65).
FRAME_LEN = _FRAME_DTYPE.itemsize
assert FRAME_LEN == 10 + _PAYLOAD_LEN + 2


def encode_accel_setpoint(encoder: FrameEncoder, target_system: int, target_component: int,
                          time_boot_ms: int, accel_ned_mps2: ArrayLike,
                          vel_ned_mps: ArrayLike | None = None) -> bytes:
    """One setpoint through pymavlink's own encoder (the reference :class:`AccelSetpointBatch`
    must match): acceleration only, or velocity + acceleration when ``vel_ned_mps`` is given.
    Takes the encoder's next sequence number."""
    a = np.asarray(accel_ned_mps2, dtype=np.float64).reshape(3)
    mask = TYPE_MASK_ACCEL_ONLY if vel_ned_mps is None else TYPE_MASK_VEL_ACCEL
    v = np.zeros(3) if vel_ned_mps is None else np.asarray(vel_ned_mps, dtype=np.float64).reshape(3)
    msg = encoder.mav.set_position_target_local_ned_encode(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, MAV_FRAME_LOCAL_NED,
        mask, 0, 0, 0, float(v[0]), float(v[1]), float(v[2]), float(a[0]), float(a[1]),
        float(a[2]), 0, 0)
    return encoder.encode(msg)


class AccelSetpointBatch:
    """Encoder of acceleration setpoints for a fixed list of ``N`` vehicles.

    Parameters
    ----------
    target_system, target_component : array_like of int, shape (N,)
        Each vehicle's MAVLink ids.
    gcs_system, gcs_component : int
        Our ids.

    Examples
    --------
    >>> batch = AccelSetpointBatch([1, 2], [1, 1])
    >>> frames = batch.encode([[0.5, 0, 0], [0, 0.5, 0]], time_boot_ms=[1000, 2000], seq=[0, 7])
    >>> len(frames), len(frames[0])
    (2, 65)
    """

    def __init__(self, target_system: ArrayLike, target_component: ArrayLike, *,
                 gcs_system: int = GCS_SYSTEM_ID, gcs_component: int = GCS_COMPONENT_ID) -> None:
        ts = np.asarray(target_system, dtype=np.int64).reshape(-1)
        tc = np.asarray(target_component, dtype=np.int64).reshape(-1)
        if ts.shape != tc.shape:
            raise ValueError(f"AccelSetpointBatch: {ts.size} target systems but {tc.size} components")
        for name, ids in (("target_system", ts), ("target_component", tc)):
            if ids.size and (ids.min() < 0 or ids.max() > 255):
                raise ValueError(f"AccelSetpointBatch: {name} must be within 0..255, got {ids.min()}..{ids.max()}")
        self.size = int(ts.size)
        frames = np.zeros(self.size, dtype=_FRAME_DTYPE)
        frames["stx"] = 0xFD
        frames["len"] = _PAYLOAD_LEN
        frames["sysid"] = gcs_system
        frames["compid"] = gcs_component
        frames["msgid"] = _SP.msgid & 0xFFFF
        frames["msgid_hi"] = _SP.msgid >> 16
        frames["type_mask"] = TYPE_MASK_ACCEL_ONLY
        frames["target_system"] = ts
        frames["target_component"] = tc
        frames["frame"] = MAV_FRAME_LOCAL_NED
        self._frames = frames
        self._bytes = frames.view(np.uint8).reshape(self.size, FRAME_LEN)

    def encode_buffer(self, accel_ned_mps2: ArrayLike, time_boot_ms: ArrayLike,
                      seq: ArrayLike, rows: ArrayLike | None = None,
                      vel_ned_mps: ArrayLike | None = None, signed: bool = False) -> bytes:
        """Encode all ``N`` setpoints into one buffer of ``N * 65`` bytes (row ``i`` at ``65 * i``).

        Parameters
        ----------
        accel_ned_mps2 : array_like, shape (N, 3)
            Acceleration per vehicle [m/s^2; the vehicle's local NED frame].
        time_boot_ms : array_like of int, shape (N,)
            Each vehicle's boot time [ms] to stamp (wraps at 2**32).
        seq : array_like of int, shape (N,)
            The MAVLink sequence number of each frame (taken modulo 256).
        rows : array_like of int, shape (M,), optional
            Encode only these vehicles (indices into the batch's ``N``): the other arguments
            then have ``M`` rows, and the buffer holds ``M`` frames in this order.
        vel_ned_mps : array_like, shape (N, 3) or (M, 3), optional
            Velocity per vehicle [m/s; local NED]: the frames then use ``TYPE_MASK_VEL_ACCEL``
            (velocity + acceleration); without it, ``TYPE_MASK_ACCEL_ONLY``.
        signed : bool
            Set MAVLink 2's signed flag (``incompat_flags`` 0x01, which the CRC covers): the
            frames then wait for their 13-byte signature blocks
            (:func:`gcs_swarm.wire.signing.sign_rows`).
        """
        if rows is None:
            n = self.size
            frames = self._frames
            raw = self._bytes
        else:
            idx = np.asarray(rows, dtype=np.intp).reshape(-1)
            if idx.size and (idx.min() < 0 or idx.max() >= self.size):
                raise ValueError(f"AccelSetpointBatch: rows must be within 0..{self.size - 1}")
            n = int(idx.size)
            frames = self._frames[idx]
            raw = frames.view(np.uint8).reshape(n, FRAME_LEN)
        a = np.asarray(accel_ned_mps2, dtype=np.float64)
        if a.shape != (n, 3):
            raise ValueError(f"AccelSetpointBatch: accel_ned_mps2 must have shape ({n}, 3), got {a.shape}")
        frames["acc"] = a
        if vel_ned_mps is None:
            frames["vel"] = 0.0
            frames["type_mask"] = TYPE_MASK_ACCEL_ONLY
        else:
            v = np.asarray(vel_ned_mps, dtype=np.float64)
            if v.shape != (n, 3):
                raise ValueError(f"AccelSetpointBatch: vel_ned_mps must have shape ({n}, 3), got {v.shape}")
            frames["vel"] = v
            frames["type_mask"] = TYPE_MASK_VEL_ACCEL
        frames["time_boot_ms"] = np.asarray(time_boot_ms, dtype=np.int64) & 0xFFFFFFFF
        frames["seq"] = np.asarray(seq, dtype=np.int64) & 0xFF
        frames["incompat"] = 1 if signed else 0
        frames["crc"] = crc_rows(raw[:, 1 : FRAME_LEN - 2], _SP.crc_extra)  # bytes 1..62 of each
        return raw.tobytes()

    def encode(self, accel_ned_mps2: ArrayLike, time_boot_ms: ArrayLike, seq: ArrayLike) -> list[bytes]:
        """Like :meth:`encode_buffer`, split into one ``bytes`` per vehicle."""
        buf = self.encode_buffer(accel_ned_mps2, time_boot_ms, seq)
        return [buf[i : i + FRAME_LEN] for i in range(0, len(buf), FRAME_LEN)]
