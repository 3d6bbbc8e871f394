"""The autopilots' position controllers: how ArduCopter and PX4 turn a setpoint into a thrust.

A ground station that streams SET_POSITION_TARGET_LOCAL_NED does not command the airframe: it
commands the autopilot's position controller, and that controller has a mind of its own. Both
models here are vectorised over the fleet (``(N, 3)`` arrays, local NED, SI units), sans-IO and
clock-free (the caller passes ``dt_s``), and return the acceleration the controller asks of the
airframe; :class:`~vehicle_sim.dynamics.PointMassModel` then flies it (attitude lag, tilt and
speed limits, drag).

:class:`ArduCopterPosControl` is ``AC_PosControl`` as ArduCopter's GUIDED mode drives it
(``libraries/AC_AttitudeControl/AC_PosControl.cpp``, ``libraries/AP_Math/control.cpp``,
``ArduCopter/mode_guided.cpp``):

* Every input goes through a *kinematic shaper* that owns a desired state (position, velocity,
  acceleration) and moves it with a jerk-limited path (``PSC_JERK_XY`` / ``PSC_JERK_Z``):

  - acceleration only (type_mask 0x0C3F): ``shape_accel`` slews the desired acceleration
    towards the command at most ``jerk * dt`` a step, and the desired velocity and position
    *integrate the slewed acceleration*. The desired velocity is never pulled back towards the
    integral of the command: a "+a then -a" pair whose steps the shaper smoothed ends with a
    velocity offset, which the vehicle then keeps while the command is 0 (``+4/-4 m/s^2`` for
    1.5 s each leaves about 3.6 m/s: the jerk limit alone explains the recording);
  - velocity + acceleration (0x0C07): ``shape_vel_accel`` steers the desired velocity to the
    commanded one through a square-root controller limited to ``WPNAV_ACCEL`` and adds the
    commanded acceleration as feed-forward; between setpoints the commanded velocity is
    extrapolated with the commanded acceleration (``update_vel_accel``);
  - position (+ velocity + acceleration): ``shape_pos_vel_accel``, a square-root position
    controller limited to half of ``WPNAV_ACCEL`` in front of the velocity shaper.
  - When integrating the desired state would make a saturated controller's error grow, the
    integration stops (``update_pos_vel_accel``'s limit vector, from the lean-angle limit).

* The *tracking* loops then follow the desired state: a square-root P controller on position
  (``PSC_POSXY_P``, ``PSC_POSZ_P``), a PID on velocity (``PSC_VELXY_P/I/D``; vertical
  ``PSC_VELZ_P``) plus the desired acceleration as feed-forward, and the horizontal result is
  limited to the lean angle (``ANGLE_MAX``).

* Entering a sub-mode (a setpoint of another kind, or a brake) starts the shaper from the
  vehicle's own state (``init_NE_controller``), so nothing of the old target survives.

:class:`PX4PosControl` is PX4's ``PositionControl`` (``src/modules/mc_pos_control/``): a P
controller on position, a PID on velocity, each stage used only where its setpoint is finite
(NaN means "not set", ``addIfNotNan``). With an acceleration-only setpoint no loop closes:
PX4 tilts the thrust vector for the asked acceleration and scales the collective thrust by its
*hover-thrust estimate*; the airframe's drag then damps the horizontal motion, and a hover
estimate above the truth makes ``az = 0`` climb. That is what the recording of PX4 SIH shows
(``px4_accel_response.csv``: +1 m/s^2 for 3 s gives 1.1 m/s, and it climbs at ~1.7 m/s at
``az = 0``); the drag lives in the airframe (:class:`~vehicle_sim.dynamics.VehicleLimits`),
the hover-thrust error here.

The parameter values are the autopilots' defaults, except where the fit to the recordings
(``tests/data/autopilots/``, ``vehicle_sim.replay``) says otherwise; the fit and its residuals
are in ``docs/autopilot_models.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .dynamics import VehicleLimits

__all__ = ["AIRFRAMES", "VELOCITY_BIAS", "ArduCopterParams", "ArduCopterPosControl", "PX4Params", "PX4PosControl",
           "PosControl"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
GRAVITY_MPS2 = 9.80665

# sub-modes, per vehicle (what kind of setpoint the shaper follows)
HOLD, POS, VEL, ACC = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class ArduCopterParams:
    """ArduCopter's position-controller parameters, named as ArduPilot names them, in SI units
    (ArduPilot's cm and cm/s parameters are given here in m and m/s).

    Defaults: ArduCopter 4.6 (``AC_PosControl.cpp``, ``AC_WPNav.cpp``, ``copter.parm``). The
    speed limits (WPNAV_SPEED, WPNAV_SPEED_UP, WPNAV_SPEED_DN) are vehicle parameters a ground
    station may set, so they live per vehicle in :attr:`PosControl.vmax_xy` and its siblings.
    """

    PSC_POSXY_P: float = 1.0        # position error -> velocity [1/s]
    PSC_VELXY_P: float = 2.0        # velocity error -> acceleration [1/s]
    PSC_VELXY_I: float = 1.0        # [1/s^2]
    PSC_VELXY_D: float = 0.25       # [-]
    PSC_VELXY_IMAX: float = 10.0    # integrator limit [m/s^2] (1000 cm/s^2)
    PSC_VELXY_FLTE: float = 5.0     # error filter [Hz]
    PSC_VELXY_FLTD: float = 5.0     # derivative filter [Hz]
    PSC_POSZ_P: float = 1.0         # [1/s]
    PSC_VELZ_P: float = 5.0         # [1/s]
    PSC_JERK_XY: float = 5.0        # shaping jerk limit [m/s^3]
    PSC_JERK_Z: float = 5.0         # [m/s^3]
    WPNAV_ACCEL: float = 2.5        # horizontal shaping / correction acceleration [m/s^2]
    WPNAV_ACCEL_Z: float = 1.0      # vertical shaping / correction acceleration [m/s^2]
    ANGLE_MAX_DEG: float = 30.0     # lean-angle limit (ANGLE_MAX 3000 cdeg)


@dataclass(frozen=True, slots=True)
class PX4Params:
    """PX4's multicopter position-control parameters (``mc_pos_control_params.c``, SI units).

    The speed limits (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN) are per vehicle, as for ArduCopter."""

    MPC_XY_P: float = 0.95
    MPC_Z_P: float = 1.0
    MPC_XY_VEL_P_ACC: float = 1.8
    MPC_XY_VEL_I_ACC: float = 0.4
    MPC_XY_VEL_D_ACC: float = 0.2
    MPC_Z_VEL_P_ACC: float = 4.0
    MPC_Z_VEL_I_ACC: float = 2.0
    MPC_TILTMAX_AIR_DEG: float = 45.0
    #: hover-thrust estimate / true hover thrust - 1: with no velocity loop closed (acceleration
    #: only), ``az`` is flown as ``(1 + e) (az - g) + g``; fitted to the SIH recording (0.134:
    #: a steady 1.7 m/s climb against the airframe's drag at ``az = 0``)
    hover_thrust_error: float = 0.134


def _airframes() -> dict[str, VehicleLimits]:
    return {
        # ArduCopter SITL quad: the lean angle (ANGLE_MAX) limits in the controller, so the
        # airframe's own limit sits above it. Its air drag is SITL's frame model's
        # (libraries/SITL/SIM_Frame.cpp, the default frame: 3 kg, 15.08 m/s at 45 deg of lean,
        # momentum drag coefficient 0.2 on a 0.385 m^2 disc): ~0.22 1/s of momentum drag and
        # 0.5 rho areaCd / m = 0.0335 1/m of quadratic drag, which is what the wind acts through;
        # the lag of its attitude loop fitted to the recordings with that drag (0.18 s: RMS
        # 0.057 / 0.038 m/s on the acceleration-only one and 0.037 / 0.040 m/s on the velocity +
        # acceleration one, against 0.17 / 0.09 and 0.25 / 0.11 without the drag at 0.05 s)
        "ardupilot": VehicleLimits(max_accel_mps2=6.0, max_speed_mps=20.0, accel_lag_s=0.18, drag_per_s=0.22,
                                   quadratic_drag_per_m=0.0335),
        # PX4 SIH quad: linear drag and attitude lag fitted to the recording (MPC_TILTMAX_AIR 45
        # deg limits in the controller)
        "px4": VehicleLimits(max_accel_mps2=9.0, max_speed_mps=20.0, accel_lag_s=0.16,
                             drag_per_s=0.78),
    }


#: The airframe each flavour flies by default (:class:`~vehicle_sim.dynamics.VehicleLimits`),
#: fitted with its position controller to the recordings (``docs/autopilot_models.md``).
AIRFRAMES: dict[str, VehicleLimits] = _airframes()


#: The wandering error of each flavour's *reported* velocity: (std [m/s], correlation time [s])
#: of a Gauss-Markov bias per axis. PX4 SIH's LOCAL_POSITION_NED departs from the integral of its
#: own velocity by 0.22 / 1.0 / 1.6 m (std) over 1 / 5 / 20 s in both of its recordings, a bias of
#: ~0.2 m/s that decorrelates in ~5 s; ArduCopter SITL's stays within the sampling error.
VELOCITY_BIAS: dict[str, tuple[float, float]] = {"ardupilot": (0.0, 0.0), "px4": (0.2, 5.0)}


def _norm_xy(v: FloatArray) -> FloatArray:
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])


def _limit_xy(v: FloatArray, limit: FloatArray | float) -> FloatArray:
    """Rows of the (N, 2) ``v`` scaled down to at most ``limit`` in norm (``limit_length``)."""
    n = _norm_xy(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(n > limit, limit / np.where(n > 0, n, 1.0), 1.0)
    return v * s[:, None]


def _sqrt_controller(err: FloatArray, p: float, second_ord_lim: float | FloatArray,
                     dt: float) -> FloatArray:
    """ArduPilot's scalar ``sqrt_controller`` (element-wise): linear near zero, constant
    deceleration far away, and never past the error in one step."""
    lim = np.asarray(second_ord_lim, dtype=np.float64)
    linear = lim / (p * p)
    a = np.abs(err)
    far = np.sqrt(2.0 * lim * np.maximum(a - 0.5 * linear, 0.0))
    out = np.sign(err) * np.where(a > linear, far, a * p)
    if dt > 0:
        out = np.clip(out, -a / dt, a / dt)
    return out


def _sqrt_controller_xy(err: FloatArray, p: float, second_ord_lim: float | FloatArray,
                        dt: float) -> FloatArray:
    """The vector form: ``sqrt_controller`` on the error's length, along its direction."""
    n = _norm_xy(err)
    c = _sqrt_controller(n, p, second_ord_lim, dt)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(n > 0, c / np.where(n > 0, n, 1.0), 0.0)
    return err * s[:, None]


class PosControl:
    """What both models share: the fleet's setpoint arrays in, an acceleration request out.

    ``pos_sp``, ``vel_sp``, ``acc_sp`` (N, 3) with ``use_*`` (N, 3) masks are the autopilot's
    setpoint (as :class:`~vehicle_sim.state.FleetState` keeps it); ``restart(i)`` says that
    vehicle ``i`` entered a new sub-mode and the controller starts over from its state.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.mode = np.zeros(n, dtype=np.int8)  # HOLD, POS, VEL or ACC
        self._restart = np.ones(n, dtype=bool)
        # per-vehicle speed limits [m/s] (parameters and MAV_CMD_DO_CHANGE_SPEED set them)
        xy, up, down = self._default_speeds()
        self.vmax_xy = np.full(n, xy)
        self.vmax_up = np.full(n, up)
        self.vmax_down = np.full(n, down)

    def _default_speeds(self) -> tuple[float, float, float]:
        return 10.0, 2.5, 1.5

    def stopping_distance_m(self, speed_mps: float, max_accel_mps2: float) -> float:
        """How far the controller needs to stop from ``speed_mps`` (where a brake holds), braking
        at 70 % of the airframe's ``max_accel_mps2``."""
        return speed_mps * speed_mps / (2.0 * 0.7 * max_accel_mps2)

    def restart(self, i: int | NDArray[np.intp]) -> None:
        """Vehicle(s) ``i`` start a new sub-mode at the next step (ArduCopter's
        ``pva_control_start``: the shaper begins at the vehicle's own state)."""
        self._restart[i] = True

    def accel_request(self, pos: FloatArray, vel: FloatArray, acc: FloatArray,
                      pos_sp: FloatArray, vel_sp: FloatArray, acc_sp: FloatArray,
                      use_pos: BoolArray, use_vel: BoolArray, use_acc: BoolArray,
                      dt_s: float) -> FloatArray:  # pragma: no cover - abstract
        raise NotImplementedError


class ArduCopterPosControl(PosControl):
    """``AC_PosControl`` under GUIDED, for ``n`` vehicles (see the module docstring).

    The shaper's desired state (``pos_d``, ``vel_d``, ``acc_d``) and the velocity PID's state
    are per vehicle. The sub-mode of a vehicle follows its setpoint: any position component set
    -> position shaping, else any velocity -> velocity shaping, else acceleration; nothing set
    -> velocity shaping to rest (the GUID_TIMEOUT brake and ``input_vel_accel`` of zero).
    """

    def __init__(self, n: int, params: ArduCopterParams | None = None) -> None:
        super().__init__(n)
        self.params = params or ArduCopterParams()
        self.pos_d = np.zeros((n, 3))
        self.vel_d = np.zeros((n, 3))
        self.acc_d = np.zeros((n, 3))
        self.limit = np.zeros((n, 3))       # _limit_vector: the unbounded target when limited
        self.pos_err = np.zeros((n, 3))     # last tracking errors (the limit logic reads them)
        self.vel_err = np.zeros((n, 3))
        self.integ = np.zeros((n, 2))       # velocity PID integrator [m/s^2]
        self.err_f = np.zeros((n, 2))       # filtered velocity error [m/s]
        self.deriv = np.zeros((n, 2))       # filtered derivative [m/s^2]

    def stopping_distance_m(self, speed_mps: float, max_accel_mps2: float) -> float:
        """``get_stopping_point_NE``: ``stopping_distance(v, PSC_POSXY_P, WPNAV_ACCEL)``, the
        inverse of the square-root controller (the airframe's limit plays no part)."""
        p, a = self.params.PSC_POSXY_P, self.params.WPNAV_ACCEL
        if speed_mps <= a / p:
            return speed_mps / p
        return a / (2.0 * p * p) + speed_mps * speed_mps / (2.0 * a)

    def _start(self, idx: NDArray[np.intp], pos: FloatArray, vel: FloatArray,
               acc: FloatArray) -> None:
        """``init_NE_controller`` / ``init_U_controller``: targets at the vehicle's state, the
        desired acceleration zero, the integrator holding today's acceleration."""
        self.pos_d[idx] = pos[idx]
        self.vel_d[idx] = vel[idx]
        self.acc_d[idx] = 0.0
        self.limit[idx] = 0.0
        self.pos_err[idx] = 0.0
        self.vel_err[idx] = 0.0
        self.integ[idx] = acc[idx, :2]
        self.err_f[idx] = 0.0
        self.deriv[idx] = 0.0
        self._restart[idx] = False

    def accel_request(self, pos: FloatArray, vel: FloatArray, acc: FloatArray,
                      pos_sp: FloatArray, vel_sp: FloatArray, acc_sp: FloatArray,
                      use_pos: BoolArray, use_vel: BoolArray, use_acc: BoolArray,
                      dt_s: float) -> FloatArray:
        """One 'fast loop' of every vehicle: shape, then track. Returns the (N, 3) acceleration
        request [m/s^2; NED] after the lean-angle limit. Writes the extrapolated velocity
        setpoint back into ``vel_sp`` / ``pos_sp`` (ArduCopter moves its guided targets on
        between setpoints)."""
        p, dt = self.params, dt_s
        if self._restart.any():
            self._start(np.flatnonzero(self._restart), pos, vel, acc)
        any_pos = np.asarray(use_pos.any(axis=1))
        any_vel = np.asarray(use_vel.any(axis=1))
        is_acc = ~any_pos & ~any_vel & np.asarray(use_acc.any(axis=1))
        self.mode[:] = np.where(any_pos, POS, np.where(any_vel, VEL, np.where(is_acc, ACC, HOLD)))
        # the setpoint arrays hold 0 wherever their use_* is False (FleetState writes them so)
        a_in = acc_sp
        has_limit = (self.limit[:, 0] != 0.0) | (self.limit[:, 1] != 0.0)

        # 1. move the desired state on by its acceleration, unless a saturated controller's
        #    error would grow (update_pos_vel_accel[_xy])
        self._advance_desired(dt, has_limit)

        # 2. shape: a new desired acceleration
        jerk_xy, jerk_z = p.PSC_JERK_XY, p.PSC_JERK_Z
        amax_xy, amax_z = p.WPNAV_ACCEL, p.WPNAV_ACCEL_Z
        if is_acc.all():
            target = a_in  # shape_accel only
        else:
            vel_cmd = vel_sp
            # position shaping (shape_pos_vel_accel): a velocity towards the position target
            if any_pos.any():
                perr = np.where(use_pos, pos_sp - self.pos_d, 0.0)
                v_pos = np.empty_like(perr)
                v_pos[:, :2] = _limit_xy(_sqrt_controller_xy(perr[:, :2], 0.5 * jerk_xy / amax_xy,
                                                             0.5 * amax_xy, dt), self.vmax_xy)
                v_pos[:, 2] = np.clip(_sqrt_controller(perr[:, 2], 0.5 * jerk_z / amax_z, 0.5 * amax_z, dt),
                                      -self.vmax_up, self.vmax_down)
                vel_cmd = vel_cmd + v_pos * any_pos[:, None]
            # velocity shaping (shape_vel_accel): towards the velocity, plus the feed-forward
            verr = vel_cmd - self.vel_d
            target = np.empty_like(verr)
            target[:, :2] = _limit_xy(_sqrt_controller_xy(verr[:, :2], jerk_xy / amax_xy, jerk_xy, dt), amax_xy)
            target[:, 2] = np.clip(_sqrt_controller(verr[:, 2], jerk_z / amax_z, jerk_z, dt), -amax_z, amax_z)
            target += a_in
            if is_acc.any():
                target[is_acc] = a_in[is_acc]
        # shape_accel: slew the desired acceleration at most jerk * dt
        d = target - self.acc_d
        self.acc_d[:, :2] += _limit_xy(d[:, :2], jerk_xy * dt)
        self.acc_d[:, 2] += np.clip(d[:, 2], -jerk_z * dt, jerk_z * dt)
        # the commanded velocity moves on with the commanded acceleration between setpoints
        if any_vel.any():
            vel_sp += (acc_sp * dt) * use_vel
            both = use_pos & use_vel
            if both.any():
                pos_sp += (vel_sp * dt) * both

        # 3. track the desired state
        e_pos = self.pos_d - pos
        v_t = np.empty_like(pos)
        v_t[:, :2] = _sqrt_controller_xy(e_pos[:, :2], p.PSC_POSXY_P, amax_xy, 0.0)
        v_t[:, 2] = _sqrt_controller(e_pos[:, 2], p.PSC_POSZ_P, amax_z, 0.0)
        v_t += self.vel_d
        e_vel = v_t - vel
        self.pos_err, self.vel_err = e_pos, e_vel
        # velocity PID (AC_PID_2D): filtered error, filtered derivative, integrator that does not
        # wind up along a limit
        a_e = dt / (dt + 1.0 / (2 * np.pi * p.PSC_VELXY_FLTE))
        a_d = dt / (dt + 1.0 / (2 * np.pi * p.PSC_VELXY_FLTD))
        step_e = (e_vel[:, :2] - self.err_f) * a_e
        self.err_f += step_e
        self.deriv += (step_e / dt - self.deriv) * a_d
        grow = (p.PSC_VELXY_I * dt) * self.err_f
        if has_limit.any():
            lim_xy = self.limit[:, :2]
            winding = has_limit & (np.einsum("ij,ij->i", grow, lim_xy) > 0)
            grow[winding] = 0.0
        self.integ += grow
        self.integ[:] = _limit_xy(self.integ, p.PSC_VELXY_IMAX)
        out = np.empty_like(pos)
        out[:, :2] = p.PSC_VELXY_P * self.err_f
        out[:, :2] += self.integ
        out[:, :2] += p.PSC_VELXY_D * self.deriv
        out[:, 2] = p.PSC_VELZ_P * e_vel[:, 2]
        out += self.acc_d
        # lean-angle limit; the limit vector is the unbounded target where it bit
        amax_lean = GRAVITY_MPS2 * np.tan(np.radians(p.ANGLE_MAX_DEG))
        n_out = _norm_xy(out)
        over = n_out > amax_lean
        if over.any():
            self.limit[:, :2] = out[:, :2] * over[:, None]
            out[over, :2] *= (amax_lean / n_out[over])[:, None]
        elif has_limit.any():
            self.limit[:, :2] = 0.0
        return out

    def _advance_desired(self, dt: float, has_limit: BoolArray) -> None:
        dp = self.vel_d * dt
        dp += self.acc_d * (0.5 * dt * dt)
        dv = self.acc_d * dt
        if has_limit.any():
            i = np.flatnonzero(has_limit)
            l2 = self.limit[i, :2]

            def dot(a: FloatArray) -> FloatArray:
                return np.einsum("ij,ij->i", a[i, :2], l2)

            stop_p = (dot(dp) > 0) & (dot(self.pos_err) > 0)
            stop_v = (dot(dv) > 0) & (dot(self.vel_err) > 0) & ~(dot(self.vel_d) < 0)
            dp[i[stop_p], :2] = 0.0
            dv[i[stop_v], :2] = 0.0
        self.pos_d += dp
        self.vel_d += dv


class PX4PosControl(PosControl):
    """PX4's ``PositionControl`` for ``n`` vehicles (see the module docstring)."""

    def _default_speeds(self) -> tuple[float, float, float]:
        return 12.0, 3.0, 1.5

    def __init__(self, n: int, params: PX4Params | None = None) -> None:
        super().__init__(n)
        self.params = params or PX4Params()
        self.integ = np.zeros((n, 3))
        self.last_vel = np.zeros((n, 3))

    def accel_request(self, pos: FloatArray, vel: FloatArray, acc: FloatArray,
                      pos_sp: FloatArray, vel_sp: FloatArray, acc_sp: FloatArray,
                      use_pos: BoolArray, use_vel: BoolArray, use_acc: BoolArray,
                      dt_s: float) -> FloatArray:
        """One ``PositionControl::update`` of every vehicle; (N, 3) acceleration [m/s^2; NED]
        as the airframe will get it (tilt limit and hover-thrust scaling applied)."""
        p = self.params
        if self._restart.any():
            idx = np.flatnonzero(self._restart)
            self.integ[idx] = 0.0
            self.last_vel[idx] = vel[idx]
            self._restart[idx] = False
        kp_pos = np.array([p.MPC_XY_P, p.MPC_XY_P, p.MPC_Z_P])
        # _positionControl: vel_sp = ff + P * position error, each where set
        v = np.where(use_vel, vel_sp, 0.0) + np.where(use_pos, (pos_sp - pos) * kp_pos, 0.0)
        v_set = use_vel | use_pos
        vh = _limit_xy(v[:, :2], self.vmax_xy)
        v[:, :2] = vh
        v[:, 2] = np.clip(v[:, 2], -self.vmax_up, self.vmax_down)
        # _velocityControl: PID where a velocity setpoint exists
        kp = np.array([p.MPC_XY_VEL_P_ACC, p.MPC_XY_VEL_P_ACC, p.MPC_Z_VEL_P_ACC])
        ki = np.array([p.MPC_XY_VEL_I_ACC, p.MPC_XY_VEL_I_ACC, p.MPC_Z_VEL_I_ACC])
        kd = np.array([p.MPC_XY_VEL_D_ACC, p.MPC_XY_VEL_D_ACC, 0.0])
        vel_dot = (vel - self.last_vel) / dt_s
        self.last_vel = vel.copy()
        e = v - vel
        a_vel = e * kp + self.integ - vel_dot * kd
        out = np.where(use_acc, acc_sp, 0.0) + np.where(v_set, a_vel, 0.0)
        self.integ = np.where(v_set, self.integ + e * ki * dt_s, 0.0)
        self.integ[:, 2] = np.clip(self.integ[:, 2], -GRAVITY_MPS2, GRAVITY_MPS2)
        # _accelerationControl: tilt limit; with no vertical velocity loop the collective is
        # scaled by the hover-thrust estimate
        tilt = GRAVITY_MPS2 * np.tan(np.radians(p.MPC_TILTMAX_AIR_DEG))
        out[:, :2] = _limit_xy(out[:, :2], tilt)
        open_z = ~v_set[:, 2]
        if p.hover_thrust_error and open_z.any():
            k = 1.0 + p.hover_thrust_error
            out[:, 2] = np.where(open_z, k * (out[:, 2] - GRAVITY_MPS2) + GRAVITY_MPS2, out[:, 2])
        return out
