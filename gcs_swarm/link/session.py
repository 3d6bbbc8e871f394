"""The sans-IO MAVLink session with one vehicle (h11 style).

``VehicleSession`` turns the vehicle's bytes into typed events and our commands into bytes.
It opens no socket and reads no clock: every call takes ``now_s`` (ground-station time [s]),
and every byte it wants sent waits in :meth:`VehicleSession.data_to_send` for the I/O layer.
This module is the receiving half (bytes in -> events: heartbeat and mode, positions through
the gate, clock sync, origin, ACKs, parameter values); the sending half, commands with their
retries, is :class:`~.outbox.SessionOutbox`, which the session is.

    session = VehicleSession(sysid=1)
    events = session.receive_data(datagram, now_s)      # bytes in -> events
    arm = session.arm(now_s)                            # command -> bytes queued
    link.send(b"".join(session.data_to_send()))
    events += session.poll(now_s)                       # retries; CommandFinished on give-up

It knows both autopilot families: ArduPilot and PX4 differ in mode numbers and in the
meaning of MAV_CMD_NAV_TAKEOFF's altitude, and the session hides both.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20.ardupilotmega import MAVLink_message

from ..autopilots import PROFILES
from .clock import VehicleClock
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, PeerCodec, mavlink2
from .commands import command_name, result_name
from .events import (
    AutopilotVersion,
    BatteryState,
    CommandAck,
    Event,
    GlobalPosition,
    GpsGlobalOrigin,
    Heartbeat,
    HomePosition,
    LocalPosition,
    StatusText,
    SystemTime,
    Timesync,
    VehicleRebooted,
)
from .modes import AutopilotKind, autopilot_kind, decode_mode
from .ordering import PositionGate
from .outbox import SessionOutbox
from .readiness import ReadinessReports

__all__ = ["VehicleSession", "gcs_heartbeat"]

m2 = mavlink2
_ARMED = m2.MAV_MODE_FLAG_SAFETY_ARMED
_ROUND_TRIPS_KEPT = 32


def gcs_heartbeat(codec: PeerCodec) -> bytes:
    """Our HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID): vehicles need it to accept a GCS."""
    msg = codec.codec.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0,
                                       m2.MAV_STATE_ACTIVE)
    return codec.pack(msg)


class VehicleSession(SessionOutbox):
    """MAVLink state of one vehicle, seen from the ground station.

    Parameters
    ----------
    sysid, compid : int
        The vehicle's system and (autopilot) component id.
    name : str, optional
        How errors and logs name it (``"udp://127.0.0.1:14540/1"``); default ``"sys<id>"``.
    gcs_system, gcs_component : int
        Our own ids (255 / 190).
    command_timeout_s, command_attempts, command_backoff : float, int, float
        ACK timeout of the first attempt, attempts before a command fails with ``"TIMEOUT"``,
        and the factor each retry's timeout grows by.

    Attributes
    ----------
    heartbeat, local_position, global_position, origin, home, version, last_statustext
        The latest of each event, or None (``last_statustext``: of severity WARNING or worse).
    autopilot : AutopilotKind or None
        From the first HEARTBEAT.
    clock : VehicleClock
        The vehicle's clock, fed from every timestamped message and TIMESYNC reply.
    codec : PeerCodec
        Parser for :meth:`receive_data` and our sequence numbers towards this vehicle.
    gate : PositionGate
        Decides which LOCAL_POSITION_NED becomes :attr:`local_position`
        (:mod:`gcs_swarm.link.ordering`: none older than the newest, none out of reach);
        a session of its own has its own one-row gate (the order only), a fleet's session a
        row of the fleet's (:meth:`bind_gate`).
    """

    def __init__(self, *, sysid: int, compid: int = 1, name: str | None = None,
                 gcs_system: int = GCS_SYSTEM_ID, gcs_component: int = GCS_COMPONENT_ID,
                 command_timeout_s: float = 1.0, command_attempts: int = 3,
                 command_backoff: float = 2.0, codec: PeerCodec | None = None) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"VehicleSession: sysid must be within 1..255, got {sysid}")
        self.name = name or f"sys{sysid}"
        self.gcs_system = gcs_system
        super().__init__(sysid, compid, codec or PeerCodec(gcs_system, gcs_component),
                         command_timeout_s=command_timeout_s, command_attempts=command_attempts,
                         command_backoff=command_backoff)
        self.clock = VehicleClock()
        self.gate = PositionGate(1)
        self.gate_row = 0
        self.autopilot: AutopilotKind | None = None
        self.heartbeat: Heartbeat | None = None
        self._local_position: LocalPosition | None = None
        # the newest LOCAL_POSITION_NED as (time_boot_ms, x, y, z, vx, vy, vz, rx_time_s), made
        # into a LocalPosition only when read (the fleet's batch stores 20+ a second per vehicle)
        self._lpn_raw: tuple[Any, ...] | None = None
        self._global_position: GlobalPosition | None = None
        self._gpi_raw: tuple[Sequence[int], float] | None = None  # as _lpn_raw: (fields, rx_time_s)
        self.origin: GpsGlobalOrigin | None = None
        self.home: HomePosition | None = None
        self.version: AutopilotVersion | None = None
        self.battery: BatteryState | None = None  # from SYS_STATUS
        self.last_statustext: StatusText | None = None
        self.ignored_messages = 0  # from other systems/components, or other GCSs' ACKs
        self.invalid_messages = 0  # well framed, impossible values (an origin off the globe): ignored
        #: the latest TIMESYNC round trips [s, ground-station time], oldest first
        self.round_trips_s: deque[float] = deque(maxlen=_ROUND_TRIPS_KEPT)
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "LOCAL_POSITION_NED": self._on_local_position,
            "GLOBAL_POSITION_INT": self._on_global_position,
            "GPS_GLOBAL_ORIGIN": self._on_origin,
            "HOME_POSITION": self._on_home,
            "AUTOPILOT_VERSION": self._on_version,
            "COMMAND_ACK": self._on_ack,
            "STATUSTEXT": self._on_statustext,
            "SYSTEM_TIME": self._on_system_time,
            "TIMESYNC": self._on_timesync,
            "ATTITUDE": self._on_stamped,
            "PARAM_VALUE": self._on_param_value,
            **dict.fromkeys(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT",
                             "MISSION_ITEM_INT"), self._on_mission),
            "SYS_STATUS": self._on_sys_status,
        }
        #: SYS_STATUS, the estimator's health, GPS_RAW_INT, pre-arm STATUSTEXT (:mod:`.readiness`)
        self.readiness = ReadinessReports()
        readiness = self.readiness.handlers()
        self._on_sys_status_readiness = readiness.pop("SYS_STATUS")  # SYS_STATUS: one handler, both uses
        self._handlers.update(readiness)

    def __repr__(self) -> str:
        mode = self.heartbeat.mode if self.heartbeat else "?"
        return f"VehicleSession({self.name}, {self.autopilot or '?'}, mode={mode})"

    # ------------------------------------------------------------------ bytes in -> events
    def receive_data(self, data: bytes, now_s: float) -> list[Event]:
        """Feed bytes received from this vehicle's peer; return the events they complete.

        Garbage, bad CRCs, truncated frames and unknown message ids are counted in
        ``self.codec.stats`` and skipped. Messages from other systems or components are
        counted in ``ignored_messages`` (use a :class:`~.demux.Demux` on shared links).
        """
        events: list[Event] = []
        for msg in self.codec.feed(data):
            if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != self.compid:
                self.ignored_messages += 1
                continue
            events.extend(self.receive_message(msg, now_s))
        return events

    def receive_message(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        """Apply one decoded message known to come from this vehicle."""
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            return []
        return handler(msg, now_s)

    def _stamp(self, time_boot_ms: int, now_s: float, events: list[Event]) -> None:
        clock = self.clock
        if now_s < clock.next_sample_s and time_boot_ms * 1e-3 >= clock.reboot_below_s:
            return  # what add_sample would do with it: nothing (too soon after the last one)
        events.extend(self.clock_sample(time_boot_ms, now_s))

    def _on_reboot(self, now_s: float) -> list[Event]:
        self.origin = None  # a rebooted EKF picks a new origin
        if self._want_origin:
            self._origin_retry_s = now_s
        return [VehicleRebooted(now_s)]

    def _on_heartbeat(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        kind = autopilot_kind(msg.autopilot)
        if self.autopilot is None or self.autopilot is AutopilotKind.GENERIC:
            self.autopilot = kind
            profile = PROFILES.get(kind)  # PX4 copies an int's bytes
            self.params.bytewise = profile is not None and profile.param_int_bytewise
            if profile is not None:
                self.readiness.prearm_prefixes = profile.readiness.prearm_prefixes
        hb = Heartbeat(kind, msg.type, decode_mode(kind, msg.custom_mode), msg.custom_mode,
                       msg.base_mode, bool(msg.base_mode & _ARMED), msg.system_status, now_s)
        self.heartbeat = hb
        return [hb]

    def _on_local_position(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        taken, events = self.take_local_position(msg.time_boot_ms, (msg.x, msg.y, msg.z),
                                                 (msg.vx, msg.vy, msg.vz), now_s)
        if taken:
            ev = self.local_position
            assert ev is not None
            events.append(ev)
        return events

    def take_local_position(self, time_boot_ms: int, pos_ned_m: tuple[float, float, float],
                            vel_ned_mps: tuple[float, float, float],
                            now_s: float) -> tuple[bool, list[Event]]:
        """A LOCAL_POSITION_NED [ms, m, m/s; local NED]: what the clock finds in its timestamp
        first (a reboot restarts the gate's order), then the :attr:`gate` takes it as the new
        :attr:`local_position` or drops it (counted).

        Returns
        -------
        (taken, events)
            Whether the :attr:`gate` took the sample (else it was older than the newest or out
            of reach, and counted); what the clock found (a reboot), almost always nothing.
        """
        events: list[Event] = []
        self._stamp(time_boot_ms, now_s, events)  # first: a reboot restarts the gate's order
        if not self.gate.admit(self.gate_row, time_boot_ms, pos_ned_m[0], pos_ned_m[1], pos_ned_m[2],
                               self.clock.reboots):
            return False, events
        self._lpn_raw = (time_boot_ms, *pos_ned_m, *vel_ned_mps, now_s)
        self._local_position = None
        return True, events

    def clock_due(self, time_boot_ms: int, rx_s: float) -> bool:
        """Whether the clock fit must see this timestamp [ms] received at ``rx_s`` (then call
        :meth:`clock_sample`): False for one it would ignore, too soon after its last sample
        and not a reboot (the rule of :meth:`take_local_position`). For a caller that decoded
        many samples at once and runs the gate on them together (:meth:`PositionGate.admit_many`)."""
        clock = self.clock
        return rx_s >= clock.next_sample_s or time_boot_ms * 1e-3 < clock.reboot_below_s

    def store_local_position(self, row: tuple[Any, ...]) -> None:
        """Make ``row`` the :attr:`local_position`: a LOCAL_POSITION_NED as ``(time_boot_ms, x, y,
        z, vx, vy, vz, rx_time_s)`` [ms, m, m/s; its local NED; s] that the caller's clock step
        (:meth:`clock_due`, :meth:`clock_sample`) and gate (:meth:`PositionGate.admit_many` on
        :attr:`gate`) have seen and taken."""
        self._lpn_raw = row
        self._local_position = None

    def clock_sample(self, time_boot_ms: int, now_s: float) -> list[Event]:
        """Give the clock fit one timestamp [ms since boot] received at ``now_s``; returns what
        it found (a reboot), almost always nothing. :meth:`clock_due` says when."""
        if self.clock.add_sample(time_boot_ms * 1e-3, now_s):
            return []
        return self._on_reboot(now_s)

    def bind_gate(self, gate: PositionGate, row: int) -> None:
        """Keep this vehicle's gate state in row ``row`` of a fleet's ``gate`` from now on
        (it takes the state so far, counters included)."""
        gate.copy_row(self.gate, self.gate_row, row)
        self.gate, self.gate_row = gate, row

    @property
    def stale_dropped(self) -> int:
        """LOCAL_POSITION_NED samples dropped as older than the newest (reordered, duplicated)."""
        return int(self.gate.stale_dropped[self.gate_row])

    @property
    def position_jumps(self) -> int:
        """LOCAL_POSITION_NED samples flagged as out of reach of the vehicle's limits (not taken)."""
        return int(self.gate.jumps[self.gate_row])

    @property
    def local_position(self) -> LocalPosition | None:
        """The newest LOCAL_POSITION_NED [ms, m, m/s; the vehicle's own local NED], or None."""
        ev = self._local_position
        r = self._lpn_raw
        if ev is None and r is not None:
            ev = self._local_position = LocalPosition(r[0], r[1:4], r[4:7], r[7])
        return ev

    def _on_global_position(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        events = self.take_global_position((msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.relative_alt,
                                            msg.vx, msg.vy, msg.vz), now_s)
        ev = self.global_position
        assert ev is not None
        events.append(ev)
        return events

    def take_global_position(self, fields: Sequence[int], now_s: float) -> list[Event]:
        """GLOBAL_POSITION_INT fields (time_boot_ms, lat, lon, alt, relative_alt, vx, vy, vz) in
        wire units [ms, degE7, degE7, mm, mm, cm/s], as the message's handler takes them, without
        its event: the new :attr:`global_position` is it (made when read). For the fleet's batch
        of positions (:mod:`.intake`). Returns what the clock found (a reboot), almost always
        nothing."""
        self._gpi_raw = (fields, now_s)
        self._global_position = None
        events: list[Event] = []
        self._stamp(fields[0], now_s, events)
        return events

    @property
    def global_position(self) -> GlobalPosition | None:
        """The newest GLOBAL_POSITION_INT [WGS-84; SI units], or None."""
        ev = self._global_position
        r = self._gpi_raw
        if ev is None and r is not None:
            f, rx_s = r
            ev = self._global_position = GlobalPosition(f[0], f[1] * 1e-7, f[2] * 1e-7, f[3] * 1e-3, f[4] * 1e-3,
                                                        (f[5] * 0.01, f[6] * 0.01, f[7] * 0.01), rx_s)
        return ev

    def _on_stamped(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        events: list[Event] = []
        self._stamp(msg.time_boot_ms, now_s, events)
        return events

    def _on_origin(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        lat, lon = msg.latitude * 1e-7, msg.longitude * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 360.0):
            # a corrupted or forged frame whose CRC happens to check: the common frame cannot
            # be built on it (and must not take the flight down), so it is counted and ignored
            self.invalid_messages += 1
            return []
        ev = GpsGlobalOrigin(lat, lon, msg.altitude * 1e-3, now_s)
        self.origin = ev
        self._origin_retry_s = math.inf
        return [ev]

    def _on_home(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        ev = HomePosition(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3,
                          (msg.x, msg.y, msg.z), now_s)
        self.home = ev
        return [ev]

    def _on_version(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        ev = AutopilotVersion(int(msg.uid), bytes(msg.uid2), int(msg.flight_sw_version),
                              int(msg.capabilities), now_s)
        self.version = ev
        return [ev]

    def _on_statustext(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        text = msg.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        # MAVLink 2 splits a long text into chunks of one id (:mod:`.readiness` joins them)
        out: list[Event] = []
        for severity, whole in self.readiness.statustext(msg.severity, text.rstrip("\x00"),
                                                         int(getattr(msg, "id", 0) or 0),
                                                         int(getattr(msg, "chunk_seq", 0) or 0), now_s):
            ev = StatusText(severity, whole, now_s)
            if severity <= m2.MAV_SEVERITY_WARNING:
                self.last_statustext = ev  # what explains a refusal ("Arm: Need Position Estimate")
            out.append(ev)
        return out

    def _on_system_time(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        events: list[Event] = []
        self._stamp(msg.time_boot_ms, now_s, events)
        events.append(SystemTime(msg.time_boot_ms, msg.time_unix_usec, now_s))
        return events

    def _on_timesync(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        if msg.tc1 == 0:
            # The vehicle asks for our clock (PX4 and ArduPilot both do): answer in ns.
            self._outbox.append(self.codec.pack(self.codec.codec.timesync_encode(int(now_s * 1e9), msg.ts1)))
            return []
        sent_s = self._timesync_sent.pop(msg.ts1, None)
        if sent_s is None:
            return []  # a reply to another GCS's request
        vehicle_s = msg.tc1 * 1e-9
        events: list[Event] = []
        if not self.clock.add_sample(vehicle_s, 0.5 * (sent_s + now_s)):
            events.extend(self._on_reboot(now_s))
        self.round_trips_s.append(now_s - sent_s)
        events.append(Timesync(vehicle_s, now_s - sent_s, now_s))
        return events

    def _on_ack(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.gcs_system):
            self.ignored_messages += 1
            return []
        events: list[Event] = [CommandAck(msg.command, command_name(msg.command),
                                          result_name(msg.result), msg.progress, now_s)]
        finished = self.commands.on_ack(msg.command, msg.result, now_s)
        if finished is not None:
            events.append(self._finished(finished, now_s))
        self._flush_commands(now_s, events)
        return events

    def _on_mission(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.gcs_system):
            return []  # another ground station's transfer
        self._outbox += self.missions.receive(msg, now_s)
        return []

    def _on_sys_status(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        """The battery (an event) and the readiness board's report, from one SYS_STATUS."""
        self._on_sys_status_readiness(msg, now_s)
        ev = BatteryState(msg.voltage_battery * 1e-3 if msg.voltage_battery != 0xFFFF else math.nan,
                          msg.current_battery * 1e-2 if msg.current_battery >= 0 else math.nan,
                          int(msg.battery_remaining), now_s)
        self.battery = ev
        return [ev]

    def _on_param_value(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        events: list[Event] = list(self.params.receive(msg, now_s))
        self._poll_params(now_s, events)  # the next write of a queue, or a resend
        return events
