"""vehicle-sim reports readiness and honours a force disarm as ArduCopter and PX4 do (in memory).

Before its EKF has a position a vehicle says so where a ground station looks: EKF_STATUS_REPORT
(PX4: ESTIMATOR_STATUS) in constant-position mode without a horizontal position, the
SYS_STATUS pre-arm bit unhealthy, GPS_RAW_INT without a fix, "PreArm: Need Position Estimate";
a force disarm (param2 21196) stops the motors in the air and the vehicle falls.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from test_sim_protocol import Bench

_PREARM = 0x1000_0000


def ask(b: Bench, msg_id: int, hz: float = 2.0) -> None:
    assert b.cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz).result == mav.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("autopilot,estimator,prearm_text", [
    ("ardupilot", "EKF_STATUS_REPORT", "PreArm: Need Position Estimate"),
    ("px4", "ESTIMATOR_STATUS", "Preflight Fail: No position estimate")])
def test_a_vehicle_reports_no_position_estimate_until_its_ekf_has_one(autopilot, estimator, prearm_text):
    b = Bench(autopilot, ekf_delay_s=6.0)
    for m in ("SYS_STATUS", "GPS_RAW_INT", estimator):
        ask(b, getattr(mav, f"MAVLINK_MSG_ID_{m}"))
    b.run(4.0)
    (_, ekf), (_, ss), (_, gps) = (b.of_type(m)[-1] for m in (estimator, "SYS_STATUS", "GPS_RAW_INT"))
    assert ekf.flags & 128 and not ekf.flags & 16  # constant position mode, no absolute position
    # ArduCopter reports the pre-arm bit, unhealthy; PX4 (v1.14) does not report it
    prearm_bit = bool(ss.onboard_control_sensors_present & _PREARM)
    assert prearm_bit == (autopilot == "ardupilot") and not ss.onboard_control_sensors_health & _PREARM
    assert not ss.onboard_control_sensors_health & 0x20  # GPS unhealthy
    assert gps.fix_type == 1 and prearm_text in b.texts() and not b.of_type("HOME_POSITION")
    b.run(3.0)
    (_, ekf), (_, ss), (_, gps) = (b.of_type(m)[-1] for m in (estimator, "SYS_STATUS", "GPS_RAW_INT"))
    assert ekf.flags & 0x3F == 0x3F
    assert bool(ss.onboard_control_sensors_health & _PREARM) == prearm_bit and gps.fix_type == 3
    assert b.of_type("HOME_POSITION")  # home set, and said


def test_a_delayed_ekf_keeps_the_vehicle_unready_and_repeats_its_prearm_line_every_30_s():
    b = Bench(ekf_delay_s=2.0, physics_rate_hz=10.0)  # on the ground: a coarse physics will do
    b.fleet.delay_ekf(0)
    b.run(32.0)
    assert not b.fleet.vehicle(0).ekf_ready
    assert b.texts().count("PreArm: Need Position Estimate") == 2  # at 1 s (booted) and 31 s
    assert b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_FAILED


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_force_disarm_in_the_air_stops_the_motors_and_the_vehicle_falls(autopilot):
    b = Bench(autopilot)
    b.airborne(10.0)
    assert b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mav.MAV_RESULT_FAILED  # not landed
    assert b.fleet.vehicle(0).armed
    assert b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196).result == mav.MAV_RESULT_ACCEPTED
    assert not b.fleet.vehicle(0).armed
    b.run(1.0)
    # dropping (at the airframe's acceleration limit, not g: the point-mass model's cap)
    assert b.truth()[0][2] > -10.0 + 1.5 and b.truth()[1][2] > 2.0
    b.run(4.0)
    assert b.truth()[0][2] == 0.0 and not b.fleet.vehicle(0).armed  # on the ground, motors off
