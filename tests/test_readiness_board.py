"""The readiness board's judgement and the consoles' fleet-wide commands, pure (no I/O, no clock).

The bytes are real MAVLink (pymavlink encodes them) fed to a real :class:`VehicleSession`.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.autopilots import ARDUCOPTER, PX4
from gcs_swarm.link.session import VehicleSession
from gcs_swarm.live.keyboard import KeyCommands
from gcs_swarm.live.readiness import ReadinessBoard, ReadinessLimits, judge_vehicle
from gcs_swarm.mqtt.commands import CommandName, CommandRejected, parse_command

_SENSORS = 0x1021_802F
_GOOD_EKF = 0x033F


class Vehicle:
    """A vehicle's bytes, as pymavlink frames them."""

    def __init__(self, autopilot: int = mav.MAV_AUTOPILOT_ARDUPILOTMEGA) -> None:
        self.m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.m.robust_parsing = True
        self.session = VehicleSession(sysid=1)
        self.feed(self.m.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 3), 0.0)

    def feed(self, msg, now_s: float) -> None:
        self.session.receive_data(msg.pack(self.m), now_s)

    def healthy(self, now_s: float, *, ekf: int = _GOOD_EKF, health: int = _SENSORS, fix: int = 3,
                sats: int = 12, remaining: int = 80) -> None:
        self.feed(self.m.sys_status_encode(_SENSORS, _SENSORS, health, 200, 12400, 100, remaining,
                                           0, 0, 0, 0, 0, 0), now_s)
        self.feed(self.m.ekf_status_report_encode(ekf, 0.1, 0.1, 0.1, 0.1, 0.0), now_s)
        self.feed(self.m.gps_raw_int_encode(0, fix, 0, 0, 0, 80, 120, 0, 0, sats), now_s)
        self.feed(self.m.home_position_encode(0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0), now_s)

    def judge(self, now_s: float, **kw):
        s = self.session
        return judge_vehicle("uav0", s.readiness, ARDUCOPTER.readiness, home_set=s.home is not None,
                             now_s=now_s, **kw)


def test_a_vehicle_reporting_healthy_everything_is_ready_with_its_battery_and_gps_on_the_board():
    v = Vehicle()
    v.healthy(1.0)
    r = v.judge(1.5, to_slot_m=0.4)
    assert r.ready and r.reasons == ()
    assert (r.prearm_ok, r.estimator_ok, r.gps_fix_type, r.satellites, r.home_set) == (True, True, 3, 12, True)
    assert r.battery_pct == 80 and r.battery_v == pytest.approx(12.4) and r.to_slot_m == 0.4


def test_one_sys_status_feeds_both_the_board_and_the_battery_watch():
    """SYS_STATUS is read by the readiness board and by the in-flight battery watch
    (gcs_swarm.live.field_safety): the session's one handler must feed both."""
    v = Vehicle()
    v.healthy(1.0, remaining=64)
    assert v.session.readiness.sys_status is not None and v.session.readiness.sys_status.remaining_pct == 64
    assert v.session.battery is not None and v.session.battery.remaining_pct == 64
    assert v.session.battery.voltage_v == pytest.approx(12.4) and v.session.battery.current_a == pytest.approx(1.0)


def test_an_ekf_without_gps_is_named_no_position_estimate_and_its_prearm_lines_are_shown():
    v = Vehicle()
    v.healthy(1.0, ekf=0x00A5, health=_SENSORS & ~0x1000_0020, fix=1, sats=4)
    v.feed(v.m.statustext_encode(mav.MAV_SEVERITY_CRITICAL, b"PreArm: Need Position Estimate"), 1.1)
    r = v.judge(1.5)
    assert not r.ready
    assert r.reasons[0].startswith("no position estimate (EKF_STATUS_REPORT flags 0x00a5")
    assert "pre-arm checks failing: Need Position Estimate" in r.reasons
    assert "GPS: no fix (needs 3D)" in r.reasons and "GPS: 4 satellites (needs 6)" in r.reasons
    assert "GPS unhealthy" in r.reasons
    ok = Vehicle()
    ok.healthy(1.0)
    board = ReadinessBoard((ok.judge(1.5), r))
    assert board.line.startswith("ready 1/2; not ready: uav0 (no position estimate")
    assert board.table().splitlines()[2].split()[:2] == ["uav0", "NO"]


def test_a_chunked_mavlink2_prearm_text_is_reassembled_before_it_is_shown():
    v = Vehicle()
    text = "PreArm: Gyros inconsistent by more than the allowed limit of 5 deg/s on IMU 2"
    first, rest = text[:50].encode(), text[50:].encode()
    v.feed(v.m.statustext_encode(mav.MAV_SEVERITY_CRITICAL, first, 7, 0), 1.0)
    assert v.session.readiness.prearm == {}  # not whole yet
    v.feed(v.m.statustext_encode(mav.MAV_SEVERITY_CRITICAL, rest, 7, 1), 1.1)
    assert v.session.readiness.prearm_lines(1.2) == [text[len("PreArm:"):].strip()]
    assert v.session.last_statustext.text == text


def test_missing_and_stale_reports_and_the_operators_limits_are_named():
    v = Vehicle()
    r = v.judge(0.5)
    assert {"no SYS_STATUS", "no EKF_STATUS_REPORT", "no GPS_RAW_INT", "home not set"} <= set(r.reasons)
    v.healthy(1.0, remaining=15)
    r = v.judge(10.0)
    assert "SYS_STATUS 9 s old" in r.reasons
    r = v.judge(1.5, to_slot_m=12.0, limits=ReadinessLimits(min_battery_pct=30, max_to_slot_m=5))
    assert r.reasons == ("battery 15 % (needs 30 %)", "12.0 m from its launch slot (at most 5 m)")


def test_px4_is_judged_on_estimator_status_and_its_preflight_fail_lines():
    v = Vehicle(mav.MAV_AUTOPILOT_PX4)
    v.feed(v.m.estimator_status_encode(0, 0x00A5, 0, 0, 0, 0, 0, 0, 1, 1), 1.0)
    v.feed(v.m.statustext_encode(mav.MAV_SEVERITY_CRITICAL, b"Preflight Fail: No position estimate"), 1.0)
    s = v.session
    r = judge_vehicle("px4", s.readiness, PX4.readiness, home_set=False, now_s=1.2)
    assert any(x.startswith("no position estimate (ESTIMATOR_STATUS") for x in r.reasons)
    assert r.prearm_lines == ("No position estimate",) and not any(x.startswith("pre-arm") for x in r.reasons)
    # PX4 SIH's flags in flight: every position flag, and constant-position mode beside them
    v.feed(v.m.estimator_status_encode(0, 0x03FF, 0, 0, 0, 0, 0, 0, 1, 1), 2.0)
    r = judge_vehicle("px4", s.readiness, PX4.readiness, home_set=True, now_s=2.1)
    assert r.estimator_ok and not any("position estimate" in x for x in r.reasons)


def test_the_consoles_fleet_commands_and_kill_needs_its_confirmation():
    assert parse_command(b'{"id": "a", "command": "hold"}').command is CommandName.HOLD
    assert parse_command(b'{"id": "b", "command": "return"}').command is CommandName.RETURN
    with pytest.raises(CommandRejected, match='give "confirm": "kill"'):
        parse_command(b'{"id": "c", "command": "kill"}')
    assert parse_command(b'{"id": "d", "command": "kill", "confirm": "kill"}').confirm
    keys = KeyCommands()
    assert keys.feed("h", 0.0).action == "hold" and keys.feed("l", 1.0).action == "land"
    assert keys.feed("r", 1.5).action == "rtl"
    assert keys.feed("K", 2.0).action is None  # K alone does nothing
    assert keys.feed("k", 3.0).action is None
    assert keys.feed("K", 9.0).action is None  # too late
    keys.feed("k", 10.0)
    assert keys.feed("x", 10.5).message == "kill cancelled"
    keys.feed("k", 11.0)
    out = keys.feed("K", 12.0)
    assert out.action == "kill" and out.confirm
