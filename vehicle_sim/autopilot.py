"""One simulated autopilot: a sans-IO MAVLink state machine over a shared fleet state.

:class:`Autopilot` takes datagrams with the time they arrived and returns the bytes to send back
(:meth:`Autopilot.receive`), and produces its streams, status texts and failsafe actions when
asked (:meth:`Autopilot.step`). It never touches a socket or a clock: the caller passes the sim
time, and ``FleetState.wake_s[index]`` tells the caller when the next :meth:`~Autopilot.step`
is needed, so a fleet of thousands only calls the autopilots that have something to do.

The vehicle's physics live in :class:`~vehicle_sim.state.FleetState` (vectorised); the
autopilot only writes its setpoints there. It is built in floors, one concern each, every one
on those below: its state and shared moves (:mod:`vehicle_sim.autopilot_base`), the setpoints
(:mod:`vehicle_sim.setpoints`), modes and failsafes (:mod:`vehicle_sim.flight`), the telemetry
(:mod:`vehicle_sim.telemetry`), the commands (:mod:`vehicle_sim.commands`); this module is the
top: which handler takes which message, bytes in and out, and the parameter and mission
protocols.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire import scan_fields
from gcs_swarm.wire.hot import SET_POSITION_TARGET_LOCAL_NED as _SP
from gcs_swarm.wire.signing import sign_stream

from .autopilot_base import PREARM_PERIOD_S, AutopilotConfig
from .codec import PeerParser
from .commands import CommandHandling
from .modes import Flavour
from .state import FleetState

__all__ = ["Autopilot", "AutopilotConfig"]

_MAX_PEERS = 16
_SP_MSGID = _SP.msgid.to_bytes(3, "little")
_SP_LAYOUTS = {_SP.msgid: _SP}


class Autopilot(CommandHandling):
    """The sans-IO MAVLink side of simulated vehicle ``index``.

    Parameters
    ----------
    index : int
        Row of this vehicle in ``state``.
    sysid : int
        Its MAVLink system id (1..255); component id is 1.
    flavour : Flavour
        ArduCopter or PX4 conventions.
    state : FleetState
        The fleet's physics and setpoint arrays.
    uid : int
        AUTOPILOT_VERSION ``uid`` (unique per vehicle).
    config : AutopilotConfig, optional
    unix_at_boot_s : float
        Unix time [s] at sim time 0 (SYSTEM_TIME.time_unix_usec).
    phase_s : float
        Offset of this vehicle's stream schedule [s].
    signing_key : bytes, optional
        Start with MAVLink 2 signing on, with this 32-byte key (as if provisioned with
        SETUP_SIGNING before boot; see :mod:`vehicle_sim.signing`).
    """

    def __init__(self, index: int, sysid: int, flavour: Flavour, state: FleetState, *, uid: int,
                 config: AutopilotConfig | None = None, unix_at_boot_s: float = 0.0,
                 phase_s: float = 0.0, signing_key: bytes | None = None) -> None:
        super().__init__(index, sysid, flavour, state, uid=uid, config=config, unix_at_boot_s=unix_at_boot_s,
                         phase_s=phase_s, signing_key=signing_key)
        self._parsers: dict[Hashable, PeerParser] = {}
        self._missions: dict[int, list[mav.MAVLink_mission_item_int_message]] = {}
        self._upload: tuple[int, int, list[Any]] | None = None  # (mission_type, count, items)
        self._handlers: dict[str, Callable[[Any, float], bytes]] = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_sp_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_sp_global,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_CLEAR_ALL": self._on_mission_clear,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "AUTOPILOT_VERSION_REQUEST": self._on_version_request,
            "HEARTBEAT": self._on_heartbeat,
            "SETUP_SIGNING": self._on_setup_signing,
        }

    # ---- input ---------------------------------------------------------------------------

    def receive(self, data: bytes, now_s: float, peer: Hashable = None) -> bytes:
        """Handle one datagram from ``peer`` arriving at sim time ``now_s``.

        Returns the bytes to send back to ``peer`` (acks, parameter values, ...; may be empty;
        signed while signing is on). Bad input is counted in :attr:`counters` and otherwise ignored.
        """
        out = self._receive(data, now_s, peer)
        if out and self.signing.active:
            return sign_stream(out, self.signing.signer)
        return out

    def _receive(self, data: bytes, now_s: float, peer: Hashable) -> bytes:
        signed = self.signing.active
        if signed:
            # only what the key verifies is taken: the setpoints as unsigned twins for the
            # fast path below, the rest frame by frame through the parser's admit
            twins, off = self.signing.strip(data, _SP_LAYOUTS)
            if off:
                for f in scan_fields(twins, _SP)[0]:
                    self._fast_setpoint(f, now_s)
                if off == len(data):
                    return b""
                data = data[off:]
        elif data[:1] == b"\xfd" and data[7:10] == _SP_MSGID:
            # the ground station's setpoint stream: its setpoints skip pymavlink and the handler
            # table (same outcome, see _fast_setpoint); what follows them in the datagram (the
            # HEARTBEAT that rides along) goes the general way
            frames, off = scan_fields(data, _SP)
            if frames:
                for f in frames:
                    self._fast_setpoint(f, now_s)
                if off == len(data):
                    return b""
                data = data[off:]
        return self.receive_general(data, now_s, peer)

    def receive_general(self, data: bytes, now_s: float, peer: Hashable = None) -> bytes:
        """:meth:`receive`'s general twin: every frame through the peer's parser and the handler
        table, the ground station's setpoints too (the reference its fast path must agree with,
        ``tests/test_fuzz_receive.py``)."""
        parser = self._parsers.get(peer)
        if parser is None:
            if len(self._parsers) >= _MAX_PEERS:
                self._parsers.pop(next(iter(self._parsers)))
            parser = self._parsers[peer] = PeerParser(self.counters, self.signing.admit)
        out = bytearray()
        for msg in parser.feed(data):
            handler = self._handlers.get(msg.get_type())
            if handler is not None:
                out += self._handle(msg.get_type(), getattr(msg, "target_system", 0), handler, msg, now_s)
        return bytes(out)

    # ---- periodic work ---------------------------------------------------------------------

    def step(self, now_s: float) -> bytes:
        """Do what is due at sim time ``now_s``; return the bytes to send to every peer (signed
        while signing is on)."""
        out = self._step(now_s)
        if out and self.signing.active:
            return sign_stream(out, self.signing.signer)
        return out

    def _step(self, now_s: float) -> bytes:
        out = bytearray()
        if self._boot_lines:
            out += self._boot_lines.pop(0)
        if not self.booted and now_s >= self.config.boot_s:
            self.booted = True
            if self._mode_set_in_boot and self.mode.name != "STABILIZE":
                self.mode = self.flavour.mode("STABILIZE")  # the real one does this too
            self._text(mav.MAV_SEVERITY_INFO, "ArduPilot Ready")
        if not self.ekf_ready and self.booted and now_s < self.ekf_at_s \
                and now_s - self._prearm_said_s >= PREARM_PERIOD_S:
            # ArduCopter's AP_Arming::update says a failing check every 30 s; PX4's
            # commander its health report
            self._prearm_said_s = now_s
            self._text(mav.MAV_SEVERITY_CRITICAL, "Preflight Fail: No position estimate" if self.px4
                       else "PreArm: Need Position Estimate")
        if not self.ekf_ready and now_s >= self.ekf_at_s:
            self.ekf_ready = True
            self._text(mav.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS" if not self.px4 else "home set")
            self._outbox.append(self._gps_global_origin(now_s))
            self._outbox.append(self._home_position(now_s))
        if self.armed:
            self._poll(now_s)
        if self._outbox:
            for b in self._outbox:
                out += b
            self._outbox.clear()
        due = self.schedule.due(now_s)
        if due:
            snap = self.state.snapshot_of(now_s, self.index)
            for mid in due:
                b = self._telemetry(mid, now_s, snap)
                if b:
                    out += b
        self._wake(now_s)
        return bytes(out)

    # ---- signing ------------------------------------------------------------------------------

    def _on_setup_signing(self, m: Any, now_s: float) -> bytes:
        # GCS_Signing.cpp handle_setup_signing: store, in force at once, no reply
        self.signing.setup(bytes(m.secret_key), int(m.initial_timestamp))
        return b""

    # ---- parameters -------------------------------------------------------------------------

    def _param_value(self, idx: int) -> bytes:
        p = self.params.params[idx]
        msg = self._mav.param_value_encode(p.name.encode(), self.params.wire_value(p), p.type,
                                           len(self.params), idx)
        return self.encoder.encode(msg)

    def _on_param_list(self, m: Any, now_s: float) -> bytes:
        return b"".join(self._param_value(k) for k in range(len(self.params)))

    def _on_param_read(self, m: Any, now_s: float) -> bytes:
        idx = m.param_index
        if idx < 0:
            found = self.params.index(_name(m.param_id))
            if found is None:
                return b""
            idx = found
        return self._param_value(idx) if 0 <= idx < len(self.params) else b""

    def _on_param_set(self, m: Any, now_s: float) -> bytes:
        name = _name(m.param_id)
        p = self.params.set(name, m.param_value)
        if p is None:
            return b""
        self._apply_params()
        idx = self.params.index(name)
        assert idx is not None
        return self._param_value(idx)

    # ---- missions ---------------------------------------------------------------------------

    def _mission_ack(self, m: Any, result: int, mission_type: int) -> bytes:
        return self.encoder.encode(self._mav.mission_ack_encode(
            m.get_srcSystem(), m.get_srcComponent(), result, mission_type))

    def _on_mission_list(self, m: Any, now_s: float) -> bytes:
        items = self._missions.get(m.mission_type, [])
        return self.encoder.encode(self._mav.mission_count_encode(
            m.get_srcSystem(), m.get_srcComponent(), len(items), m.mission_type))

    def _on_mission_request(self, m: Any, now_s: float) -> bytes:
        items = self._missions.get(m.mission_type, [])
        if not 0 <= m.seq < len(items):
            return self._mission_ack(m, mav.MAV_MISSION_INVALID_SEQUENCE, m.mission_type)
        it = items[m.seq]
        return self.encoder.encode(self._mav.mission_item_int_encode(
            m.get_srcSystem(), m.get_srcComponent(), it.seq, it.frame, it.command, it.current,
            it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
            m.mission_type))

    def _on_mission_count(self, m: Any, now_s: float) -> bytes:
        if m.count == 0:
            self._missions[m.mission_type] = []
            self._upload = None
            return self._mission_ack(m, mav.MAV_MISSION_ACCEPTED, m.mission_type)
        self._upload = (m.mission_type, m.count, [])
        return self.encoder.encode(self._mav.mission_request_int_encode(
            m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type))

    def _on_mission_item(self, m: Any, now_s: float) -> bytes:
        up = self._upload
        if up is None or m.mission_type != up[0]:
            return b""
        mtype, count, items = up
        if m.seq != len(items):
            return b""  # a duplicate or out of order item: the next request repeats
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            x, y = round(m.x * 1e7), round(m.y * 1e7)
        items.append(mav.MAVLink_mission_item_int_message(
            0, 0, m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
            m.param3, m.param4, int(x), int(y), m.z, mtype))
        if len(items) == count:
            self._missions[mtype] = items
            self._upload = None
            return self._mission_ack(m, mav.MAV_MISSION_ACCEPTED, mtype)
        return self.encoder.encode(self._mav.mission_request_int_encode(
            m.get_srcSystem(), m.get_srcComponent(), len(items), mtype))

    def _on_mission_clear(self, m: Any, now_s: float) -> bytes:
        self._missions[m.mission_type] = []
        return self._mission_ack(m, mav.MAV_MISSION_ACCEPTED, m.mission_type)

    def _on_mission_set_current(self, m: Any, now_s: float) -> bytes:
        total = len(self._missions.get(mav.MAV_MISSION_TYPE_MISSION, []))
        return self.encoder.encode(self._mav.mission_current_encode(m.seq, total))



def _name(param_id: Any) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return str(param_id).rstrip("\0")
