"""One simulated autopilot: a sans-IO MAVLink state machine over a shared fleet state.

:class:`Autopilot` takes datagrams with the time they arrived and returns the bytes to send back
(:meth:`Autopilot.receive`), and produces its streams, status texts and failsafe actions when
asked (:meth:`Autopilot.step`). It never touches a socket or a clock: the caller passes the sim
time, and ``FleetState.wake_s[index]`` tells the caller when the next :meth:`~Autopilot.step`
is needed, so a fleet of thousands only calls the autopilots that have something to do.

The vehicle's physics live in :class:`~vehicle_sim.state.FleetState` (vectorised); the
autopilot only writes its setpoints there.

Over 500 lines because it is one autopilot's whole MAVLink side (modes, arming, commands,
parameters, missions, streams, failsafes) for two flavours, as one state machine.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire import FrameEncoder, layout, scan_fields
from gcs_swarm.wire.hot import SET_POSITION_TARGET_LOCAL_NED as _SP
from gcs_swarm.wire.signing import sign_stream

from .codec import BadInputCounters, PeerParser
from .failsafe import (
    LAND_PAUSE_S,
    GcsWatch,
    ardupilot_gcs_action,
    px4_gcs_action,
    px4_offboard_loss_action,
)
from .modes import Behaviour, Flavour, ModeSpec
from .params import ParamStore, default_params
from .signing import VehicleSigning
from .state import FleetState, Snapshot
from .streams import (
    ARDUPILOT_DEFAULT_RATES_HZ,
    ARDUPILOT_STREAM_GROUPS,
    PX4_DEFAULT_RATES_HZ,
    STREAMABLE,
    StreamSchedule,
)

__all__ = ["Autopilot", "AutopilotConfig"]

_log = logging.getLogger(__name__)

_ACCEPTED = mav.MAV_RESULT_ACCEPTED
_FAILED = mav.MAV_RESULT_FAILED
_DENIED = mav.MAV_RESULT_DENIED
_UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
_TEMP_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED

_POS_BITS, _VEL_BITS, _ACC_BITS = 0x007, 0x038, 0x1C0
_FORCE = mav.POSITION_TARGET_TYPEMASK_FORCE_SET
_MAX_PEERS = 16
_POLL_S = 0.1  # how often an armed autopilot checks its mode's progress [sim s]
_PX4_SP_GAP_S = 0.5  # setpoints slower than 2 Hz break a PX4 offboard stream
_PX4_SP_MIN_S = 1.0  # PX4 needs more than 1 s of setpoints before OFFBOARD
_SP_GROUPS = _POS_BITS | _VEL_BITS | _ACC_BITS | _FORCE
_ACC_ONLY = _POS_BITS | _VEL_BITS  # bits as set by an acceleration-only setpoint (0x0C3F & _SP_GROUPS)
_FRAME_LOCAL_NED = mav.MAV_FRAME_LOCAL_NED
_SP_MSGID = _SP.msgid.to_bytes(3, "little")
_SP_LAYOUTS = {_SP.msgid: _SP}
_SENSORS = 0x0021_802F  # gyro, accel, mag, baro, GPS, motors, AHRS
_FORCE_ARM, _FORCE_DISARM = 2989, 21196

_C = mav  # message classes
_HB, _LPN, _GPI, _ATT = (layout(n) for n in ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE"))


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """Start-up behaviour of a simulated autopilot (sim seconds).

    Attributes
    ----------
    ekf_delay_s : float
        Time from boot until the EKF has a position: LOCAL_POSITION_NED starts, home is set,
        arming is allowed (a real ArduCopter SITL takes ~42 s; short by default).
    boot_s : float
        Time until ArduPilot says "ArduPilot Ready" (and resets a mode set during boot to
        STABILIZE).
    boot_text : bool
        Send plain (non-MAVLink) boot text during boot, as a real ArduPilot console does.
    takeoff_alt_m : float
        Takeoff altitude when MAV_CMD_NAV_TAKEOFF gives none (NaN or 0) [m above home].
    """

    ekf_delay_s: float = 3.0
    boot_s: float = 1.0
    boot_text: bool = False
    takeoff_alt_m: float = 2.5


_BOOT_TEXT = (
    b"Init ArduCopter V4.6.0-dev (vehicle_sim)\r\n",
    b"Free RAM: 65535\r\n",
    b"FW Ver: 120\r\n",
    b"----------------------------------------\r\n",
    b"Starting sketch 'ArduCopter'\r\n",
    b"Init Gyro**\r\n",
)


class Autopilot:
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
        if not 1 <= sysid <= 255:
            raise ValueError(f"Autopilot: sysid must be 1..255, got {sysid}")
        self.index = index
        self.sysid = sysid
        self.compid = 1
        self.flavour = flavour
        self.state = state
        self.uid = uid
        self.config = config or AutopilotConfig()
        self.unix_at_boot_s = unix_at_boot_s
        self.px4 = flavour.mav_autopilot == mav.MAV_AUTOPILOT_PX4
        self.counters = BadInputCounters()
        self.internal_errors = 0
        self.signing = VehicleSigning(self.counters)
        if signing_key is not None:
            self.signing.setup(signing_key, 0)
        # frames are signed when they leave (receive / step), in the order they leave: a reply
        # framed before the COMMAND_ACK that goes first must not carry the older timestamp
        self.encoder = FrameEncoder(sysid, self.compid)
        self._mav = self.encoder.mav
        self._parsers: dict[Hashable, PeerParser] = {}
        self.params = ParamStore(default_params(flavour.name, sysid), bytewise=self.px4)
        self.schedule = StreamSchedule(PX4_DEFAULT_RATES_HZ if self.px4 else ARDUPILOT_DEFAULT_RATES_HZ,
                                       phase_s)
        self.mode: ModeSpec = flavour.mode(flavour.boot_mode)
        self.booted = self.px4 or self.config.boot_s <= 0
        self.ekf_ready = False
        self._mode_set_in_boot = False
        self._boot_lines = list(_BOOT_TEXT) if (self.config.boot_text and not self.px4) else []
        self._outbox: list[bytes] = []
        self._sp_last_s = -math.inf
        self._sp_first_s = -math.inf
        self._sp_times_out = False  # the current guided setpoint is subject to the timeout
        self._last_sp: tuple[Any, Any, Any] | None = None
        self._phase = 0  # progress inside TAKEOFF / RTL
        self._takeoff_alt_m = 0.0
        self._ground_since_s = 0.0
        self._armed_s = 0.0
        self._flight_s = 0.0
        self._missions: dict[int, list[mav.MAVLink_mission_item_int_message]] = {}
        self.gcs = GcsWatch()  # the ground station's HEARTBEATs, for the GCS-loss failsafe
        self._land_pause_s = -math.inf  # a failsafe Land descends from then on (ArduCopter)
        self._upload: tuple[int, int, list[Any]] | None = None  # (mission_type, count, items)
        self._apply_params()
        self.state.wake_s[index] = 0.0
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

    # ---- public state ------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        """Whether the motors are armed."""
        return bool(self.state.armed[self.index])

    def _set_armed(self, armed: bool, now_s: float) -> None:
        self.state.armed[self.index] = armed
        self._armed_s = now_s
        self._ground_since_s = now_s
        if armed:
            self.state.set_hold(self.index)
            self._wake(now_s)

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

    def _handle(self, name: str, target: int, handler: Callable[..., bytes | None], *args: Any) -> bytes:
        """``handler(*args)`` for a message of type ``name`` addressed to ``target``: another
        system's is counted and dropped, an absurd one counted as malformed, a bug logged."""
        if target not in (0, self.sysid):
            self.counters.other_sysid += 1
            return b""
        try:
            return handler(*args) or b""
        except (ValueError, OverflowError, struct.error):
            # a well-formed frame with absurd values (NaN ids, huge ints): ignore it
            self.counters.malformed += 1
        except Exception:
            # a simulator bug must not take the vehicle down: log it, keep flying
            self.internal_errors += 1
            if self.internal_errors == 1:
                _log.exception("vehicle %d: error handling %s", self.index, name)
        return b""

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
        if not self.ekf_ready and now_s >= self.config.ekf_delay_s:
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

    def _wake(self, now_s: float) -> None:
        """Tell the caller when the next step() is needed."""
        t = self.schedule.next_due_s()
        if self._boot_lines:
            t = min(t, now_s + 0.2)
        if not self.booted:
            t = min(t, self.config.boot_s)
        if not self.ekf_ready:
            t = min(t, self.config.ekf_delay_s)
        if self.armed:
            t = min(t, now_s + _POLL_S)
        self.state.wake_s[self.index] = t

    def _poll(self, now_s: float) -> None:
        """Progress of the current mode, failsafes and auto-disarm (armed only)."""
        st, i = self.state, self.index
        m = st.model
        on_ground = m.is_on_ground(i)
        b = self.mode.behaviour
        if not on_ground:
            self._flight_s += _POLL_S
        if self._gcs_failsafe(now_s, on_ground):
            return
        # guided failsafe
        if b is Behaviour.GUIDED and self._sp_last_s > -math.inf:
            if self.px4:
                if now_s - self._sp_last_s > self.params["COM_OF_LOSS_T"]:
                    act = px4_offboard_loss_action(self.params["COM_OBL_RC_ACT"], self.params["NAV_RCL_ACT"])
                    self._text(mav.MAV_SEVERITY_CRITICAL, act.text)
                    if act.disarm:
                        self._set_armed(False, now_s)
                    else:
                        assert act.mode is not None
                        self._enter(self.flavour.mode(act.mode), now_s)
                    return
            elif self._sp_times_out and now_s - self._sp_last_s > self.params["GUID_TIMEOUT"]:
                # ArduCopter: the last velocity/acceleration ran GUID_TIMEOUT; now its targets
                # are zeroed on the current path (mode_guided's *_control_run): it brakes at
                # WPNAV_ACCEL and holds where it stops
                self._sp_times_out = False
                st.set_brake(i)
        if b is Behaviour.TAKEOFF:
            if -m.pos_ned_m[i, 2] >= self._takeoff_alt_m - 0.1:
                self._enter(self.flavour.mode("HOLD"), now_s)
                return
        elif b is Behaviour.RTL:
            self._rtl_progress(now_s)
        elif b is Behaviour.LAND and self._land_pause_s > -math.inf and now_s >= self._land_pause_s:
            self._land_pause_s = -math.inf  # the failsafe's pause is over: descend
            self._land_targets()
        elif b is Behaviour.LAND and on_ground:
            delay = self.params["COM_DISARM_LAND"] if self.px4 else 0.0
            if now_s - self._ground_since_s >= delay:
                self._text(mav.MAV_SEVERITY_INFO, "Disarming" if not self.px4 else "Landing detected")
                self._set_armed(False, now_s)
                return
        if not on_ground:
            self._ground_since_s = now_s
        elif b is not Behaviour.LAND:
            climbing = st.use_pos[i, 2] and st.pos_sp[i, 2] < m.pos_ned_m[i, 2] - 0.05
            climbing |= bool(st.use_vel[i, 2] and st.vel_sp[i, 2] < 0) or bool(
                st.use_acc[i, 2] and st.acc_sp[i, 2] < 0)
            if climbing:
                self._ground_since_s = now_s
            delay = self.params["COM_DISARM_PRFLT"] if self.px4 else self.params["DISARM_DELAY"]
            if delay > 0 and now_s - self._ground_since_s >= delay:
                self._text(mav.MAV_SEVERITY_INFO, "Disarming: landed" if not self.px4 else
                           "Disarmed by auto preflight disarming")
                self._set_armed(False, now_s)

    def _gcs_failsafe(self, now_s: float, on_ground: bool) -> bool:
        """The GCS-loss failsafe (:mod:`vehicle_sim.failsafe`); True if it changed the mode."""
        pr = self.params
        timeout = pr["COM_DL_LOSS_T"] if self.px4 else pr["FS_GCS_TIMEOUT"]
        change = self.gcs.check(now_s, timeout)
        if change == "regained":
            self._text(mav.MAV_SEVERITY_INFO if self.px4 else mav.MAV_SEVERITY_WARNING,
                       "Data link regained" if self.px4 else "GCS Failsafe Cleared")
            return False
        if change != "lost":
            return False
        act = px4_gcs_action(pr["NAV_DLL_ACT"]) if self.px4 else ardupilot_gcs_action(pr["FS_GCS_ENABLE"])
        if act.mode is None and not act.disarm:
            if act.text:
                self._text(mav.MAV_SEVERITY_WARNING, act.text)
            return False
        if on_ground and not self.px4:
            # ArduCopter's should_disarm_on_failsafe(): landed, it disarms instead
            self._text(mav.MAV_SEVERITY_WARNING, "GCS Failsafe - Disarming")
            self._set_armed(False, now_s)
            return True
        self._text(mav.MAV_SEVERITY_CRITICAL if self.px4 else mav.MAV_SEVERITY_WARNING, act.text)
        if act.disarm:
            self._set_armed(False, now_s)
            return True
        assert act.mode is not None
        spec = self.flavour.mode(act.mode)
        if spec is not self.mode:
            self._enter(spec, now_s)
            if spec.behaviour is Behaviour.LAND and not self.px4:
                self._land_pause_s = now_s + LAND_PAUSE_S  # set_mode_land_with_pause
                self.state.set_hold(self.index)
        return True

    def _on_heartbeat(self, m: Any, now_s: float) -> bytes:
        # ArduCopter: HEARTBEATs from SYSID_MYGCS; PX4: from any MAV_TYPE_GCS
        if (m.type == mav.MAV_TYPE_GCS) if self.px4 else (m.get_srcSystem() == self.params["SYSID_MYGCS"]):
            self.gcs.heard(now_s)
        return b""

    def _rtl_progress(self, now_s: float) -> None:
        st, i = self.state, self.index
        pos = st.model.pos_ned_m[i]
        rtl_alt = self.params["RTL_RETURN_ALT"] if self.px4 else self.params["RTL_ALT"] / 100.0
        if self._phase == 0:  # climb
            alt = max(rtl_alt, -pos[2])
            self._takeoff_alt_m = alt
            st.set_targets(i, pos=(pos[0], pos[1], -alt))
            self._phase = 1
        elif self._phase == 1 and -pos[2] >= self._takeoff_alt_m - 0.2:
            st.set_targets(i, pos=(0.0, 0.0, -self._takeoff_alt_m))
            self._phase = 2
        elif (self._phase == 2 and math.hypot(pos[0], pos[1]) < 0.5
              and math.hypot(*st.model.vel_ned_mps[i, :2]) < 0.3):  # over home, and stopped
            self._land_targets()
            self._phase = 3
        elif self._phase == 3 and st.model.is_on_ground(i):
            self._text(mav.MAV_SEVERITY_INFO, "Disarming")
            self._set_armed(False, now_s)

    def _land_targets(self) -> None:
        st, i = self.state, self.index
        st.set_hold(i)
        speed = self.params["MPC_LAND_SPEED"] if self.px4 else self.params["LAND_SPEED"] / 100.0
        st.set_targets(i, pos=(st.pos_sp[i, 0], st.pos_sp[i, 1], math.nan),
                       vel=(math.nan, math.nan, speed))

    # ---- modes ------------------------------------------------------------------------------

    def _enter(self, spec: ModeSpec, now_s: float) -> None:
        st, i = self.state, self.index
        self.mode = spec
        self._phase = 0
        self._land_pause_s = -math.inf
        b = spec.behaviour
        self._sp_times_out = False
        if b is Behaviour.GUIDED:
            if self.px4 and self._last_sp is not None:
                pos, vel, acc = self._last_sp
                st.set_targets(i, pos=pos, vel=vel, acc=acc)
            else:
                st.set_hold(i)
        elif b is Behaviour.TAKEOFF:
            st.set_hold(i)
            self._takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"] if self.px4 else self.config.takeoff_alt_m
            if self.armed:
                self._start_climb(self._takeoff_alt_m)
        elif b is Behaviour.LAND:
            self._land_targets()
        elif b is Behaviour.RTL:
            st.set_hold(i)
            if self.armed:
                self._rtl_progress(now_s)
        else:
            st.set_hold(i)
        self._wake(now_s)

    def _start_climb(self, alt_m: float) -> None:
        st, i = self.state, self.index
        pos = st.model.pos_ned_m[i]
        self._takeoff_alt_m = alt_m
        st.set_targets(i, pos=(pos[0], pos[1], -alt_m))

    def _set_mode(self, custom_mode: int, now_s: float) -> tuple[int, str | None]:
        spec = self.flavour.mode_from_custom(custom_mode)
        if spec is None:
            return _FAILED, None
        if spec.behaviour is Behaviour.GUIDED and self.px4 and not self._px4_stream_ok(now_s):
            return _DENIED, "Switching to Offboard denied: no setpoints"
        if not self.booted:
            self._mode_set_in_boot = True
        if spec is not self.mode or spec.behaviour is not Behaviour.GUIDED:
            self._enter(spec, now_s)
        return _ACCEPTED, None

    def _px4_stream_ok(self, now_s: float) -> bool:
        return (now_s - self._sp_last_s <= _PX4_SP_GAP_S
                and self._sp_last_s - self._sp_first_s >= _PX4_SP_MIN_S)

    # ---- commands ------------------------------------------------------------------------

    def _on_command_long(self, m: Any, now_s: float) -> bytes:
        if m.target_component not in (0, self.compid):
            return b""
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        return self._command(m.command, p, m, now_s)

    def _on_command_int(self, m: Any, now_s: float) -> bytes:
        if m.target_component not in (0, self.compid):
            return b""
        p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        return self._command(m.command, p, m, now_s)

    def _command(self, command: int, p: tuple[float, ...], m: Any, now_s: float) -> bytes:
        pre = bytearray()
        after = bytearray()
        text: str | None = None
        result = _UNSUPPORTED
        if command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1:
                result, text = self._arm(now_s, force=_int(p[1]) == _FORCE_ARM)
            elif p[0] == 0:
                result, text = self._disarm(now_s, force=_int(p[1]) == _FORCE_DISARM)
            else:
                result = _FAILED
        elif command == mav.MAV_CMD_DO_SET_MODE:
            result, text = self._set_mode(self.flavour.custom_mode_from_command(p[1], p[2]), now_s)
        elif command == mav.MAV_CMD_NAV_TAKEOFF:
            result, text = self._takeoff(p[6], now_s)
        elif command == mav.MAV_CMD_NAV_LAND:
            result, text = self._set_mode(self.flavour.mode(self.flavour.land_mode).custom_mode, now_s)
        elif command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, text = self._set_mode(self.flavour.mode(self.flavour.rtl_mode).custom_mode, now_s)
        elif command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, iv = _int(p[0]), p[1]
            if mid not in STREAMABLE or not math.isfinite(iv):
                result = _FAILED
            else:
                self.schedule.set_interval(mid, None if iv == 0 else (-1.0 if iv < 0 else iv / 1e6), now_s)
                result = _ACCEPTED
                self._wake(now_s)
        elif command == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = _int(p[0])
            result = _ACCEPTED
            after += self.encoder.encode(self._mav.message_interval_encode(mid, self.schedule.interval_us(mid)))
        elif command == mav.MAV_CMD_REQUEST_MESSAGE:
            b = self._one_message(_int(p[0]), now_s)
            result = _FAILED if b is None else _ACCEPTED
            after += b or b""
        elif command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = _ACCEPTED
            after += self._autopilot_version()
        elif command == mav.MAV_CMD_GET_HOME_POSITION:
            b = self._one_message(mav.MAVLINK_MSG_ID_HOME_POSITION, now_s)
            result = _FAILED if b is None else _ACCEPTED
            after += b or b""
        elif command == mav.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                self.state.vmax_xy[self.index] = min(float(p[1]), self.state.limits.max_speed_mps)
            result = _ACCEPTED
        if text:
            sev = mav.MAV_SEVERITY_CRITICAL if result != _ACCEPTED else mav.MAV_SEVERITY_INFO
            pre += self._text_bytes(sev, text)
        ack = self._mav.command_ack_encode(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        return bytes(pre + self.encoder.encode(ack) + after)

    def _arm(self, now_s: float, *, force: bool) -> tuple[int, str | None]:
        if self.armed:
            return _ACCEPTED, None
        if not force:
            refused = _TEMP_REJECTED if self.px4 else _FAILED
            if not self.ekf_ready:
                return refused, ("Arming denied: no position estimate" if self.px4
                                 else "Arm: Need Position Estimate")
            if not self.mode.armable:
                return refused, ("Arming denied: mode not armable" if self.px4 else "Arm: Mode not armable")
            if self.px4 and self.mode.behaviour is Behaviour.GUIDED and not self._px4_stream_ok(now_s):
                return refused, "Arming denied: offboard signal lost"
        self._set_armed(True, now_s)
        if self.mode.behaviour is Behaviour.TAKEOFF:
            self._start_climb(self._takeoff_alt_m or self.params["MIS_TAKEOFF_ALT"])
        elif self.mode.behaviour is Behaviour.GUIDED and self.px4 and self._last_sp is not None:
            self._enter(self.mode, now_s)
        return _ACCEPTED, None

    def _disarm(self, now_s: float, *, force: bool) -> tuple[int, str | None]:
        if not self.armed:
            return _ACCEPTED, None
        if not force and not self.state.model.is_on_ground(self.index):
            return _FAILED, ("Disarming denied: not landed" if self.px4 else "Disarm: vehicle in the air")
        self._set_armed(False, now_s)
        return _ACCEPTED, None

    def _takeoff(self, alt_param: float, now_s: float) -> tuple[int, str | None]:
        st, i = self.state, self.index
        if not self.armed:
            return _FAILED, None if self.px4 else "Takeoff: not armed"
        if not st.model.is_on_ground(i):
            return _FAILED, None
        if self.px4:
            # PX4: param7 is AMSL; NaN means MIS_TAKEOFF_ALT above home
            if math.isfinite(alt_param):
                alt = float(alt_param) - float(st.home_lla[i, 2])
            else:
                alt = self.params["MIS_TAKEOFF_ALT"]
            self.mode = self.flavour.mode("TAKEOFF")
            self._phase = 0
            self._start_climb(max(alt, 1.0))
            return _ACCEPTED, None
        if self.mode.name not in ("GUIDED", "LOITER", "ALT_HOLD", "POSHOLD"):
            return _FAILED, None
        alt = alt_param if math.isfinite(alt_param) and alt_param > 0 else self.config.takeoff_alt_m
        self._start_climb(float(alt))
        return _ACCEPTED, None

    def _on_set_mode(self, m: Any, now_s: float) -> bytes:
        result, text = self._set_mode(m.custom_mode, now_s)
        out = self._text_bytes(mav.MAV_SEVERITY_CRITICAL, text) if text else b""
        # ArduPilot acks SET_MODE with the message id as the command; PX4 via DO_SET_MODE
        cmd = mav.MAV_CMD_DO_SET_MODE if self.px4 else mav.MAVLINK_MSG_ID_SET_MODE
        ack = self._mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        return out + self.encoder.encode(ack)

    # ---- setpoints -----------------------------------------------------------------------

    def _fast_setpoint(self, frame: tuple[tuple[Any, ...], int, int, int], now_s: float) -> None:
        """One decoded SET_POSITION_TARGET_LOCAL_NED, as :meth:`receive` would handle it.

        ArduCopter's acceleration-only setpoint in MAV_FRAME_LOCAL_NED (the ground station's
        stream) is queued in the fleet state, applied once per physics step; anything else goes
        through :meth:`_on_sp_local`."""
        self.counters.packets += 1
        v = frame[0]
        if self.px4 or v[15] != _FRAME_LOCAL_NED or (v[12] & _SP_GROUPS) != _ACC_ONLY:
            self._handle("SET_POSITION_TARGET_LOCAL_NED", v[13],
                         lambda: self._on_sp_local(_SP.message_of(*frame), now_s))
        else:
            self._handle("SET_POSITION_TARGET_LOCAL_NED", v[13], self._accel_only, v[7], v[8], v[9], now_s)

    def _accel_only(self, afx: float, afy: float, afz: float, now_s: float) -> None:
        # == _setpoint for ArduCopter: position and velocity ignored, acceleration used, no FORCE
        if self.mode.behaviour is not Behaviour.GUIDED:
            return  # outside GUIDED setpoints are ignored silently
        self._sp_last_s = now_s
        self.state.queue_accel(self.index, afx, afy, afz)
        self._sp_times_out = True

    def _on_sp_local(self, m: Any, now_s: float) -> bytes:
        self._setpoint(m, now_s, (m.x, m.y, m.z), m.coordinate_frame)
        return b""

    def _on_sp_global(self, m: Any, now_s: float) -> bytes:
        self._setpoint(m, now_s, (m.lat_int * 1e-7, m.lon_int * 1e-7, m.alt), m.coordinate_frame)
        return b""

    def _setpoint(self, m: Any, now_s: float, xyz: tuple[float, float, float], frame: int) -> None:
        st, i = self.state, self.index
        mask = int(m.type_mask)
        if self.px4:
            if now_s - self._sp_last_s > _PX4_SP_GAP_S:
                self._sp_first_s = now_s
            self._sp_last_s = now_s
        pos_n = np.array(xyz, dtype=np.float64)
        vel = np.array((m.vx, m.vy, m.vz), dtype=np.float64)
        acc = np.array((m.afx, m.afy, m.afz), dtype=np.float64)
        here = st.model.pos_ned_m[i]
        yaw = float(st.yaw_rad[i])
        if frame in (mav.MAV_FRAME_LOCAL_NED,):
            pos = pos_n
        elif frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = here + pos_n
        elif frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            with np.errstate(invalid="ignore"):  # a NaN component (unused) stays NaN, quietly
                pos = here + rot @ pos_n
                vel = rot @ vel
                acc = rot @ acc
        elif frame in (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL):
            pos = st.lla_to_ned(i, pos_n[0], pos_n[1], pos_n[2])
        elif frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            pos = st.lla_to_ned(i, pos_n[0], pos_n[1], pos_n[2] + st.home_lla[i, 2])
        else:
            return  # unsupported frame: ignored, as the real ones do
        if self.px4:
            # PX4 honours each axis bit on its own
            def axes(bits: int, v: np.ndarray, shift: int) -> np.ndarray | None:
                use = np.array([not (bits >> (shift + k)) & 1 for k in range(3)])
                return None if not use.any() else np.where(use, v, np.nan)
            sp = (axes(mask, pos, 0), axes(mask, vel, 3), axes(mask, acc, 6))
            self._last_sp = sp
            if self.mode.behaviour is Behaviour.GUIDED:
                st.set_targets(i, pos=sp[0], vel=sp[1], acc=sp[2])
            return
        if self.mode.behaviour is not Behaviour.GUIDED:
            return  # outside GUIDED setpoints are ignored silently
        pos_ign, vel_ign, acc_ign = bool(mask & _POS_BITS), bool(mask & _VEL_BITS), bool(mask & _ACC_BITS)
        self._sp_last_s = now_s
        if mask & _FORCE and not acc_ign:
            # ArduCopter does not support force: mode_guided.init(true) -> stop and hold
            self._sp_times_out = False
            st.set_hold(i)
            return
        a = None if acc_ign else acc
        if not pos_ign and not vel_ign:
            st.set_targets(i, pos=pos, vel=vel, acc=a)
            self._sp_times_out = False
        elif pos_ign and not vel_ign:
            st.set_targets(i, vel=vel, acc=a)
            self._sp_times_out = True
        elif pos_ign and vel_ign and not acc_ign:
            st.set_targets(i, acc=acc)
            self._sp_times_out = True
        elif not pos_ign and vel_ign and acc_ign:
            st.set_targets(i, pos=pos)
            self._sp_times_out = False
        else:
            self._sp_times_out = False
            st.set_hold(i)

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

    def _apply_params(self) -> None:
        st, i, pr = self.state, self.index, self.params
        vmax = st.limits.max_speed_mps
        if self.px4:
            st.vmax_xy[i] = min(pr["MPC_XY_VEL_MAX"], vmax)
            st.vmax_up[i] = pr["MPC_Z_VEL_MAX_UP"]
            st.vmax_down[i] = pr["MPC_Z_VEL_MAX_DN"]
        else:
            st.vmax_xy[i] = min(pr["WPNAV_SPEED"] / 100.0, vmax)
            st.vmax_up[i] = pr["WPNAV_SPEED_UP"] / 100.0
            st.vmax_down[i] = pr["WPNAV_SPEED_DN"] / 100.0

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

    # ---- streams and requests -------------------------------------------------------------------

    def _on_request_data_stream(self, m: Any, now_s: float) -> bytes:
        if self.px4:
            return b""  # PX4 does not implement REQUEST_DATA_STREAM
        group = ARDUPILOT_STREAM_GROUPS.get(m.req_stream_id)
        if group is None:
            return b""
        rate = float(m.req_message_rate) if m.start_stop else 0.0
        for mid in group:
            self.schedule.set_rate(mid, rate, now_s)
        self._wake(now_s)
        return b""

    def _on_setup_signing(self, m: Any, now_s: float) -> bytes:
        # GCS_Signing.cpp handle_setup_signing: store, in force at once, no reply
        self.signing.setup(bytes(m.secret_key), int(m.initial_timestamp))
        return b""

    def _on_timesync(self, m: Any, now_s: float) -> bytes:
        if m.tc1 != 0:
            return b""  # a reply to our own request (we never send one)
        return self.encoder.encode(self._mav.timesync_encode(round(now_s * 1e9), m.ts1))

    def _on_ping(self, m: Any, now_s: float) -> bytes:
        if m.target_system != 0:
            return b""  # a reply to someone's ping
        return self.encoder.encode(self._mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(),
                                                         m.get_srcComponent()))

    def _on_version_request(self, m: Any, now_s: float) -> bytes:
        return self._autopilot_version()

    def _autopilot_version(self) -> bytes:
        f = self.flavour
        msg = self._mav.autopilot_version_encode(
            f.capabilities, f.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0x1209, 0x5741, self.uid, [0] * 18)
        return self.encoder.encode(msg)

    def _one_message(self, msgid: int, now_s: float) -> bytes | None:
        if msgid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if msgid not in STREAMABLE:
            return None
        return self._telemetry(msgid, now_s, self.state.snapshot(now_s)) or None

    def _text_bytes(self, severity: int, text: str) -> bytes:
        return self.encoder.encode(self._mav.statustext_encode(severity, text.encode()[:50]))

    def _text(self, severity: int, text: str) -> None:
        self._outbox.append(self._text_bytes(severity, text))

    # ---- telemetry encoders ----------------------------------------------------------------

    def _landed_state(self, snap: Snapshot) -> int:
        if snap.on_ground[self.index]:
            if self.armed and self.state.use_pos[self.index, 2] and \
                    self.state.pos_sp[self.index, 2] < -0.1:
                return mav.MAV_LANDED_STATE_TAKEOFF
            return mav.MAV_LANDED_STATE_ON_GROUND
        b = self.mode.behaviour
        if b is Behaviour.LAND or (b is Behaviour.RTL and self._phase == 3):
            return mav.MAV_LANDED_STATE_LANDING
        if b is Behaviour.TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        return mav.MAV_LANDED_STATE_IN_AIR

    def _gps_global_origin(self, now_s: float) -> bytes:
        h = self.state.home_lla[self.index]
        return self.encoder.encode(self._mav.gps_global_origin_encode(
            round(h[0] * 1e7), round(h[1] * 1e7), round(h[2] * 1000), round(now_s * 1e6)))

    def _home_position(self, now_s: float) -> bytes:
        h = self.state.home_lla[self.index]
        return self.encoder.encode(self._mav.home_position_encode(
            round(h[0] * 1e7), round(h[1] * 1e7), round(h[2] * 1000), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, round(now_s * 1e6)))

    def _telemetry(self, mid: int, now_s: float, snap: Snapshot) -> bytes:
        """One framed message ``mid`` (b"" when it is not available yet)."""
        i = self.index
        ms = int(now_s * 1000) & 0xFFFFFFFF
        pack = self.encoder.pack
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            if not self.booted:
                status = mav.MAV_STATE_BOOT
            else:
                status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
            return pack(_HB, (mav.MAV_TYPE_QUADROTOR, self.flavour.mav_autopilot,
                              self.flavour.base_mode(self.mode, self.armed), self.mode.custom_mode,
                              status, 3))
        if mid == mav.MAVLINK_MSG_ID_ATTITUDE:
            r, p, y = snap.rpy_rad[i]
            return pack(_ATT, (ms, r, p, y, 0.0, 0.0, 0.0))
        ekf = self.ekf_ready
        if mid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if not ekf:
                return b""
            x, y, z = snap.pos_ned_m[i]
            vx, vy, vz = snap.vel_ned_mps[i]
            return pack(_LPN, (ms, x, y, z, vx, vy, vz))
        if mid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not ekf:
                return b""
            vx, vy, vz = snap.vel_ned_mps[i]
            return pack(_GPI, (ms, snap.lat_e7[i], snap.lon_e7[i], snap.alt_mm[i], snap.rel_alt_mm[i],
                               _i16(vx * 100), _i16(vy * 100), _i16(vz * 100), snap.hdg_cdeg[i]))
        if mid == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = snap.quat[i]
            return self.encoder.encode(self._mav.attitude_quaternion_encode(ms, *q, 0.0, 0.0, 0.0))
        if mid == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
            return pack(_C.MAVLink_system_time_message,
                        (round((self.unix_at_boot_s + now_s) * 1e6), ms))
        if mid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            remaining = self._battery_remaining()
            return pack(_C.MAVLink_sys_status_message,
                        (_SENSORS, _SENSORS, _SENSORS if ekf else _SENSORS & ~0x20, 200,
                         self._battery_mv(), 1500 if self.armed else 50, remaining,
                         0, 0, 0, 0, 0, 0, 0, 0, 0))
        if mid == mav.MAVLINK_MSG_ID_BATTERY_STATUS:
            mv = self._battery_mv()
            return self.encoder.encode(self._mav.battery_status_encode(
                0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500,
                [mv // 3, mv // 3, mv - 2 * (mv // 3)] + [65535] * 7, 1500 if self.armed else 50,
                int(self._flight_s * 15 / 3.6), -1, self._battery_remaining()))
        if mid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return pack(_C.MAVLink_extended_sys_state_message,
                        (mav.MAV_VTOL_STATE_UNDEFINED, self._landed_state(snap)))
        if mid == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            vx, vy, vz = snap.vel_ned_mps[i]
            gs = math.hypot(vx, vy)
            return pack(_C.MAVLink_gps_raw_int_message,
                        (round(now_s * 1e6), 3 if ekf else 1, snap.lat_e7[i], snap.lon_e7[i],
                         snap.alt_mm[i], 80, 120, round(gs * 100), snap.hdg_cdeg[i], 12 if ekf else 4,
                         0, 0, 0, 0, 0, 0))
        if mid == mav.MAVLINK_MSG_ID_VFR_HUD:
            vx, vy, vz = snap.vel_ned_mps[i]
            gs = math.hypot(vx, vy)
            return pack(_C.MAVLink_vfr_hud_message,
                        (gs, gs, snap.hdg_cdeg[i] // 100, 50 if self.armed else 0,
                         snap.alt_mm[i] / 1000.0, -vz))
        if mid == mav.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home_position(now_s) if ekf else b""
        if mid == mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return self._gps_global_origin(now_s) if ekf else b""
        return b""

    def _battery_remaining(self) -> int:
        return max(0, 100 - int(self._flight_s / 12.0))  # a 20-minute battery

    def _battery_mv(self) -> int:
        return 12600 - 18 * (100 - self._battery_remaining())


def _name(param_id: Any) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return str(param_id).rstrip("\0")


def _int(v: float) -> int:
    """A command parameter as an int; NaN (MAVSDK's 'unused') is 0."""
    return int(v) if math.isfinite(v) else 0


def _i16(v: float) -> int:
    return max(-32768, min(32767, round(v)))
