"""The fleet's physical state and the autopilots' position controllers, vectorised over all vehicles.

Every vehicle flies in its *own* local NED frame, whose origin is its home (its EKF origin), as
separate SITL instances do. :class:`FleetState` holds one :class:`~vehicle_sim.dynamics.PointMassModel`
for the whole fleet and the setpoint arrays the per-vehicle autopilots write; :meth:`FleetState.step`
turns them into one acceleration request for the fleet through the autopilot's own position
controller (:mod:`vehicle_sim.poscontrol`: ArduCopter's AC_PosControl or PX4's PositionControl)
and advances the dynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_swarm.compiled import warm_up

from .dynamics import Disturbance, PointMassModel, VehicleLimits
from .poscontrol import (
    ACC,
    AIRFRAMES,
    HOLD,
    POS,
    VEL,
    VELOCITY_BIAS,
    ArduCopterParams,
    ArduCopterPosControl,
    PosControl,
    PX4Params,
    PX4PosControl,
)

__all__ = ["FleetState", "Snapshot"]


GRAVITY_MPS2 = 9.80665


@dataclass(slots=True)
class Snapshot:
    """Reported (noisy) telemetry of every vehicle at one sim time, as Python lists (or, from
    :meth:`FleetState.prepare_snapshot`, dicts keyed by vehicle index: the same ``[i]`` access)."""

    time_s: float
    pos_ned_m: list[list[float]]
    vel_ned_mps: list[list[float]]
    lat_e7: list[int]
    lon_e7: list[int]
    alt_mm: list[int]
    rel_alt_mm: list[int]
    hdg_cdeg: list[int]
    rpy_rad: list[list[float]]
    quat: list[list[float]]
    on_ground: list[bool]


def _flushed(name: str, doc: str) -> Any:
    """A read-only property for the setpoint array ``name`` of :class:`FleetState` that first
    writes the queued acceleration setpoints (:meth:`FleetState.apply_queued`)."""
    def get(self: FleetState) -> Any:
        if self._queued_acc:
            self.apply_queued()
        return getattr(self, name)
    return property(get, doc=doc)


class FleetState:
    """Physics and setpoints of ``N`` vehicles, each in its own local NED frame.

    Parameters
    ----------
    homes : array_like, shape (N, 3)
        Home (EKF origin) of each vehicle: latitude [deg], longitude [deg], altitude [m AMSL].
    limits : VehicleLimits
        Airframe limits (shared by the fleet).
    disturbance : Disturbance, optional
        Wind and gusts.
    vel_bias_mps, vel_bias_tau_s : float, optional
        A slowly wandering error of the estimated velocity against the position's own
        derivative (Gauss-Markov, std [m/s] and correlation time [s], per vehicle and axis):
        PX4 SIH's EKF has one (fitted to its recordings: its position departs from the
        integral of its velocity by ~0.22 m in 1 s and ~1 m in 5 s). The autopilot's position
        controller flies the estimate (truth + bias), as PX4 flies its EKF's, and the estimate
        is what LOCAL_POSITION_NED reports; so a velocity setpoint moves the reported position
        at the setpoint minus the bias, which is what a ground station sees of real PX4 (whether
        its EKF's velocity or its position is the one that wanders, the position it reports
        moves at the setpoint plus a wandering error). Default: the flavour's
        (:data:`vehicle_sim.poscontrol.VELOCITY_BIAS`).
    pos_noise_m, vel_noise_mps : float
        Standard deviation of the noise on *reported* position / velocity (truth is clean).
    autopilot : "ardupilot" or "px4"
        Whose position controller flies the setpoints (:mod:`vehicle_sim.poscontrol`).
    controller_params : ArduCopterParams or PX4Params, optional
        Its parameters (the autopilot's defaults, as fitted to the recordings, otherwise).
    seed : int or None
        Seed of the sensor noise.
    """

    def __init__(self, homes: ArrayLike, limits: VehicleLimits | None = None, *,
                 disturbance: Disturbance | None = None, pos_noise_m: float = 0.0,
                 vel_noise_mps: float = 0.0, autopilot: str = "ardupilot",
                 controller_params: ArduCopterParams | PX4Params | None = None,
                 vel_bias_mps: float | None = None, vel_bias_tau_s: float | None = None,
                 seed: int | None = None) -> None:
        h = np.asarray(homes, dtype=np.float64).reshape(-1, 3)
        n = h.shape[0]
        self.n = n
        self.home_lla = h
        self.limits = limits or AIRFRAMES["px4" if autopilot == "px4" else "ardupilot"]
        self.model = PointMassModel.at_rest(np.zeros((n, 3)), self.limits, ground_down_m=0.0,
                                            disturbance=disturbance)
        warm_up()  # the airframe's compiled step loads now, not at the first physics step
        self.controller: PosControl
        if autopilot == "px4":
            if controller_params is not None and not isinstance(controller_params, PX4Params):
                raise TypeError(f"FleetState: px4 takes PX4Params, got {type(controller_params).__name__}")
            self.controller = PX4PosControl(n, controller_params)
        else:
            if controller_params is not None and not isinstance(controller_params, ArduCopterParams):
                raise TypeError(f"FleetState: ardupilot takes ArduCopterParams, got {type(controller_params).__name__}")
            self.controller = ArduCopterPosControl(n, controller_params)
        self.pos_noise_m = float(pos_noise_m)
        self.vel_noise_mps = float(vel_noise_mps)
        std, tau = VELOCITY_BIAS["px4" if autopilot == "px4" else "ardupilot"]
        self.vel_bias_mps = float(std if vel_bias_mps is None else vel_bias_mps)
        self.vel_bias_tau_s = float(tau if vel_bias_tau_s is None else vel_bias_tau_s)
        if not (self.vel_bias_mps >= 0 and (self.vel_bias_mps == 0 or self.vel_bias_tau_s > 0)):
            raise ValueError(f"FleetState: vel_bias needs std >= 0 and tau > 0, got "
                             f"{self.vel_bias_mps!r}, {self.vel_bias_tau_s!r}")
        self._vel_bias = np.zeros((n, 3))
        self._rng = np.random.default_rng(seed)
        self.armed = np.zeros(n, dtype=bool)
        self._pos_sp = np.zeros((n, 3))
        self._vel_sp = np.zeros((n, 3))
        self._acc_sp = np.zeros((n, 3))
        self._use_pos = np.ones((n, 3), dtype=bool)  # landed vehicles "hold" where they are
        self._use_vel = np.zeros((n, 3), dtype=bool)
        self._use_acc = np.zeros((n, 3), dtype=bool)
        # acceleration-only setpoints not yet written to the arrays (latest per vehicle)
        self._queued_acc: dict[int, tuple[float, float, float]] = {}
        # per-vehicle speed limits of the position controller (parameters and DO_CHANGE_SPEED
        # write them in place)
        c = self.controller
        self.vmax_xy = c.vmax_xy
        self.vmax_up = c.vmax_up
        self.vmax_down = c.vmax_down
        self.vmax_xy[:] = np.minimum(self.vmax_xy, self.limits.max_speed_mps)
        self._kind = np.zeros(n, dtype=np.int8)  # the sub-mode of each vehicle's setpoint
        self.yaw_rad = np.zeros(n)
        self.wake_s = np.zeros(n)  # sim time at which each autopilot wants its step()
        # WGS-84 meridian and prime-vertical radii at each home: the local flat-earth conversion
        # ArduPilot's Location class uses (exact to mm within a few km of home)
        a, e2 = 6378137.0, 6.69437999014e-3
        sl = np.sin(np.radians(h[:, 0]))
        w = 1.0 - e2 * sl * sl
        r_n = a / np.sqrt(w)
        self._m_per_rad_lat = r_n * (1.0 - e2) / w + h[:, 2]
        self._m_per_rad_lon = (r_n + h[:, 2]) * np.cos(np.radians(h[:, 0]))
        self._snap: Snapshot | None = None
        self._part: Snapshot | None = None  # the due vehicles' rows only (prepare_snapshot)
        self._noise: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None

    # ---- setpoints (called by the per-vehicle autopilot) ---------------------------------
    #
    # The setpoint arrays are read through properties that first write the queued
    # acceleration setpoints, so every reader and writer sees them in arrival order.

    pos_sp = _flushed("_pos_sp", "(N, 3) position setpoint [m; own local NED] (valid where :attr:`use_pos`).")
    vel_sp = _flushed("_vel_sp", "(N, 3) velocity setpoint [m/s; NED] (valid where :attr:`use_vel`).")
    acc_sp = _flushed("_acc_sp", "(N, 3) acceleration setpoint [m/s^2; NED] (valid where :attr:`use_acc`).")
    use_pos = _flushed("_use_pos", "(N, 3) which position components are set.")
    use_vel = _flushed("_use_vel", "(N, 3) which velocity components are set.")
    use_acc = _flushed("_use_acc", "(N, 3) which acceleration components are set.")

    def queue_accel(self, i: int, afx: float, afy: float, afz: float) -> None:
        """``set_targets(i, acc=(afx, afy, afz))``, written at the next read of the setpoints or
        physics step (at most once per vehicle: the latest wins, as it would have).

        The ground station's 20 Hz acceleration stream to 1,000 vehicles is 20,000 setpoints a
        second; writing each into six arrays costs more than all the rest of its handling."""
        self._queued_acc[i] = (afx, afy, afz)

    def apply_queued(self) -> None:
        """Write the queued acceleration setpoints into the arrays (one vectorised write)."""
        q = self._queued_acc
        if not q:
            return
        self._queued_acc = {}
        idx = np.fromiter(q.keys(), dtype=np.intp, count=len(q))
        acc = np.array(list(q.values()), dtype=np.float64)
        ok = np.isfinite(acc)
        self._use_pos[idx] = False
        self._pos_sp[idx] = 0.0
        self._use_vel[idx] = False
        self._vel_sp[idx] = 0.0
        self._use_acc[idx] = ok
        self._acc_sp[idx] = np.where(ok, acc, 0.0)
        kind = np.where(ok.any(axis=1), ACC, HOLD).astype(np.int8)
        changed = idx[self._kind[idx] != kind]
        if changed.size:
            self.controller.restart(changed)
        self._kind[idx] = kind

    def set_hold(self, i: int) -> None:
        """Brake vehicle ``i`` to its stopping point and hold it there (ArduPilot's init(true):
        the position controller starts over from the vehicle's state)."""
        pos = self.model.pos_ned_m[i]
        vel = self.model.vel_ned_mps[i]
        speed = float(np.linalg.norm(vel))
        stop = pos + vel * (self.controller.stopping_distance_m(speed, self.limits.max_accel_mps2) / speed if speed > 1e-9 else 0.0)
        if self.model.is_on_ground(i) and vel[2] >= 0:
            stop[2] = self.model.ground_down_m[i]
        self.set_targets(i, pos=stop, restart=True)

    def set_brake(self, i: int) -> None:
        """Vehicle ``i``'s velocity and acceleration targets to zero, on the controller's current
        path (ArduCopter after GUID_TIMEOUT: ``input_vel_accel`` of zero, no restart): it slows
        at the shaper's acceleration and jerk limits and holds where it stops."""
        self.set_targets(i, vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), restart=False)

    def set_targets(self, i: int, *, pos: ArrayLike | None = None, vel: ArrayLike | None = None,
                    acc: ArrayLike | None = None, restart: bool | None = None) -> None:
        """Set the setpoint of vehicle ``i``; a None group is unused; NaN components are unused.

        ``pos`` [m; own local NED], ``vel`` [m/s; NED], ``acc`` [m/s^2; NED]. A setpoint of
        another kind than the last (position / velocity / acceleration) restarts the position
        controller from the vehicle's state, as entering a GUIDED sub-mode does; ``restart``
        True or False overrides that.
        """
        if self._queued_acc:
            self.apply_queued()  # an earlier queued setpoint must not overwrite this one
        for arr, use, val in ((self._pos_sp, self._use_pos, pos), (self._vel_sp, self._use_vel, vel),
                              (self._acc_sp, self._use_acc, acc)):
            if val is None:
                use[i] = False
                arr[i] = 0.0
            else:
                v = np.asarray(val, dtype=np.float64)
                ok = np.isfinite(v)
                use[i] = ok
                arr[i] = np.where(ok, v, 0.0)
        kind = (POS if self._use_pos[i].any() else VEL if self._use_vel[i].any()
                else ACC if self._use_acc[i].any() else HOLD)
        if restart or (restart is None and kind != self._kind[i]):
            self.controller.restart(i)
        self._kind[i] = kind

    def set_targets_many(self, rows: ArrayLike, *, vel: ArrayLike | None = None,
                         acc: ArrayLike | None = None) -> None:
        """:meth:`set_targets` for the vehicles ``rows`` (bool (N,) or indices) at once, with
        ``vel`` / ``acc`` of shape (len(rows), 3) (None: unused): the in-memory flight's
        setpoints to a whole fleet in one vectorised write, as they would arrive one by one."""
        if self._queued_acc:
            self.apply_queued()
        idx = np.asarray(rows)
        idx = np.flatnonzero(idx) if idx.dtype == bool else idx.astype(np.intp)
        if idx.size == 0:
            return
        for arr, use, val in ((self._pos_sp, self._use_pos, None), (self._vel_sp, self._use_vel, vel),
                              (self._acc_sp, self._use_acc, acc)):
            if val is None:
                use[idx] = False
                arr[idx] = 0.0
            else:
                v = np.asarray(val, dtype=np.float64).reshape(idx.size, 3)
                ok = np.isfinite(v)
                use[idx] = ok
                arr[idx] = np.where(ok, v, 0.0)
        kind = np.where(self._use_vel[idx].any(axis=1), VEL,
                        np.where(self._use_acc[idx].any(axis=1), ACC, HOLD)).astype(np.int8)
        changed = idx[self._kind[idx] != kind]
        if changed.size:
            self.controller.restart(changed)
        self._kind[idx] = kind

    # ---- physics ----------------------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Advance the fleet by ``dt_s`` [s] under the current setpoints."""
        if self._queued_acc:
            self.apply_queued()
        m = self.model
        vel_est = m.vel_ned_mps
        if self.vel_bias_mps > 0:
            # the estimator's velocity error wanders (exact Ornstein-Uhlenbeck update over the
            # step), and the autopilot flies its estimate, as PX4 flies its EKF's velocity
            phi = np.exp(-dt_s / self.vel_bias_tau_s)
            self._vel_bias *= phi
            self._vel_bias += self._rng.normal(0.0, self.vel_bias_mps * np.sqrt(1.0 - phi * phi),
                                               self._vel_bias.shape)
            vel_est = vel_est + self._vel_bias
        cmd = self.controller.accel_request(
            m.pos_ned_m, vel_est, m.accel_ned_mps2, self._pos_sp, self._vel_sp,
            self._acc_sp, self._use_pos, self._use_vel, self._use_acc, dt_s)
        off = ~self.armed
        if off.any():
            # motors off: no thrust; a vehicle disarmed in the air drops
            cmd[off] = (0.0, 0.0, self.limits.max_accel_mps2)
            self.controller.restart(np.flatnonzero(off))
        m.step(cmd, dt_s)
        ground = m.on_ground & ((m.vel_ned_mps[:, 2] >= -1e-6) | off)
        if ground.any():
            # skids on the ground do not slide
            m.vel_ned_mps[ground] = 0.0
            m.accel_ned_mps2[ground, :2] = 0.0
        vh = np.hypot(m.vel_ned_mps[:, 0], m.vel_ned_mps[:, 1])
        moving = vh > 0.3
        if moving.any():
            self.yaw_rad[moving] = np.arctan2(m.vel_ned_mps[moving, 1], m.vel_ned_mps[moving, 0])
        self._snap = self._part = self._noise = None

    def ned_to_lla(self, pos_ned_m: ArrayLike, index: Any = None) -> tuple[np.ndarray, ...]:
        """Local NED [m] of vehicles ``index`` (default all) -> lat [deg], lon [deg], alt [m AMSL]."""
        sel = slice(None) if index is None else index
        p = np.asarray(pos_ned_m, dtype=np.float64).reshape(-1, 3)
        h = self.home_lla[sel].reshape(-1, 3)
        lat = h[:, 0] + np.degrees(p[:, 0] / self._m_per_rad_lat[sel])
        lon = h[:, 1] + np.degrees(p[:, 1] / self._m_per_rad_lon[sel])
        return lat, lon, h[:, 2] - p[:, 2]

    def lla_to_ned(self, i: int, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """lat [deg], lon [deg], alt [m AMSL] -> local NED [m] of vehicle ``i`` (inverse of ned_to_lla)."""
        h = self.home_lla[i]
        # a non-finite longitude (a command's NaN) stays NaN, quietly: NaN components are unused
        dlon = (lon_deg - h[1] + 180.0) % 360.0 - 180.0 if math.isfinite(lon_deg) else math.nan
        return np.array([np.radians(lat_deg - h[0]) * self._m_per_rad_lat[i],
                         np.radians(dlon) * self._m_per_rad_lon[i], h[2] - alt_m])

    # ---- telemetry ----------------------------------------------------------------------

    def snapshot(self, time_s: float) -> Snapshot:
        """Reported telemetry of every vehicle now (computed once per physics step)."""
        s = self._snap
        if s is not None and s.time_s == time_s:
            return s
        s = self._snap = self._compute(time_s, None)
        return s

    def prepare_snapshot(self, time_s: float, rows: list[int]) -> None:
        """Compute now the telemetry of ``rows`` only (the vehicles due this physics step);
        :meth:`snapshot_of` serves them. With 1,000 vehicles and 20 Hz streams a step has
        ~200 due: the fleet-wide snapshot would build five times the lists it needs."""
        p = self._part
        if p is not None and p.time_s == time_s:
            return
        # most of a small fleet is due at once: the full snapshot is as cheap and is cached
        self._part = self.snapshot(time_s) if 2 * len(rows) >= self.n else self._compute(time_s, rows)

    def snapshot_of(self, time_s: float, i: int) -> Snapshot:
        """A snapshot at ``time_s`` that holds vehicle ``i`` (the prepared rows, else all)."""
        p = self._part
        if p is not None and p.time_s == time_s and i in p.pos_ned_m:
            return p
        return self.snapshot(time_s)

    def reported(self, time_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """What every vehicle reports now: position [m; own local NED] and velocity [m/s; NED]
        with the sensor noise and the estimator's velocity error (truth: ``model``); the
        arrays behind :meth:`snapshot`, for the in-memory flight. Read-only."""
        return self._noisy(time_s)

    def _noisy(self, time_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        # Drawn once per sim time for the whole fleet, however many rows are built from it,
        # so the noise (and a seeded run) does not depend on who was due.
        c = self._noise
        if c is not None and c[0] == time_s:
            return c[1], c[2]
        m = self.model
        pos = m.pos_ned_m
        vel = m.vel_ned_mps
        if self.pos_noise_m > 0:
            pos = pos + self._rng.normal(0.0, self.pos_noise_m, pos.shape)
        if self.vel_noise_mps > 0:
            vel = vel + self._rng.normal(0.0, self.vel_noise_mps, vel.shape)
        if self.vel_bias_mps > 0:
            vel = vel + self._vel_bias  # the estimate the autopilot flies (see step)
        self._noise = (time_s, pos, vel)
        return pos, vel

    def _compute(self, time_s: float, rows: list[int] | None) -> Snapshot:
        m = self.model
        pos, vel = self._noisy(time_s)
        yaw = self.yaw_rad
        acc = m.accel_ned_mps2
        ground = m.on_ground
        if rows is not None:
            sel = np.asarray(rows, dtype=np.intp)
            pos, vel, yaw, acc, ground = pos[sel], vel[sel], yaw[sel], acc[sel], ground[sel]
        lat, lon, alt = self.ned_to_lla(pos, None if rows is None else sel)
        cy, sy = np.cos(yaw), np.sin(yaw)
        a_fwd = acc[:, 0] * cy + acc[:, 1] * sy
        a_right = -acc[:, 0] * sy + acc[:, 1] * cy
        # a multirotor tilts its thrust to accelerate: nose down to go forward
        pitch = -np.arctan2(a_fwd, GRAVITY_MPS2)
        roll = np.arctan2(a_right, GRAVITY_MPS2)
        cr, sr = np.cos(roll / 2), np.sin(roll / 2)
        cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
        cyh, syh = np.cos(yaw / 2), np.sin(yaw / 2)
        quat = np.stack([cr * cp * cyh + sr * sp * syh, sr * cp * cyh - cr * sp * syh,
                         cr * sp * cyh + sr * cp * syh, cr * cp * syh - sr * sp * cyh], axis=1)
        hdg = np.round(np.degrees(yaw) % 360.0 * 100).astype(np.int64) % 36000
        cols: list[Any] = [
            pos.tolist(), vel.tolist(),
            np.round(lat * 1e7).astype(np.int64).tolist(),
            np.round(lon * 1e7).astype(np.int64).tolist(),
            np.round(alt * 1000).astype(np.int64).tolist(),
            np.round(-pos[:, 2] * 1000).astype(np.int64).tolist(),
            hdg.tolist(), np.stack([roll, pitch, yaw], axis=1).tolist(), quat.tolist(), ground.tolist(),
        ]
        if rows is not None:  # keyed by vehicle index, like the full lists
            cols = [dict(zip(rows, c, strict=True)) for c in cols]
        return Snapshot(time_s, *cols)
