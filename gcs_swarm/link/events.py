"""Typed events a :class:`~gcs_swarm.link.session.VehicleSession` turns MAVLink bytes into.

Every event records ``rx_time_s``, the ground station's clock [s] when its bytes arrived
(the ``now_s`` passed to ``receive_data``). Vehicle timestamps stay in the vehicle's own
time base (``time_boot_ms``); :class:`~gcs_swarm.link.clock.VehicleClock` maps between them.
Positions are in the vehicle's own local NED frame (origin: its GPS_GLOBAL_ORIGIN) until the
fleet converts them with :class:`~gcs_swarm.link.frames.CommonFrame`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .modes import AutopilotKind
from .params import ParamFinished, ParamValue

__all__ = [
    "AutopilotVersion",
    "BatteryState",
    "CommandAck",
    "CommandFinished",
    "DuplicateSystem",
    "Event",
    "GlobalPosition",
    "GpsGlobalOrigin",
    "Heartbeat",
    "HomePosition",
    "LocalPosition",
    "ParamFinished",
    "ParamValue",
    "StatusText",
    "SystemTime",
    "Timesync",
    "UnknownSystem",
    "VehicleRebooted",
]


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT: who the vehicle is and what it is doing.

    ``mode`` is decoded per autopilot (``"GUIDED"`` on ArduCopter, ``"OFFBOARD"`` on PX4).
    """

    autopilot: AutopilotKind
    vehicle_type: int
    mode: str
    custom_mode: int
    base_mode: int
    armed: bool
    system_status: int
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED [m, m/s; the vehicle's local NED frame]."""

    time_boot_ms: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT in SI units.

    ``alt_m`` is above mean sea level, ``relative_alt_m`` above home [m];
    ``vel_ned_mps`` [m/s; NED].
    """

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vel_ned_mps: tuple[float, float, float]
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class GpsGlobalOrigin:
    """GPS_GLOBAL_ORIGIN: the WGS-84 point at the origin of the vehicle's local NED frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class HomePosition:
    """HOME_POSITION: home as WGS-84 and in the local NED frame [deg, m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    pos_ned_m: tuple[float, float, float]
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class AutopilotVersion:
    """AUTOPILOT_VERSION: ``uid`` identifies the flight controller hardware (0 when unknown)."""

    uid: int
    uid2: bytes
    flight_sw_version: int
    capabilities: int
    rx_time_s: float

    @property
    def hardware_id(self) -> str:
        """A printable id: ``uid`` in hex, or ``uid2`` when ``uid`` is 0."""
        if self.uid:
            return f"{self.uid:016x}"
        return self.uid2.hex() if any(self.uid2) else ""


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK as received (``result`` is the MAV_RESULT name)."""

    command: int
    command_name: str
    result: str
    progress: int
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class CommandFinished:
    """A tracked command reached its end: a final COMMAND_ACK, or no ACK after every retry.

    ``result`` is the MAV_RESULT name or ``"TIMEOUT"``; ``ok`` is True for MAV_RESULT_ACCEPTED.
    ``statustext`` is the last STATUSTEXT the vehicle sent while the command was pending
    (ArduPilot explains refusals there: ``"Arm: Need Position Estimate"``).
    """

    token: int
    command: int
    command_name: str
    result: str
    attempts: int
    statustext: str
    rx_time_s: float

    @property
    def ok(self) -> bool:
        return self.result == "MAV_RESULT_ACCEPTED"


@dataclass(frozen=True, slots=True)
class StatusText:
    """STATUSTEXT (``severity`` is MAV_SEVERITY, 0 = emergency .. 7 = debug)."""

    severity: int
    text: str
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class BatteryState:
    """SYS_STATUS's battery: pack voltage [V], current [A] (NaN: not measured), remaining [%] (-1: unknown)."""

    voltage_v: float
    current_a: float
    remaining_pct: int
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class SystemTime:
    """SYSTEM_TIME: the vehicle's boot clock and (if it has one) UNIX time [us]."""

    time_boot_ms: int
    time_unix_usec: int
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class Timesync:
    """A TIMESYNC reply to one of ours: the vehicle's clock [s] and the round-trip time [s]."""

    vehicle_time_s: float
    round_trip_s: float
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class VehicleRebooted:
    """The vehicle's boot clock went backwards: it rebooted; its clock estimate was reset."""

    rx_time_s: float


@dataclass(frozen=True, slots=True)
class UnknownSystem:
    """Traffic from a (link, sysid, compid) no session is registered for (reported once)."""

    link: str
    peer: object
    sysid: int
    compid: int
    msg_type: str
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class DuplicateSystem:
    """Two vehicles answer to one system id on one link.

    Told apart by differing peer addresses or by differing AUTOPILOT_VERSION ids;
    ``first``/``second`` name each (``"peer ('127.0.0.1', 5001)"`` / ``"uid 00ab..."``).
    """

    link: str
    sysid: int
    compid: int
    first: str
    second: str
    rx_time_s: float


Event = (
    Heartbeat | LocalPosition | GlobalPosition | GpsGlobalOrigin | HomePosition | AutopilotVersion
    | CommandAck | CommandFinished | StatusText | SystemTime | Timesync | VehicleRebooted
    | UnknownSystem | DuplicateSystem | ParamValue | ParamFinished | BatteryState
)
