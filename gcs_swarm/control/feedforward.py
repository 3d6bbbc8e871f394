"""The velocity reference sent beside the acceleration command (velocity + acceleration setpoints).

The paper's controller commands accelerations (Eq. 7, 21) for a double integrator. A real
autopilot is not one: ArduCopter's GUIDED mode runs every acceleration setpoint through a
jerk-limited shaper and integrates a velocity target the ground station never sees (a "+a, -a"
pair the shaper smoothed leaves a velocity offset it then holds), and PX4 closes no loop at all
on an acceleration-only setpoint (its airframe's drag damps the motion; a hover-thrust error
climbs). Both fly a velocity setpoint with their own velocity loop, so the ground station sends
(``TYPE_MASK_VEL_ACCEL``) the velocity its double integrator would have, with the acceleration
as feed-forward: the autopilot's loop then absorbs its shaper, drag and thrust errors and the
vehicle behaves as the lagged double integrator the controller was designed for. The choice was
made by measurement (``docs/autopilot_models.md``, ``benchmarks/README.md``).

:class:`VelocityReference` keeps that velocity per vehicle:

* it integrates the acceleration *last sent* over the time since it was sent, as the autopilot
  itself extrapolates its velocity target between setpoints (ArduCopter's ``update_vel_accel``);
* it starts (and restarts, after a gap of more than ``max_gap_s`` without a setpoint: a vehicle
  lost and back, a pause of the stream) from the vehicle's measured velocity;
* anti-windup: it never leads the measured velocity by more than ``max_lead_mps``, so a vehicle
  that cannot follow (saturated, blocked, a wind it cannot beat) does not build up a velocity
  it would fly once released; ``lead_mps`` is how far each is ahead, for the health report;
* it never exceeds ``max_speed_mps``;
* ``drag_per_s`` adds ``drag * v_ref`` to the acceleration sent: the airframe drag an autopilot
  leaves to its velocity integrator. PX4's (MPC_XY_VEL_I_ACC 0.4) takes ~15 s to carry SIH's
  drag (0.78 1/s), and then ~6 s to let go of it: braking from 3 m/s at 3 m/s^2 took 5.5 m
  instead of 1.5 m without the feed-forward, 1.7 m with it (``docs/autopilot_models.md``).
  ArduCopter needs none (0): its velocity loop has a faster integrator and its own shaper.

Pure numpy, no I/O, no clock of its own (the caller passes the time).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..compiled import velocity_reference_update
from ..dynamics import saturate_norm

__all__ = ["LEAD_TIME_S", "VelocityReference", "lead_limit_mps"]

FloatArray = NDArray[np.float64]


#: The anti-windup bound in time: a reference leads the measured velocity by at most this many
#: seconds of full acceleration (more than the autopilots' own velocity lag, ~0.3-0.4 s, so a
#: vehicle that follows is never held back).
LEAD_TIME_S = 0.6


def lead_limit_mps(max_accel_mps2: float) -> float:
    """The anti-windup bound [m/s] for a mission whose acceleration limit is ``max_accel_mps2``:
    ``LEAD_TIME_S`` of full acceleration, and at least 0.5 m/s."""
    return max(0.5, LEAD_TIME_S * float(max_accel_mps2))


class VelocityReference:
    """Velocity references of ``n`` vehicles [m/s; NED].

    Parameters
    ----------
    n : int
        Number of vehicles.
    max_speed_mps : float
        Largest reference speed [m/s] (the mission's speed limit).
    max_lead_mps : float
        Largest lead of the reference over the measured velocity [m/s] (anti-windup).
    max_gap_s : float
        A vehicle whose last setpoint is older than this restarts from its measured velocity [s].
    drag_per_s : float or array_like, shape (N,)
        Linear drag feed-forward per vehicle [1/s] (0: none).
    """

    def __init__(self, n: int, *, max_speed_mps: float, max_lead_mps: float,
                 max_gap_s: float = 0.5, drag_per_s: ArrayLike = 0.0) -> None:
        for name, v in (("max_speed_mps", max_speed_mps), ("max_lead_mps", max_lead_mps),
                        ("max_gap_s", max_gap_s)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"VelocityReference: {name} must be a positive number, got {v!r}")
        self.n = int(n)
        drag = np.broadcast_to(np.asarray(drag_per_s, dtype=np.float64), (self.n,)).copy()
        if not (np.isfinite(drag).all() and (drag >= 0).all()):
            raise ValueError(f"VelocityReference: drag_per_s must be >= 0, got {drag_per_s!r}")
        self.drag_per_s = drag
        self.max_speed_mps = float(max_speed_mps)
        self.max_lead_mps = float(max_lead_mps)
        self.max_gap_s = float(max_gap_s)
        self.vel_ned_mps = np.zeros((n, 3))
        self._acc = np.zeros((n, 3))
        self._t = np.full(n, -np.inf)
        #: (N,) how far each reference led the measured velocity at its last update [m/s]
        self.lead_mps = np.zeros(n)

    def update(self, t_s: float, accel_ned_mps2: ArrayLike, vel_meas_ned_mps: ArrayLike,
               rows: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """What to send at ``t_s`` [s] to the vehicles where ``rows`` (bool, (N,)) is True, for
        the commanded ``accel_ned_mps2`` (N, 3) and the measured ``vel_meas_ned_mps`` (N, 3):
        ``(vel_ref, accel_ff)``, both (N, 3) (rows not sent: their last reference, the command).

        One compiled loop (:func:`~gcs_swarm.compiled.velocity_reference_update`,
        ~3 us at 43 vehicles where numpy took ~70 us); :meth:`update_vectorised` is its twin
        (tests/test_realistic_flight.py checks they agree)."""
        sel, acc_all = self._inputs(rows, accel_ned_mps2)
        if not sel.any():
            return self.vel_ned_mps, acc_all
        ff = velocity_reference_update(
            float(t_s), np.ascontiguousarray(acc_all), np.ascontiguousarray(vel_meas_ned_mps, dtype=np.float64),
            np.ascontiguousarray(sel), self.vel_ned_mps, self._acc, self._t, self.lead_mps, self.drag_per_s,
            self.max_speed_mps, self.max_lead_mps, self.max_gap_s)
        return self.vel_ned_mps, ff

    def _inputs(self, rows: ArrayLike, accel_ned_mps2: ArrayLike) -> tuple[NDArray[np.bool_], FloatArray]:
        sel = np.asarray(rows, dtype=bool)
        if sel.shape != (self.n,):
            raise ValueError(f"VelocityReference.update: rows must have shape ({self.n},), got {sel.shape}")
        return sel, np.asarray(accel_ned_mps2, dtype=np.float64)

    def update_vectorised(self, t_s: float, accel_ned_mps2: ArrayLike, vel_meas_ned_mps: ArrayLike,
                          rows: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """:meth:`update` in numpy (the general twin)."""
        sel, acc_all = self._inputs(rows, accel_ned_mps2)
        if not sel.any():
            return self.vel_ned_mps, acc_all
        every = bool(sel.all())
        rows_ = slice(None) if every else sel  # every row (the common case): no fancy indexing
        a = acc_all[rows_]
        v_meas = np.asarray(vel_meas_ned_mps, dtype=np.float64)[rows_]
        finite = np.isfinite(v_meas).all(axis=1)
        v_m = v_meas if finite.all() else np.nan_to_num(v_meas)
        dt = t_s - self._t[rows_]
        cont = (dt >= 0) & (dt <= self.max_gap_s) & finite
        v = np.where(cont[:, None], self.vel_ned_mps[rows_] + self._acc[rows_] * np.where(cont, dt, 0.0)[:, None],
                     v_m)
        lead = v - v_m
        self.lead_mps[rows_] = np.sqrt(np.einsum("ij,ij->i", lead, lead))
        v = v_m + saturate_norm(lead, self.max_lead_mps)
        v = saturate_norm(v, self.max_speed_mps)
        self.vel_ned_mps[rows_] = v
        self._acc[rows_] = a
        self._t[rows_] = t_s
        ff = acc_all.copy()
        drag = self.drag_per_s[rows_]
        ff[rows_] = a + drag[:, None] * v if drag.any() else a
        return self.vel_ned_mps, ff
