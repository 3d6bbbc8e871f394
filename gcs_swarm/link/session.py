"""The sans-IO MAVLink session with one vehicle (h11 style).

``VehicleSession`` turns the vehicle's bytes into typed events and our commands into bytes.
It opens no socket and reads no clock: every call takes ``now_s`` (ground-station time [s]),
and every byte it wants sent waits in :meth:`VehicleSession.data_to_send` for the I/O layer.

    session = VehicleSession(sysid=1)
    events = session.receive_data(datagram, now_s)      # bytes in -> events
    arm = session.arm(now_s)                            # command -> bytes queued
    link.send(b"".join(session.data_to_send()))
    events += session.poll(now_s)                       # retries; CommandFinished on give-up

It knows both autopilot families: ArduPilot and PX4 differ in mode numbers and in the
meaning of MAV_CMD_NAV_TAKEOFF's altitude, and the session hides both.

Over 500 lines because one vehicle's whole protocol is one state machine: heartbeat and mode,
clock sync, origin, commands with retries, parameters, streams; split, its handlers would share
its state across modules.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20.ardupilotmega import MAVLink_message

from ..errors import CommandError
from .clock import VehicleClock
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, PeerCodec, mavlink2
from .commands import CommandTracker, PendingCommand, command_name, result_name
from .events import (
    AutopilotVersion,
    CommandAck,
    CommandFinished,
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
from .modes import AutopilotKind, ModeCommand, autopilot_kind, decode_mode, encode_mode
from .ordering import PositionGate
from .params import ParamOp, ParamProtocol

__all__ = ["VehicleSession", "gcs_heartbeat"]

m2 = mavlink2
_ARMED = m2.MAV_MODE_FLAG_SAFETY_ARMED
_FORCE_ARM_MAGIC = 21196.0  # ArduPilot and PX4: param2 = 21196 skips the pre-arm checks
_TIMESYNC_PENDING_MAX = 16
_ROUND_TRIPS_KEPT = 32


def gcs_heartbeat(codec: PeerCodec) -> bytes:
    """Our HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID): vehicles need it to accept a GCS."""
    msg = codec.codec.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0,
                                       m2.MAV_STATE_ACTIVE)
    return codec.pack(msg)


class VehicleSession:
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
        self.sysid = sysid
        self.compid = compid
        self.name = name or f"sys{sysid}"
        self.gcs_system = gcs_system
        self.codec = codec or PeerCodec(gcs_system, gcs_component)
        self.commands = CommandTracker(timeout_s=command_timeout_s, max_attempts=command_attempts,
                                       backoff=command_backoff)
        # parameter reads and writes (gcs_swarm.link.params), retried like the commands
        self.params = ParamProtocol(self.codec, target_system=sysid, target_component=compid,
                                    timeout_s=command_timeout_s, max_attempts=max(5, command_attempts))
        self.clock = VehicleClock()
        self.gate = PositionGate(1)
        self.gate_row = 0
        self.autopilot: AutopilotKind | None = None
        self.heartbeat: Heartbeat | None = None
        self._local_position: LocalPosition | None = None
        # the newest LOCAL_POSITION_NED as (time_boot_ms, x, y, z, vx, vy, vz, rx_time_s), made
        # into a LocalPosition only when read (the fleet's batch stores 20+ a second per vehicle)
        self._lpn_raw: tuple[Any, ...] | None = None
        self.global_position: GlobalPosition | None = None
        self.origin: GpsGlobalOrigin | None = None
        self.home: HomePosition | None = None
        self.version: AutopilotVersion | None = None
        self.last_statustext: StatusText | None = None
        self.ignored_messages = 0  # from other systems/components, or other GCSs' ACKs
        self.invalid_messages = 0  # well framed, impossible values (an origin off the globe): ignored
        self._outbox: list[bytes] = []
        self._timesync_sent: dict[int, float] = {}
        #: the latest TIMESYNC round trips [s, ground-station time], oldest first
        self.round_trips_s: deque[float] = deque(maxlen=_ROUND_TRIPS_KEPT)
        self._origin_retry_s = math.inf
        self._origin_period_s = 2.0
        self._want_origin = False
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
        }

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
            self.params.bytewise = kind is AutopilotKind.PX4  # PX4 copies an int's bytes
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
        ev = GlobalPosition(msg.time_boot_ms, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                            msg.relative_alt * 1e-3, (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01), now_s)
        events: list[Event] = []
        self._stamp(msg.time_boot_ms, now_s, events)
        self.global_position = ev
        events.append(ev)
        return events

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
        ev = StatusText(msg.severity, text.rstrip("\x00"), now_s)
        if msg.severity <= m2.MAV_SEVERITY_WARNING:
            self.last_statustext = ev  # what explains a refusal ("Arm: Need Position Estimate")
        return [ev]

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

    def _finished(self, pending: PendingCommand, now_s: float) -> CommandFinished:
        st = self.last_statustext
        text = st.text if st is not None and st.rx_time_s >= pending.started_s else ""
        return CommandFinished(pending.token, pending.command, pending.name, pending.result or "",
                               pending.attempts, text, now_s)

    def _on_param_value(self, msg: MAVLink_message, now_s: float) -> list[Event]:
        events: list[Event] = list(self.params.receive(msg, now_s))
        self._poll_params(now_s, events)  # the next write of a queue, or a resend
        return events

    def _poll_params(self, now_s: float, events: list[Event]) -> None:
        frames, failed = self.params.poll(now_s)
        self._outbox += frames
        events += failed

    # ------------------------------------------------------------------ time passes
    def poll(self, now_s: float) -> list[Event]:
        """Resend unanswered commands and parameter requests, give up on exhausted ones,
        re-request a missing origin."""
        if now_s < self._origin_retry_s and not self.commands.busy and not self.params.busy:
            return []  # the usual case in flight, for every vehicle at every poll
        events: list[Event] = []
        self._flush_commands(now_s, events)
        if self.params.busy:
            self._poll_params(now_s, events)
        if now_s >= self._origin_retry_s:
            self._origin_retry_s = now_s + self._origin_period_s
            self.request_message(m2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, now_s)
            self._flush_commands(now_s, events)
        return events

    def withdraw(self, op: PendingCommand | ParamOp) -> bool:
        """Stop retrying a command or parameter operation whose waiter gave up (a cancelled
        task: the fleet's start-up failed elsewhere). It raises no event; the next one queued
        behind it goes out at the next :meth:`poll`. False if it had already finished."""
        return self.params.cancel(op) if isinstance(op, ParamOp) else self.commands.cancel(op)

    def _flush_commands(self, now_s: float, events: list[Event]) -> None:
        send, failed = self.commands.due(now_s)
        for pending in send:
            p = pending.params
            msg = self.codec.codec.command_long_encode(self.sysid, self.compid, pending.command,
                                                       pending.attempts - 1, *p)
            self._outbox.append(self.codec.pack(msg))
        for pending in failed:
            events.append(self._finished(pending, now_s))

    @property
    def has_data_to_send(self) -> bool:
        """True when :meth:`data_to_send` would return frames."""
        return bool(self._outbox)

    def data_to_send(self) -> list[bytes]:
        """Take the frames waiting to go to the vehicle (each a complete MAVLink frame)."""
        out, self._outbox = self._outbox, []
        return out

    # ------------------------------------------------------------------ commands -> bytes
    def command_long(self, command: int, params: tuple[float, ...], now_s: float) -> PendingCommand:
        """Track and queue a COMMAND_LONG; its end arrives as a :class:`CommandFinished` event."""
        pending = self.commands.start(command, params)
        pending.started_s = now_s
        self._flush_commands(now_s, [])
        return pending

    def arm(self, now_s: float, *, force: bool = False) -> PendingCommand:
        """MAV_CMD_COMPONENT_ARM_DISARM(1). ``force`` skips pre-arm checks (never in flight)."""
        return self.command_long(m2.MAV_CMD_COMPONENT_ARM_DISARM,
                                 (1.0, _FORCE_ARM_MAGIC if force else 0.0), now_s)

    def disarm(self, now_s: float, *, force: bool = False) -> PendingCommand:
        """MAV_CMD_COMPONENT_ARM_DISARM(0). ``force`` disarms even in flight (motors stop!)."""
        return self.command_long(m2.MAV_CMD_COMPONENT_ARM_DISARM,
                                 (0.0, _FORCE_ARM_MAGIC if force else 0.0), now_s)

    def mode_spec(self, mode: str) -> ModeCommand:
        """The autopilot-specific encoding of ``mode`` (needs a HEARTBEAT first)."""
        if self.autopilot is None:
            raise CommandError(self.name, "MAV_CMD_DO_SET_MODE", "NO_HEARTBEAT",
                               f"cannot set mode {mode!r} before the vehicle's autopilot is known")
        return encode_mode(self.autopilot, mode)

    def set_mode(self, mode: str, now_s: float) -> tuple[PendingCommand, ModeCommand]:
        """MAV_CMD_DO_SET_MODE for ``mode`` ("GUIDED", "OFFBOARD", "HOLD", "LAND", ...).

        An ACK is not proof: confirm with ``heartbeat.custom_mode == spec.custom_mode``.
        """
        spec = self.mode_spec(mode)
        return self.command_long(m2.MAV_CMD_DO_SET_MODE, spec.params, now_s), spec

    def takeoff(self, alt_m: float, now_s: float) -> PendingCommand:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` [m above home].

        ArduPilot takes the altitude relative to home; PX4 takes it above mean sea level, so
        for PX4 home's altitude (HOME_POSITION, else GLOBAL_POSITION_INT) is added.
        """
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise CommandError(self.name, "MAV_CMD_NAV_TAKEOFF", "BAD_PARAM",
                               f"alt_m must be > 0, got {alt_m}")
        param7 = float(alt_m)
        if self.autopilot is AutopilotKind.PX4:
            if self.home is not None:
                param7 += self.home.alt_m
            elif self.global_position is not None:
                gp = self.global_position
                param7 += gp.alt_m - gp.relative_alt_m
            else:
                raise CommandError(self.name, "MAV_CMD_NAV_TAKEOFF", "NO_HOME",
                                   "PX4 needs an AMSL altitude: no HOME_POSITION or "
                                   "GLOBAL_POSITION_INT received yet")
        nan = math.nan if self.autopilot is AutopilotKind.PX4 else 0.0
        return self.command_long(m2.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, nan, nan, nan, param7), now_s)

    def land(self, now_s: float) -> PendingCommand:
        """MAV_CMD_NAV_LAND here (lat/lon 0 on ArduPilot, NaN on PX4: both mean "current")."""
        nan = math.nan if self.autopilot is AutopilotKind.PX4 else 0.0
        return self.command_long(m2.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan), now_s)

    def return_to_launch(self, now_s: float) -> PendingCommand:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return self.command_long(m2.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), now_s)

    def read_param(self, name: str, now_s: float) -> ParamOp:
        """PARAM_REQUEST_READ ``name``; its end arrives as a ParamFinished event."""
        op, frames = self.params.read(name, now_s)
        self._outbox += frames
        return op

    def set_param(self, name: str, value: float, now_s: float, *, param_type: int | None = None) -> ParamOp:
        """PARAM_SET ``name`` = ``value`` (type: the last PARAM_VALUE's, see
        :meth:`ParamProtocol.set`); confirmed by the echo, as a ParamFinished event."""
        op, frames = self.params.set(name, value, now_s, param_type=param_type)
        self._outbox += frames
        return op

    def set_message_interval(self, msg_id: int, rate_hz: float, now_s: float) -> PendingCommand:
        """MAV_CMD_SET_MESSAGE_INTERVAL: stream ``msg_id`` at ``rate_hz`` (0 stops it)."""
        interval_us = -1.0 if rate_hz == 0 else 1e6 / rate_hz
        if rate_hz < 0 or not math.isfinite(interval_us):
            raise CommandError(self.name, "MAV_CMD_SET_MESSAGE_INTERVAL", "BAD_PARAM",
                               f"rate_hz must be >= 0, got {rate_hz}")
        return self.command_long(m2.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval_us), now_s)

    def request_message(self, msg_id: int, now_s: float) -> PendingCommand:
        """MAV_CMD_REQUEST_MESSAGE: send ``msg_id`` once."""
        return self.command_long(m2.MAV_CMD_REQUEST_MESSAGE, (float(msg_id),), now_s)

    def request_telemetry(self, rate_hz: float, now_s: float, *, attitude: bool = False,
                          global_rate_hz: float | None = None,
                          system_time_hz: float = 2.0) -> list[PendingCommand]:
        """Ask for what the swarm controller needs.

        LOCAL_POSITION_NED at ``rate_hz`` (the controller flies on it), GLOBAL_POSITION_INT at
        ``global_rate_hz`` (default ``min(rate_hz, 5)``: monitoring and PX4's take-off
        altitude; at full rate it would double the downlink a big fleet parses), SYSTEM_TIME at
        ``system_time_hz`` (clock sync), ATTITUDE at ``rate_hz`` optionally; GPS_GLOBAL_ORIGIN,
        HOME_POSITION and AUTOPILOT_VERSION once each. The origin only exists once the EKF has
        a position (~40 s after boot on ArduPilot), so it is asked for again every 2 s until
        it arrives.
        """
        g_hz = min(rate_hz, 5.0) if global_rate_hz is None else global_rate_hz
        out = [self.set_message_interval(m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate_hz, now_s),
               self.set_message_interval(m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, g_hz, now_s),
               self.set_message_interval(m2.MAVLINK_MSG_ID_SYSTEM_TIME, system_time_hz, now_s)]
        if attitude:
            out.append(self.set_message_interval(m2.MAVLINK_MSG_ID_ATTITUDE, rate_hz, now_s))
        out += [self.request_message(m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_s),
                self.request_message(m2.MAVLINK_MSG_ID_HOME_POSITION, now_s)]
        self._want_origin = True
        if self.origin is None:
            out.append(self.request_message(m2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, now_s))
            self._origin_retry_s = now_s + self._origin_period_s
        return out

    def setup_signing(self, secret_key: bytes, initial_timestamp: int,
                      signers: Sequence[Any] | None = None) -> None:
        """Queue SETUP_SIGNING: the vehicle signs with ``secret_key`` from now on (32 zero bytes
        with timestamp 0: signing off). ArduPilot does not answer it; see it took the key in
        HEARTBEATs that verify (:mod:`gcs_swarm.link.provision`). ``signers``: one copy signed
        by each (None in it: one unsigned), instead of the codec's own signer; a vehicle whose
        key is about to change takes the copy signed with the key it has."""
        msg = self.codec.codec.setup_signing_encode(self.sysid, self.compid, list(secret_key),
                                                     int(initial_timestamp))
        if signers is None:
            self._outbox.append(self.codec.pack(msg))
            return
        own = self.codec.signer
        try:
            for signer in signers:
                self.codec.signer = signer
                self._outbox.append(self.codec.pack(msg))
        finally:
            self.codec.signer = own

    def timesync(self, now_s: float) -> None:
        """Queue a TIMESYNC request; its reply feeds :attr:`clock`."""
        ts1 = int(now_s * 1e9)
        if len(self._timesync_sent) >= _TIMESYNC_PENDING_MAX:
            self._timesync_sent.pop(next(iter(self._timesync_sent)))
        self._timesync_sent[ts1] = now_s
        self._outbox.append(self.codec.pack(self.codec.codec.timesync_encode(0, ts1)))

    # ------------------------------------------------------------------ setpoints
    def vehicle_time_ms(self, now_s: float) -> int:
        """The vehicle's ``time_boot_ms`` now, estimated (0 before any timestamp arrived)."""
        t = self.clock.vehicle_time_s(now_s)
        return int(t * 1000.0) & 0xFFFFFFFF if math.isfinite(t) else 0

    # ------------------------------------------------------------------ results
    def command_error(self, finished: CommandFinished) -> CommandError:
        """The :class:`CommandError` that a failed :class:`CommandFinished` stands for."""
        return CommandError(self.name, finished.command_name, finished.result,
                            f"after {finished.attempts} attempt(s)"
                            + (f"; vehicle said {finished.statustext!r}" if finished.statustext else ""))
