"""A vehicle session's sending half: what it queues for its vehicle, and when it resends.

:class:`SessionOutbox` is the half of :class:`~.session.VehicleSession` that turns our
requests into frames (h11's ``send(event) -> bytes``): tracked commands with their retries
(:class:`~.commands.CommandTracker`), parameter reads and writes (:class:`~.params.ParamProtocol`),
stream requests, SETUP_SIGNING and TIMESYNC, all waiting in :meth:`~SessionOutbox.data_to_send`
for the I/O layer; :meth:`~SessionOutbox.poll` resends what is due as time passes. The other
half, bytes in -> events, is :mod:`.session`'s, and shares the state declared here.

It knows both autopilot families: ArduPilot and PX4 differ in mode numbers and in the meaning
of MAV_CMD_NAV_TAKEOFF's altitude, and the session hides both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from ..autopilots import PROFILES, AutopilotProfile
from ..errors import CommandError
from .clock import VehicleClock
from .codec import PeerCodec, mavlink2
from .commands import CommandTracker, PendingCommand
from .events import (
    CommandFinished,
    Event,
    GlobalPosition,
    GpsGlobalOrigin,
    HomePosition,
    StatusText,
)
from .mission_transfer import MissionTransfer
from .modes import AutopilotKind, ModeCommand, encode_mode
from .params import ParamOp, ParamProtocol

__all__ = ["SessionOutbox"]

m2 = mavlink2
_FORCE_ARM_MAGIC = 21196.0  # ArduPilot and PX4: param2 = 21196 skips the pre-arm checks
_TIMESYNC_PENDING_MAX = 16


class SessionOutbox:
    """The frames one session queues for its vehicle, and their retries (see the module).

    Parameters
    ----------
    sysid, compid : int
        The vehicle's ids (the target of every command).
    codec : PeerCodec
        Frames what is queued (our ids, sequence numbers, a signer).
    command_timeout_s, command_attempts, command_backoff : float, int, float
        ACK timeout of the first attempt, attempts before a command fails with ``"TIMEOUT"``,
        and the factor each retry's timeout grows by.
    """

    # what the receiving half keeps up to date (VehicleSession)
    name: str
    clock: VehicleClock
    autopilot: AutopilotKind | None
    origin: GpsGlobalOrigin | None
    home: HomePosition | None
    last_statustext: StatusText | None

    @property
    def global_position(self) -> GlobalPosition | None:
        """The newest GLOBAL_POSITION_INT (the receiving half keeps it)."""
        raise NotImplementedError

    def __init__(self, sysid: int, compid: int, codec: PeerCodec, *, command_timeout_s: float,
                 command_attempts: int, command_backoff: float) -> None:
        self.sysid = sysid
        self.compid = compid
        self.codec = codec
        self.commands = CommandTracker(timeout_s=command_timeout_s, max_attempts=command_attempts,
                                       backoff=command_backoff)
        # parameter reads and writes (gcs_swarm.link.params), retried like the commands
        self.params = ParamProtocol(codec, target_system=sysid, target_component=compid,
                                    timeout_s=command_timeout_s, max_attempts=max(5, command_attempts))
        # mission / fence uploads and downloads (gcs_swarm.link.mission_transfer)
        self.missions = MissionTransfer(codec, target_system=sysid, target_component=compid,
                                        timeout_s=command_timeout_s, max_attempts=max(10, command_attempts))
        self._outbox: list[bytes] = []
        self._timesync_sent: dict[int, float] = {}
        self._origin_retry_s = math.inf
        self._origin_period_s = 2.0
        self._want_origin = False

    # ------------------------------------------------------------------ time passes
    def poll(self, now_s: float) -> list[Event]:
        """Resend unanswered commands and parameter requests, give up on exhausted ones,
        re-request a missing origin."""
        if now_s < self._origin_retry_s and not self.commands.busy and not self.params.busy \
                and not self.missions.busy:
            return []  # the usual case in flight, for every vehicle at every poll
        events: list[Event] = []
        if self.missions.busy:
            self._outbox += self.missions.poll(now_s)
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

    def queue_frames(self, frames: list[bytes]) -> None:
        """Queue frames made elsewhere for this vehicle (a mission transfer's first frame)."""
        self._outbox += frames

    def data_to_send(self) -> list[bytes]:
        """Take the frames waiting to go to the vehicle (each a complete MAVLink frame)."""
        out, self._outbox = self._outbox, []
        return out

    def _finished(self, pending: PendingCommand, now_s: float) -> CommandFinished:
        st = self.last_statustext
        text = st.text if st is not None and st.rx_time_s >= pending.started_s else ""
        return CommandFinished(pending.token, pending.command, pending.name, pending.result or "",
                               pending.attempts, text, now_s)

    def _poll_params(self, now_s: float, events: list[Event]) -> None:
        frames, failed = self.params.poll(now_s)
        self._outbox += frames
        events += failed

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

    def _profile(self) -> AutopilotProfile | None:
        """The autopilot's profile (None before its HEARTBEAT, or for one without a profile)."""
        return PROFILES.get(self.autopilot) if self.autopilot is not None else None

    def _unset(self) -> float:
        """What an unused position parameter of a COMMAND_LONG carries for "current" (0 when
        the autopilot has no profile)."""
        profile = self._profile()
        return profile.command_unset if profile is not None else 0.0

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
        profile = self._profile()
        if profile is not None and profile.takeoff_alt_amsl:
            if self.home is not None:
                param7 += self.home.alt_m
            elif self.global_position is not None:
                gp = self.global_position
                param7 += gp.alt_m - gp.relative_alt_m
            else:
                raise CommandError(self.name, "MAV_CMD_NAV_TAKEOFF", "NO_HOME",
                                   f"{profile.name} needs an AMSL altitude: no HOME_POSITION or "
                                   "GLOBAL_POSITION_INT received yet")
        nan = self._unset()
        return self.command_long(m2.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, nan, nan, nan, param7), now_s)

    def land(self, now_s: float) -> PendingCommand:
        """MAV_CMD_NAV_LAND here (lat/lon 0 on ArduPilot, NaN on PX4: both mean "current")."""
        nan = self._unset()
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
