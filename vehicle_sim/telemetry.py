"""A simulated autopilot's telemetry: its streams, the messages asked for once, the encoders.

Every message the vehicle sends about itself is framed here (:meth:`TelemetryStreams._telemetry`,
with the layouts of :mod:`gcs_swarm.wire` where the message has no arrays): HEARTBEAT with the
flavour's mode numbers, LOCAL_POSITION_NED (only once the EKF has a position),
GLOBAL_POSITION_INT, ATTITUDE, SYSTEM_TIME, SYS_STATUS, BATTERY_STATUS, ...; which are due when
is the :class:`~vehicle_sim.streams.StreamSchedule`'s (SET_MESSAGE_INTERVAL, or ArduPilot's
REQUEST_DATA_STREAM groups). Also the requests answered at once: TIMESYNC, PING,
AUTOPILOT_VERSION.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire import layout

from .flight import FlightModes
from .modes import Behaviour
from .state import Snapshot
from .streams import ARDUPILOT_STREAM_GROUPS, STREAMABLE

__all__ = ["TelemetryStreams"]

_C = mav  # message classes
_HB, _LPN, _GPI, _ATT = (layout(n) for n in ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE"))
_SENSORS = 0x1021_802F  # gyro, accel, mag, baro, GPS, motors, AHRS, the pre-arm checks
_GPS, _PREARM = 0x20, 0x1000_0000  # MAV_SYS_STATUS_SENSOR_GPS, MAV_SYS_STATUS_PREARM_CHECK
# EKF_STATUS_REPORT / ESTIMATOR_STATUS flags: with a position (attitude, velocities, relative
# and absolute positions, their predictions), and before it (the attitude, the vertical, and
# the constant-position mode an EKF without GPS holds), as ArduCopter SITL reports them
_EKF_GOOD, _EKF_NO_POSITION = 0x033F, 0x00A5
_PX4_ESTIMATOR_GOOD = 0x03FF  # PX4 SIH's ESTIMATOR_STATUS in flight: constant-position flag included


class TelemetryStreams(FlightModes):
    """What the vehicle sends about itself (see the module)."""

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
            # PX4 (v1.14, SIH measured here) does not report the pre-arm bit; ArduCopter does
            sensors = _SENSORS & ~_PREARM if self.px4 else _SENSORS
            return pack(_C.MAVLink_sys_status_message,
                        (sensors, sensors, sensors if ekf else sensors & ~(_GPS | _PREARM), 200,
                         self._battery_mv(), round(self.battery.current_a * 100), remaining,
                         0, 0, 0, 0, 0, 0, 0, 0, 0))
        if mid == mav.MAVLINK_MSG_ID_BATTERY_STATUS:
            mv = self._battery_mv()
            return self.encoder.encode(self._mav.battery_status_encode(
                0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500,
                _cells_mv(mv, self.battery.cells), round(self.battery.current_a * 100),
                round(self.battery.used_mah), -1, self._battery_remaining()))
        if mid == mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            if self.px4:
                return b""  # PX4 sends ESTIMATOR_STATUS
            var = 0.1 if ekf else 1.0
            return self.encoder.encode(self._mav.ekf_status_report_encode(
                _EKF_GOOD if ekf else _EKF_NO_POSITION, var, var, var, var, 0.0, 0.0))
        if mid == mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            if not self.px4:
                return b""
            return self.encoder.encode(self._mav.estimator_status_encode(
                round(now_s * 1e6), _PX4_ESTIMATOR_GOOD if ekf else _EKF_NO_POSITION, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1,
                0.5, 0.5))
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
        return self.battery.remaining_pct  # vehicle_sim.battery

    def _battery_mv(self) -> int:
        return min(65534, round(self.battery.voltage_v * 1000))


def _cells_mv(mv: int, cells: int) -> list[int]:
    """BATTERY_STATUS.voltages: each cell's share of the pack [mV], 65535 for the absent ones."""
    each = mv // cells
    return [each] * (cells - 1) + [mv - each * (cells - 1)] + [65535] * (10 - cells)


def _i16(v: float) -> int:
    return max(-32768, min(32767, round(v)))
