"""A simulated autopilot's commands: COMMAND_LONG / COMMAND_INT and SET_MODE, acknowledged as
ArduCopter and PX4 acknowledge them.

Arming with the real refusals ("Arm: Need Position Estimate" until the EKF has a position, a
mode that is not armable, PX4's offboard signal), disarming (refused in the air unless
forced), take-off (ArduPilot: relative to home, in GUIDED; PX4: AMSL, NaN for MIS_TAKEOFF_ALT),
mode changes, Land and RTL, message intervals and one-shot requests, speed changes; every
command gets its COMMAND_ACK, a refusal its STATUSTEXT first.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from .modes import Behaviour
from .streams import STREAMABLE
from .telemetry import TelemetryStreams

__all__ = ["CommandHandling"]

_ACCEPTED = mav.MAV_RESULT_ACCEPTED
_FAILED = mav.MAV_RESULT_FAILED
_UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
_TEMP_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
_FORCE_ARM, _FORCE_DISARM = 2989, 21196


class CommandHandling(TelemetryStreams):
    """The commands a simulated autopilot answers (see the module)."""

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


def _int(v: float) -> int:
    """A command parameter as an int; NaN (MAVSDK's 'unused') is 0."""
    return int(v) if math.isfinite(v) else 0
