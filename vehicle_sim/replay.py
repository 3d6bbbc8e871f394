"""Replay a recorded autopilot response on vehicle-sim and measure how far apart they are.

The recordings (``tests/data/autopilots/*.csv``, made on ArduCopter SITL and PX4 SIH; their
README is ``tests/data/autopilots/README.md``) hold one row per LOCAL_POSITION_NED sample of a
vehicle hovering at 20 m in GUIDED / OFFBOARD while a ground station streamed a profile of
SET_POSITION_TARGET_LOCAL_NED at 20 Hz, then stopped. :func:`replay` flies the same profile
on one simulated vehicle of the matching flavour, in memory, through the vehicle's real MAVLink
input (the bytes a ground station would send), and returns its velocity at the recording's
sample times; :func:`compare` gives the per-axis RMS and max difference.

    rec = load_recording("tests/data/autopilots/arducopter_accel_response.csv")
    sim = replay(rec, "ardupilot", scheme="accel")
    print(compare(rec, sim))   # {'vx': (rms, max), 'vy': ..., 'vz': ...}

``scheme="velaccel"`` sends type_mask 0x0C07 with the velocity of an ideal double integrator
(the integral of the profile from rest) beside the acceleration, as the velocity + acceleration
recording did.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mav

from .dynamics import Disturbance, VehicleLimits
from .poscontrol import ArduCopterParams, PX4Params

__all__ = ["Recording", "compare", "load_recording", "replay"]

FloatArray = NDArray[np.float64]
ACCEL_ONLY_MASK = 0x0C3F
VEL_ACCEL_MASK = 0x0C07
_SP_PERIOD_S = 0.05  # the recordings' setpoint rate, 20 Hz
_ALT_M = 20.0


@dataclass(frozen=True)
class Recording:
    """One recorded response: sample times [s], the command in force [m/s^2; NED] (NaN once
    the stream stopped), position [m; local NED] and velocity [m/s; NED] per sample."""

    t_s: FloatArray
    cmd: FloatArray
    pos: FloatArray
    vel: FloatArray

    def setpoints(self) -> tuple[FloatArray, FloatArray]:
        """The setpoint stream: send times (every 50 ms from 0 while the command is set) and the
        acceleration sent at each [m/s^2; NED], read back from the rows."""
        live = np.isfinite(self.cmd).all(axis=1)
        t_end = float(self.t_s[live].max())
        times = np.arange(0.0, t_end + 1e-9, _SP_PERIOD_S)
        idx = np.searchsorted(self.t_s, times - 1e-9)
        idx = np.clip(idx, 0, len(self.t_s) - 1)
        return times, self.cmd[idx]


def load_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a recording CSV (columns ``t_s, cmd_ax, cmd_ay, cmd_az, x, y, z, vx, vy, vz, ...``)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no rows")

    def col(*names: str) -> FloatArray:
        out = np.empty((len(rows), len(names)))
        for j, n in enumerate(names):
            try:
                out[:, j] = [float(r[n]) if r[n] not in ("", None) else math.nan for r in rows]
            except KeyError:
                raise ValueError(f"{path}: no column {n!r}") from None
        return out

    return Recording(col("t_s")[:, 0], col("cmd_ax", "cmd_ay", "cmd_az"), col("x", "y", "z"),
                     col("vx", "vy", "vz"))


def replay(rec: Recording, autopilot: Literal["ardupilot", "px4"] = "ardupilot", *,
           scheme: Literal["accel", "velaccel"] = "accel", limits: VehicleLimits | None = None,
           params: ArduCopterParams | PX4Params | None = None,
           disturbance: Disturbance | None = None,
           physics_rate_hz: float = 100.0) -> FloatArray:
    """Fly ``rec``'s profile on one simulated vehicle; its (M, 3) velocity [m/s; NED] at the
    recording's sample times (relative to the profile's start)."""
    from .fleet import SimFleet  # the fleet imports this module's siblings; keep import-time light

    fleet = SimFleet(1, autopilot=autopilot, seed=1, ekf_delay_s=1.0, boot_s=0.0,
                     physics_rate_hz=physics_rate_hz, limits=limits, boot_text=False,
                     disturbance=disturbance, controller_params=params,
                     # the estimator's wandering velocity error is noise, not the response
                     # being fitted (the recording holds one draw of it): none in a replay
                     vel_bias_mps=0.0)
    eng = fleet.engine
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    sysid = fleet.autopilots[0].sysid
    px4 = autopilot == "px4"

    def send(msg: mav.MAVLink_message) -> None:
        data = msg.pack(gcs)
        gcs.seq = (gcs.seq + 1) % 256
        eng.receive(0, data, ("gcs", 1))

    def command(cmd: int, *p: float) -> None:
        send(gcs.command_long_encode(sysid, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p)))))

    def run_to(t: float) -> None:
        eng.advance(t, lambda i, b, t: None)

    def setpoint(acc: FloatArray, vel: FloatArray) -> None:
        mask = VEL_ACCEL_MASK if scheme == "velaccel" else ACCEL_ONLY_MASK
        send(gcs.set_position_target_local_ned_encode(
            int(eng.t_s * 1000), sysid, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0,
            *vel.tolist(), *acc.tolist(), 0, 0))

    run_to(1.5)
    home_alt = float(fleet.state.home_lla[0, 2])
    if px4:
        command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, home_alt + _ALT_M)
        run_to(eng.t_s + _ALT_M / 2.0 + 6.0)
        zero = np.zeros(3)
        for _ in range(30):  # > 1 s of setpoints before OFFBOARD
            setpoint(zero, zero)
            run_to(eng.t_s + _SP_PERIOD_S)
        spec = fleet.flavour.mode("OFFBOARD")
        command(mav.MAV_CMD_DO_SET_MODE, 1, (spec.custom_mode >> 16) & 0xFF, spec.custom_mode >> 24)
    else:
        spec = fleet.flavour.mode("GUIDED")
        command(mav.MAV_CMD_DO_SET_MODE, 1, spec.custom_mode)
        command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, _ALT_M)
        run_to(eng.t_s + _ALT_M / 2.0 + 8.0)
    t0 = eng.t_s
    times, accs = rec.setpoints()
    vel_ff = np.cumsum(accs, axis=0) * _SP_PERIOD_S - accs * _SP_PERIOD_S  # integral from rest
    vel_out = np.empty((len(rec.t_s), 3))
    k = 0
    m = fleet.state.model
    for t_row_i, t_row in enumerate(rec.t_s):
        while k < len(times) and times[k] <= t_row + 1e-9:
            run_to(t0 + times[k])
            setpoint(accs[k], vel_ff[k])
            k += 1
        run_to(t0 + t_row)
        vel_out[t_row_i] = m.vel_ned_mps[0]
    return vel_out


def compare(rec: Recording, sim_vel: FloatArray, *,
            until_s: float | None = None) -> dict[str, tuple[float, float]]:
    """Per axis, the RMS and the max of ``|v_sim - v_recorded|`` [m/s] over the recording (up to
    ``until_s`` of profile time, if given)."""
    w = slice(None) if until_s is None else rec.t_s <= until_s
    d = np.abs(sim_vel - rec.vel)[w]
    return {ax: (float(np.sqrt(np.mean(d[:, j] ** 2))), float(d[:, j].max()))
            for j, ax in enumerate(("vx", "vy", "vz"))}
