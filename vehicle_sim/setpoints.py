"""A simulated autopilot's setpoints: SET_POSITION_TARGET_* as ArduCopter and PX4 take them.

ArduCopter honours a setpoint only in GUIDED and by groups of its ``type_mask`` (position,
velocity, acceleration; FORCE resets GUIDED); its acceleration-only stream in MAV_FRAME_LOCAL_NED
(the ground station's) is queued in the fleet state and applied once per physics step. PX4
honours each axis bit on its own, keeps the last setpoint for OFFBOARD, and needs a stream of
them (faster than 2 Hz, for more than 1 s) before OFFBOARD or arming there.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire.hot import SET_POSITION_TARGET_LOCAL_NED as _SP

from .autopilot_base import AutopilotBase
from .modes import Behaviour

__all__ = ["SetpointHandling"]

_POS_BITS, _VEL_BITS, _ACC_BITS = 0x007, 0x038, 0x1C0
_FORCE = mav.POSITION_TARGET_TYPEMASK_FORCE_SET
_PX4_SP_GAP_S = 0.5  # setpoints slower than 2 Hz break a PX4 offboard stream
_PX4_SP_MIN_S = 1.0  # PX4 needs more than 1 s of setpoints before OFFBOARD
_SP_GROUPS = _POS_BITS | _VEL_BITS | _ACC_BITS | _FORCE
_ACC_ONLY = _POS_BITS | _VEL_BITS  # bits as set by an acceleration-only setpoint (0x0C3F & _SP_GROUPS)
_FRAME_LOCAL_NED = mav.MAV_FRAME_LOCAL_NED


class SetpointHandling(AutopilotBase):
    """The setpoints of one simulated autopilot (see the module)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._sp_last_s = -math.inf
        self._sp_first_s = -math.inf
        self._sp_times_out = False  # the current guided setpoint is subject to the timeout
        self._last_sp: tuple[Any, Any, Any] | None = None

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

    def _px4_stream_ok(self, now_s: float) -> bool:
        return (now_s - self._sp_last_s <= _PX4_SP_GAP_S
                and self._sp_last_s - self._sp_first_s >= _PX4_SP_MIN_S)
