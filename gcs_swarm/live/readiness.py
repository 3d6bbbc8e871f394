"""The readiness board: per vehicle, is it ready to take off, and if not, why (pure).

What the vehicles report (:class:`gcs_swarm.link.readiness.ReadinessReports`: SYS_STATUS,
the estimator's health, GPS_RAW_INT, pre-arm STATUSTEXT; HOME_POSITION) is judged here
against the autopilot's profile (:class:`gcs_swarm.autopilots.ReadinessFacts`) and the
operator's :class:`ReadinessLimits`, as QGroundControl's "Ready To Fly" judges the pre-arm
bit, with every reason named:

* **pre-arm**: SYS_STATUS ``MAV_SYS_STATUS_PREARM_CHECK`` healthy (when the autopilot reports
  the bit), with the "PreArm: ..." / "Preflight Fail: ..." lines said lately as the reasons
  (an autopilot that does not report the bit has its lines shown, not judged); an enabled
  sensor that reports itself unhealthy is named too;
* **estimator**: every flag the profile needs set and none of its bad ones (ArduPilot
  EKF_STATUS_REPORT, PX4 ESTIMATOR_STATUS); without an absolute position the reason is
  "no position estimate";
* **GPS**: a 3D fix (GPS_RAW_INT ``fix_type`` >= 3) and at least ``min_satellites``;
* **home**: a HOME_POSITION received;
* **battery**: reported (SYS_STATUS ``battery_remaining`` [%], ``voltage_battery`` [V]) and
  judged only against ``min_battery_pct`` when one is given;
* **launch slot**: the horizontal distance [m] to the vehicle's slot of the launch grid,
  judged only against ``max_to_slot_m`` when one is given.

A report older than ``stale_s`` [s] counts as missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..autopilots import MAV_SYS_STATUS_PREARM_CHECK, ReadinessFacts
from ..link.readiness import ReadinessReports

__all__ = ["DEFAULT_LIMITS", "ReadinessBoard", "ReadinessLimits", "VehicleReadiness", "judge_vehicle"]

# MAV_SYS_STATUS_SENSOR bits (MAVLink common.xml), as an operator reads them
_SENSOR_NAMES = {
    0x1: "gyro", 0x2: "accelerometer", 0x4: "compass", 0x8: "barometer", 0x10: "airspeed",
    0x20: "GPS", 0x40: "optical flow", 0x80: "vision position", 0x100: "laser position",
    0x200: "ground truth", 0x400: "rate control", 0x800: "attitude stabilisation", 0x1000: "yaw control",
    0x2000: "altitude control", 0x4000: "position control", 0x8000: "motor outputs", 0x10000: "RC receiver",
    0x20000: "gyro 2", 0x40000: "accelerometer 2", 0x80000: "compass 2", 0x100000: "geofence", 0x200000: "AHRS",
    0x400000: "terrain", 0x800000: "reverse motor", 0x1000000: "logging", 0x2000000: "battery",
    0x4000000: "proximity", 0x8000000: "satcom", 0x20000000: "obstacle avoidance", 0x40000000: "propulsion",
    0x80000000: "extension"}
_POSITION_BITS = 8 | 16  # relative and absolute horizontal position (EKF_STATUS_FLAGS = ESTIMATOR_STATUS_FLAGS)
_CONST_POS = 128


@dataclass(frozen=True, slots=True)
class ReadinessLimits:
    """What the board requires beyond the autopilot's own checks.

    Attributes
    ----------
    min_fix_type : int
        Lowest GPS_RAW_INT ``fix_type`` (3: a 3D fix).
    min_satellites : int
        Fewest satellites.
    min_battery_pct : float or None
        Lowest battery remaining [%] (None: reported, not judged).
    max_to_slot_m : float or None
        Farthest a vehicle may stand from its launch slot [m, horizontal] (None: reported only).
    stale_s : float
        A report older than this [s] counts as missing.
    """

    min_fix_type: int = 3
    min_satellites: int = 6
    min_battery_pct: float | None = None
    max_to_slot_m: float | None = None
    stale_s: float = 5.0


#: The limits the ground station judges by unless told otherwise.
DEFAULT_LIMITS = ReadinessLimits()


@dataclass(frozen=True, slots=True)
class VehicleReadiness:
    """One vehicle's line of the board; ``reasons`` is empty when it is ready."""

    name: str
    reasons: tuple[str, ...]
    prearm_ok: bool | None = None
    prearm_lines: tuple[str, ...] = ()
    estimator_ok: bool | None = None
    estimator_flags: int | None = None
    gps_fix_type: int | None = None
    satellites: int | None = None
    home_set: bool = False
    battery_pct: int | None = None
    battery_v: float = math.nan
    to_slot_m: float = math.nan

    @property
    def ready(self) -> bool:
        return not self.reasons

    def as_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return round(x, 2) if math.isfinite(x) else None
        return {"name": self.name, "ready": self.ready, "reasons": list(self.reasons),
                "prearm_ok": self.prearm_ok, "prearm": list(self.prearm_lines),
                "estimator_ok": self.estimator_ok, "estimator_flags": self.estimator_flags,
                "gps_fix_type": self.gps_fix_type, "satellites": self.satellites, "home_set": self.home_set,
                "battery_pct": self.battery_pct, "battery_v": num(self.battery_v), "to_slot_m": num(self.to_slot_m)}


@dataclass(frozen=True, slots=True)
class ReadinessBoard:
    """Every vehicle's readiness, in uav (or discovery) order."""

    vehicles: tuple[VehicleReadiness, ...] = field(default_factory=tuple)

    @property
    def ready(self) -> bool:
        return all(v.ready for v in self.vehicles)

    @property
    def not_ready(self) -> list[VehicleReadiness]:
        return [v for v in self.vehicles if not v.ready]

    def why_not(self, limit: int = 20) -> str:
        """``"uav3 (no position estimate; home not set); ..."`` of the vehicles not ready."""
        bad = self.not_ready
        text = "; ".join(f"{v.name} ({', '.join(v.reasons)})" for v in bad[:limit])
        return text + (f" and {len(bad) - limit} more" if len(bad) > limit else "")

    @property
    def line(self) -> str:
        """One line for the status line and the log."""
        n, ok = len(self.vehicles), sum(v.ready for v in self.vehicles)
        if ok == n:
            return f"ready {ok}/{n}"
        return f"ready {ok}/{n}; not ready: {self.why_not(5)}"

    def table(self) -> str:
        """The board as text, one vehicle a line (``fly --preflight``)."""
        rows = [f"{'vehicle':<28} {'ready':<5} {'pre-arm':<7} {'EKF':<4} {'GPS':<9} {'home':<4} "
                f"{'battery':<13} {'to slot':>8}  why not"]
        for v in self.vehicles:
            gps = "-" if v.gps_fix_type is None else f"{_FIX.get(v.gps_fix_type, v.gps_fix_type)}/{v.satellites if v.satellites is not None else '?'}"
            bat = "-" if v.battery_pct is None and not math.isfinite(v.battery_v) else (
                f"{v.battery_pct if v.battery_pct is not None else '?'} % "
                f"{v.battery_v:.1f} V" if math.isfinite(v.battery_v) else f"{v.battery_pct} %")
            slot = f"{v.to_slot_m:.1f} m" if math.isfinite(v.to_slot_m) else "-"
            rows.append(f"{v.name:<28} {'yes' if v.ready else 'NO':<5} {_yn(v.prearm_ok):<7} "
                        f"{_yn(v.estimator_ok):<4} {gps:<9} {'yes' if v.home_set else 'no':<4} {bat:<13} "
                        f"{slot:>8}  {'; '.join(v.reasons)}")
        return "\n".join(rows)

    def as_dict(self) -> dict[str, Any]:
        return {"ready": self.ready, "vehicles": len(self.vehicles),
                "not_ready": {v.name: list(v.reasons) for v in self.not_ready},
                "board": [v.as_dict() for v in self.vehicles]}


_FIX = {0: "none", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float", 6: "RTK fixed", 7: "static", 8: "PPP"}


def _yn(x: bool | None) -> str:
    return "?" if x is None else ("ok" if x else "NO")


def judge_vehicle(name: str, reports: ReadinessReports, facts: ReadinessFacts, *, home_set: bool,
                  now_s: float, to_slot_m: float = math.nan,
                  limits: ReadinessLimits | None = None) -> VehicleReadiness:
    """One vehicle's readiness from what it reported (see the module).

    Parameters
    ----------
    reports : ReadinessReports
        Its session's (``VehicleSession.readiness``); times in ``now_s``'s base.
    facts : ReadinessFacts
        Its autopilot's (``profile_for(kind).readiness``).
    home_set : bool
        A HOME_POSITION arrived.
    now_s : float
        Now [s, ground-station time].
    to_slot_m : float
        Horizontal distance to its launch slot [m] (NaN: not known).
    """
    limits = limits or DEFAULT_LIMITS
    reasons: list[str] = []

    def fresh(report: Any) -> bool:
        return report is not None and now_s - report.rx_time_s <= limits.stale_s

    # pre-arm
    ss = reports.sys_status
    prearm_ok: bool | None = None
    battery_pct: int | None = None
    battery_v = math.nan
    if not fresh(ss):
        reasons.append("no SYS_STATUS" if ss is None else f"SYS_STATUS {now_s - ss.rx_time_s:.0f} s old")
    else:
        assert ss is not None
        battery_pct, battery_v = ss.remaining_pct, ss.voltage_v
        if ss.present & MAV_SYS_STATUS_PREARM_CHECK:
            prearm_ok = bool(ss.health & MAV_SYS_STATUS_PREARM_CHECK)
        bad = ss.present & ss.enabled & ~ss.health & ~MAV_SYS_STATUS_PREARM_CHECK
        for bit in range(32):
            if bad & (1 << bit):
                reasons.append(f"{_SENSOR_NAMES.get(1 << bit, f'sensor 0x{1 << bit:x}')} unhealthy")
    if prearm_ok:
        reports.clear_prearm()  # the checks pass now: older lines are stale
    lines = tuple(reports.prearm_lines(now_s))
    if prearm_ok is False:
        reasons.append("pre-arm checks failing" + (f": {'; '.join(lines)}" if lines else ""))
    # without the bit (PX4 v1.14 does not report it) the lines are shown, not judged: PX4 says
    # a failure once, not again when it clears, and its arming refuses with its own reason
    # estimator
    est = reports.estimator
    est_ok: bool | None = None
    flags: int | None = None
    if not fresh(est):
        reasons.append(f"no {facts.estimator_message}" if est is None
                       else f"{facts.estimator_message} {now_s - est.rx_time_s:.0f} s old")
    else:
        assert est is not None
        flags = est.flags
        missing = [what for bit, what in facts.estimator_needed if not flags & bit]
        bad_set = [what for bit, what in facts.estimator_bad if flags & bit]
        est_ok = not missing and not bad_set
        if not est_ok:
            # constant-position mode counts where the profile calls it bad (ArduPilot: no GPS
            # yet); PX4 SIH reports it beside a good absolute position while it flies
            const_pos = any(bit == _CONST_POS and flags & bit for bit, _ in facts.estimator_bad)
            no_pos = (flags & _POSITION_BITS) != _POSITION_BITS or const_pos
            detail = ", ".join([*(f"no {w}" for w in missing), *bad_set])
            reasons.append(("no position estimate" if no_pos else "estimator not healthy")
                           + f" ({facts.estimator_message} flags 0x{flags:04x}: {detail})")
    # GPS
    gps = reports.gps
    fix = sats = None
    if not fresh(gps):
        reasons.append("no GPS_RAW_INT" if gps is None else f"GPS_RAW_INT {now_s - gps.rx_time_s:.0f} s old")
    else:
        assert gps is not None
        fix, sats = gps.fix_type, gps.satellites
        if fix < limits.min_fix_type:
            reasons.append(f"GPS: {_FIX.get(fix, f'fix type {fix}')} (needs {_FIX.get(limits.min_fix_type, limits.min_fix_type)})")
        if sats is not None and sats < limits.min_satellites:
            reasons.append(f"GPS: {sats} satellites (needs {limits.min_satellites})")
    if not home_set:
        reasons.append("home not set")
    if limits.min_battery_pct is not None and battery_pct is not None and battery_pct < limits.min_battery_pct:
        reasons.append(f"battery {battery_pct} % (needs {limits.min_battery_pct:g} %)")
    if limits.max_to_slot_m is not None and math.isfinite(to_slot_m) and to_slot_m > limits.max_to_slot_m:
        reasons.append(f"{to_slot_m:.1f} m from its launch slot (at most {limits.max_to_slot_m:g} m)")
    reasons.sort(key=lambda r: not r.startswith("no position estimate"))  # what matters most, first
    return VehicleReadiness(name, tuple(reasons), prearm_ok, lines, est_ok, flags, fix, sats, home_set,
                            battery_pct, battery_v, to_slot_m)

