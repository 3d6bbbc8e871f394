"""Telemetry stream rates of one vehicle: defaults per flavour, data-stream groups, intervals.

All times are simulated seconds. ArduCopter streams nothing but HEARTBEAT until a ground station
asks (its SRx_ rates are 0 on a fresh UDP link); PX4 streams its "normal" mavlink-mode set from
boot. REQUEST_DATA_STREAM (ArduPilot only) sets a whole group; MAV_CMD_SET_MESSAGE_INTERVAL sets
one message.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["ARDUPILOT_STREAM_GROUPS", "PX4_DEFAULT_RATES_HZ", "STREAMABLE", "StreamSchedule"]

#: Messages the simulator can stream, by id.
STREAMABLE: frozenset[int] = frozenset({
    mav.MAVLINK_MSG_ID_HEARTBEAT,
    mav.MAVLINK_MSG_ID_SYS_STATUS,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT,
    mav.MAVLINK_MSG_ID_ATTITUDE,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    mav.MAVLINK_MSG_ID_VFR_HUD,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS,
    mav.MAVLINK_MSG_ID_HOME_POSITION,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
})

#: ArduCopter's REQUEST_DATA_STREAM groups (GCS_MAVLINK_Copter stream entries), restricted to
#: the messages simulated.
ARDUPILOT_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_GPS_RAW_INT,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    mav.MAV_DATA_STREAM_POSITION: (
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (mav.MAVLINK_MSG_ID_SYSTEM_TIME, mav.MAVLINK_MSG_ID_BATTERY_STATUS,
                                 mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT),
}
ARDUPILOT_STREAM_GROUPS[mav.MAV_DATA_STREAM_ALL] = tuple(
    sorted({m for g in ARDUPILOT_STREAM_GROUPS.values() for m in g}))

ARDUPILOT_DEFAULT_RATES_HZ: dict[int, float] = {mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0}

#: PX4's ``mavlink start -m normal`` rates (src/modules/mavlink/mavlink_main.cpp).
PX4_DEFAULT_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}


class StreamSchedule:
    """Which message is due when, for one vehicle.

    Messages with the same interval share their due times, so one vehicle's position,
    attitude and global position leave in one datagram.

    Parameters
    ----------
    defaults_hz : dict
        Default rate [Hz] by message id (0 or absent: not streamed).
    phase_s : float
        Offset of this vehicle's schedule [s], to spread a fleet's sends over time.
    """

    def __init__(self, defaults_hz: dict[int, float], phase_s: float = 0.0) -> None:
        self._defaults = {k: 1.0 / v for k, v in defaults_hz.items() if v > 0}
        self._phase = phase_s
        self.interval_s: dict[int, float] = dict(self._defaults)
        self._due: dict[float, float] = {}  # interval -> next due sim time
        self._groups: dict[float, list[int]] = {}
        self._regroup(0.0)

    def _regroup(self, now_s: float) -> None:
        groups: dict[float, list[int]] = {}
        for mid, iv in self.interval_s.items():
            groups.setdefault(iv, []).append(mid)
        due = {}
        for iv in groups:
            old = self._due.get(iv)
            if old is None:
                # first due time on this vehicle's phase grid, after now
                k = int((now_s - self._phase) // iv) + 1
                old = self._phase + k * iv
            due[iv] = old
        self._groups = groups
        self._due = due

    def set_interval(self, msgid: int, interval_s: float | None, now_s: float) -> None:
        """Stream ``msgid`` every ``interval_s`` [s]; 0 or less stops it; None restores the default."""
        if interval_s is None:
            if msgid in self._defaults:
                self.interval_s[msgid] = self._defaults[msgid]
            else:
                self.interval_s.pop(msgid, None)
        elif interval_s <= 0:
            self.interval_s.pop(msgid, None)
        else:
            self.interval_s[msgid] = float(interval_s)
        self._regroup(now_s)

    def set_rate(self, msgid: int, rate_hz: float, now_s: float) -> None:
        """Stream ``msgid`` at ``rate_hz`` (0 stops it)."""
        self.set_interval(msgid, 1.0 / rate_hz if rate_hz > 0 else 0.0, now_s)

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL's ``interval_us`` for ``msgid`` (-1: not streamed)."""
        iv = self.interval_s.get(msgid)
        return -1 if iv is None else round(iv * 1e6)

    def due(self, now_s: float) -> list[int]:
        """Message ids due at ``now_s``, and advance their schedule."""
        out: list[int] = []
        for iv, t in self._due.items():
            if t <= now_s + 1e-9:
                out.extend(self._groups[iv])
                t += iv
                if t <= now_s:  # fell behind by more than one interval: do not burst
                    t = now_s + iv
                self._due[iv] = t
        return out

    def next_due_s(self) -> float:
        """Sim time [s] of the next due message (inf if nothing streams)."""
        return min(self._due.values(), default=float("inf"))
