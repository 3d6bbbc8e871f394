"""The speed governor: commands that would carry a vehicle past ``max_speed_mps`` are cut (pure).

The formation law regulates positions; it knows nothing of speed. A vehicle far from its slot
(a late start, a rejoin, a position that jumped) gets a large position error, and the law
accelerates it towards the slot for as long as the error lasts: with 3 m/s^2 for 5 s it passes
15 m/s whatever the airframe's limit. The autopilot may clip the velocity it is *asked* for, but
an acceleration-only setpoint asks for none, so the ground station must hold the limit itself.

:func:`govern_speed` acts on the component of the command along the vehicle's velocity only
(turning is never limited):

* below ``max_speed - band`` nothing changes (the common case costs one dot product per row);
* in the band the speed-increasing part is faded out linearly, reaching zero at ``max_speed``;
* above ``max_speed`` the along-track command is at most ``-(speed - max_speed) / tau``,
  i.e. the vehicle is brought back to the limit with time constant ``tau``.

The band is twice the speed a command can still add before it is felt: the vehicle's
acceleration lag, one control period and the loop's telemetry latency, at the acceleration limit
(:func:`speed_band_mps`). The fade is a first-order approach to the limit with time constant
``band / max_accel``; a delay of half that time constant overshoots by ~0.5 % (one of the whole
time constant, the band without the factor 2, by ~5 %: ``tests/test_control_speed.py`` flies
both). Speeds are norms of the NED velocity, vertical included.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .timescale import LOOP_LATENCY_S

__all__ = ["govern_speed", "speed_band_mps"]

FloatArray = NDArray[np.float64]


def speed_band_mps(max_accel_mps2: float, accel_lag_s: float, dt_s: float,
                   latency_s: float = LOOP_LATENCY_S) -> float:
    """The band below ``max_speed_mps`` in which :func:`govern_speed` fades speed-ups out [m/s]:
    twice what ``max_accel_mps2`` adds over the lag, one period ``dt_s`` and the latency."""
    return 2.0 * float(max_accel_mps2) * (float(accel_lag_s) + float(dt_s) + float(latency_s))


def govern_speed(vel_ned_mps: ArrayLike, accel_ned_mps2: ArrayLike, max_speed_mps: float, *,
                 band_mps: float, tau_s: float = 0.5, max_accel_mps2: float | None = None) -> FloatArray:
    """``accel_ned_mps2`` (N, 3) [m/s^2] with its speed-increasing part cut near and above
    ``max_speed_mps`` for vehicles moving at ``vel_ned_mps`` (N, 3) [m/s] (see the module).

    Give it commands already within the acceleration limit: the fade scales what the vehicle
    will actually do (a command far above the limit, faded, would still saturate). Rows with a
    non-finite velocity or command are returned as they are. With ``max_accel_mps2`` a braking
    row is cut back to that norm, its braking part served first.
    """
    if not (max_speed_mps > 0 and band_mps >= 0 and tau_s > 0):
        raise ValueError(f"govern_speed: max_speed_mps > 0, band_mps >= 0 and tau_s > 0 required, "
                         f"got {max_speed_mps!r}, {band_mps!r}, {tau_s!r}")
    vel = np.asarray(vel_ned_mps, dtype=np.float64)
    acc = np.array(accel_ned_mps2, dtype=np.float64)
    if vel.shape != acc.shape or vel.ndim != 2 or vel.shape[1] != 3:
        raise ValueError(f"govern_speed: vel_ned_mps and accel_ned_mps2 must both have shape (N, 3), "
                         f"got {vel.shape} and {acc.shape}")
    v2 = np.einsum("ij,ij->i", vel, vel)
    start = max(float(max_speed_mps) - float(band_mps), 0.0)
    near = np.flatnonzero(v2 > start * start)  # NaN compares False: left as is
    if near.size == 0:
        return acc
    v = vel[near]
    a = acc[near]
    ok: NDArray[np.bool_] = np.asarray(np.isfinite(a).all(axis=1))
    speed = np.sqrt(v2[near])
    unit = v / speed[:, None]
    along = np.einsum("ij,ij->i", a, unit)
    if band_mps > 0:
        room = np.clip((max_speed_mps - speed) / band_mps, 0.0, 1.0)
    else:
        room = (speed < max_speed_mps).astype(np.float64)
    new_along = np.where(along > 0.0, along * room, along)
    over: NDArray[np.bool_] = np.asarray(speed > max_speed_mps)
    new_along = np.where(over, np.minimum(new_along, -(speed - max_speed_mps) / tau_s), new_along)
    a_new = a + (new_along - along)[:, None] * unit
    if max_accel_mps2 is not None and over.any():
        # braking first: the along-track part within the limit, then what room is left across
        brake = np.maximum(new_along, -float(max_accel_mps2))
        across = a - along[:, None] * unit
        room2 = np.maximum(float(max_accel_mps2) ** 2 - brake * brake, 0.0)
        c = np.sqrt(np.einsum("ij,ij->i", across, across))
        across *= np.minimum(1.0, np.sqrt(room2) / np.maximum(c, 1e-300))[:, None]
        a_new = np.where(over[:, None], brake[:, None] * unit + across, a_new)
    acc[near] = np.where(ok[:, None], a_new, a)
    return acc
