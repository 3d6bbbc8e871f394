"""A simulated autopilot on its own: modes, take-off, RTL and landing, the failsafes.

What an armed vehicle does between messages (:meth:`FlightModes._poll`, every ``POLL_S``): the
progress of TAKEOFF, RTL and LAND, auto-disarm on the ground, and the failsafes, as ArduCopter
and PX4 apply them: GUID_TIMEOUT (the last velocity or acceleration setpoint ran out: brake and
hold), COM_OF_LOSS_T (PX4's offboard stream lost), and the lost ground station (FS_GCS_ENABLE /
FS_GCS_TIMEOUT, NAV_DLL_ACT / COM_DL_LOSS_T; the tables are :mod:`vehicle_sim.failsafe`'s).
Entering a mode sets the targets it flies (:meth:`FlightModes._enter`).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from .autopilot_base import POLL_S
from .failsafe import (
    LAND_PAUSE_S,
    GcsWatch,
    ardupilot_gcs_action,
    px4_gcs_action,
    px4_offboard_loss_action,
)
from .modes import Behaviour, ModeSpec
from .safety import SafetyFailsafes

__all__ = ["FlightModes"]

_ACCEPTED = mav.MAV_RESULT_ACCEPTED
_FAILED = mav.MAV_RESULT_FAILED
_DENIED = mav.MAV_RESULT_DENIED


class FlightModes(SafetyFailsafes):
    """Modes and what the vehicle does on its own in them (see the module)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._phase = 0  # progress inside TAKEOFF / RTL
        self._takeoff_alt_m = 0.0
        self._flight_s = 0.0
        self.gcs = GcsWatch()  # the ground station's HEARTBEATs, for the GCS-loss failsafe
        self._land_pause_s = -math.inf  # a failsafe Land descends from then on (ArduCopter)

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

    def _poll(self, now_s: float) -> None:
        """Progress of the current mode, failsafes and auto-disarm (armed only)."""
        st, i = self.state, self.index
        m = st.model
        on_ground = m.is_on_ground(i)
        b = self.mode.behaviour
        if not on_ground:
            self._flight_s += POLL_S
        if self._gcs_failsafe(now_s, on_ground):
            return
        if self._safety_poll(now_s, on_ground):  # battery and geofence (vehicle_sim.safety)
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
