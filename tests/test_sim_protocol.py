"""The simulated autopilot, driven in memory (no sockets): protocol, modes, setpoints, failsafes.

A real pymavlink codec plays the ground station; the fleet's sans-IO engine advances sim time
deterministically, so every timing here is exact sim time.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire import FrameEncoder
from vehicle_sim import PX4, SimFleet

ACCEL_ONLY = 0x0C3F
VEL_ONLY = 0x0DC7
POS_ONLY = 0x0DF8


class Bench:
    """A fleet in memory plus a pymavlink ground station talking to it."""

    def __init__(self, autopilot: str = "ardupilot", count: int = 1, **kw) -> None:
        kw.setdefault("ekf_delay_s", 2.0)
        # an ideal estimator: these tests hold the truth to the setpoints; PX4's wandering
        # velocity error (its flavour's default) has its own tests (test_realistic_flight.py)
        kw.setdefault("vel_bias_mps", 0.0)
        self.fleet = SimFleet(count, autopilot=autopilot, seed=1, **kw)
        self.eng = self.fleet.engine
        self.gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self._parsers = [mav.MAVLink(None) for _ in range(count)]
        for p in self._parsers:
            p.robust_parsing = True
        self.broadcast: list[tuple[float, int, mav.MAVLink_message]] = []

    def _parse(self, i: int, data: bytes) -> list[mav.MAVLink_message]:
        return [m for m in self._parsers[i].parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]

    def sysid(self, i: int = 0) -> int:
        return self.fleet.autopilots[i].sysid

    def send(self, msg: mav.MAVLink_message, i: int = 0) -> list[mav.MAVLink_message]:
        data = msg.pack(self.gcs)
        self.gcs.seq = (self.gcs.seq + 1) % 256
        return self.raw(data, i)

    def raw(self, data: bytes, i: int = 0) -> list[mav.MAVLink_message]:
        return self._parse(i, self.eng.receive(i, data, ("gcs", 1)))

    def cmd(self, command: int, *p: float, i: int = 0) -> mav.MAVLink_message:
        p7 = list(p) + [0.0] * (7 - len(p))
        replies = self.send(self.gcs.command_long_encode(self.sysid(i), 1, command, 0, *p7), i)
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        self.last_replies = replies
        return acks[0]

    def run(self, seconds: float, every=None, period_s: float = 0.1) -> None:
        """Advance ``seconds`` of sim time; call ``every()`` each ``period_s`` (setpoint streams)."""
        end = self.eng.t_s + seconds
        while self.eng.t_s < end - 1e-9:
            if every is not None:
                every()
            self.eng.advance(min(end, self.eng.t_s + period_s),
                             lambda i, b, t: self.broadcast.extend((t, i, m) for m in self._parse(i, b)))

    def texts(self) -> list[str]:
        return [m.text for _, _, m in self.broadcast if m.get_type() == "STATUSTEXT"]

    def of_type(self, name: str, i: int = 0) -> list[tuple[float, mav.MAVLink_message]]:
        return [(t, m) for t, j, m in self.broadcast if j == i and m.get_type() == name]

    def set_mode(self, name: str, i: int = 0) -> mav.MAVLink_message:
        spec = self.fleet.flavour.mode(name)
        if self.fleet.flavour is PX4:
            return self.cmd(mav.MAV_CMD_DO_SET_MODE, 1, (spec.custom_mode >> 16) & 0xFF,
                            spec.custom_mode >> 24, i=i)
        return self.cmd(mav.MAV_CMD_DO_SET_MODE, 1, spec.custom_mode, i=i)

    def setpoint(self, mask: int, pos=(0, 0, 0), vel=(0, 0, 0), acc=(0, 0, 0),
                 frame: int = mav.MAV_FRAME_LOCAL_NED, i: int = 0) -> None:
        self.send(self.gcs.set_position_target_local_ned_encode(
            int(self.eng.t_s * 1000), self.sysid(i), 1, frame, mask, *pos, *vel, *acc, 0, 0), i)

    def truth(self, i: int = 0):
        m = self.fleet.state.model
        return m.pos_ned_m[i].copy(), m.vel_ned_mps[i].copy()

    def airborne(self, alt_m: float = 10.0, i: int = 0) -> None:
        """EKF ready, GUIDED/OFFBOARD-ready hover at ``alt_m``."""
        if self.eng.t_s < self.fleet.autopilots[i].config.ekf_delay_s:
            self.run(self.fleet.autopilots[i].config.ekf_delay_s - self.eng.t_s + 0.05)
        if self.fleet.flavour is PX4:
            assert self.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, i=i).result == 0
            assert self.cmd(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6,
                            self.fleet.state.home_lla[i, 2] + alt_m, i=i).result == 0
        else:
            assert self.set_mode("GUIDED", i).result == 0
            assert self.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, i=i).result == 0
            assert self.cmd(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m, i=i).result == 0
        self.run(alt_m / 2.5 + 4.0)
        assert self.truth(i)[0][2] == pytest.approx(-alt_m, abs=0.2)


# ---- framing -----------------------------------------------------------------------------------

def test_fast_framing_is_byte_identical_to_pymavlink():
    enc = FrameEncoder(42, 1)
    ref = mav.MAVLink(None, srcSystem=42, srcComponent=1)
    for _ in range(3):
        vals = (123456, -353632610, 1491652300, 584123, 10500, -12, 0, 35, 27000)
        a = enc.pack(mav.MAVLink_global_position_int_message, vals)
        b = ref.global_position_int_encode(*vals).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert a == b
    hb = (2, 3, 81, 4, 3, 3)
    assert enc.pack(mav.MAVLink_heartbeat_message, hb) == ref.heartbeat_encode(*hb).pack(ref)


# ---- arming, modes, commands ----------------------------------------------------------------------

def test_ardupilot_refuses_arming_before_the_ekf_has_a_position_then_accepts():
    b = Bench(ekf_delay_s=5.0)
    b.run(1.0)
    ack = b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mav.MAV_RESULT_FAILED
    assert [m.text for m in b.last_replies if m.get_type() == "STATUSTEXT"] == ["Arm: Need Position Estimate"]
    assert not b.of_type("LOCAL_POSITION_NED") and not b.fleet.vehicle(0).armed
    b.run(4.5)
    assert "EKF3 IMU0 is using GPS" in b.texts()
    assert b.set_mode("GUIDED").result == mav.MAV_RESULT_ACCEPTED
    assert b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    assert b.fleet.vehicle(0).armed
    hb = b.send(b.gcs.command_long_encode(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0))
    assert hb[0].result == mav.MAV_RESULT_ACCEPTED and hb[1].get_type() == "HEARTBEAT"
    assert hb[1].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb[1].custom_mode == 4


def test_px4_refuses_arming_before_position_and_in_a_non_armable_mode():
    b = Bench("px4", ekf_delay_s=3.0)
    assert b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    b.run(3.1)
    assert b.set_mode("LAND").result == mav.MAV_RESULT_ACCEPTED
    assert b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert b.set_mode("HOLD").result == mav.MAV_RESULT_ACCEPTED
    assert b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED


def test_ardupilot_refuses_arming_in_a_mode_that_does_not_allow_it():
    b = Bench()
    b.run(2.1)
    assert b.set_mode("RTL").result == mav.MAV_RESULT_ACCEPTED
    assert b.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_FAILED
    assert "Arm: Mode not armable" in [m.text for m in b.last_replies if m.get_type() == "STATUSTEXT"]


@pytest.mark.parametrize("autopilot, mode, custom, base_flags", [
    ("ardupilot", "LOITER", 5, 0x59), ("ardupilot", "ALT_HOLD", 2, 0x51),
    ("px4", "HOLD", (4 << 16) | (3 << 24), 0x1D), ("px4", "POSCTL", 3 << 16, 0x51),
])
def test_mode_changes_are_acked_and_reported_in_heartbeat(autopilot, mode, custom, base_flags):
    b = Bench(autopilot)
    b.run(2.1)
    assert b.set_mode(mode).result == mav.MAV_RESULT_ACCEPTED
    # the SET_MODE message works too, acked as the real one does
    b.set_mode("LAND")
    replies = b.send(b.gcs.set_mode_encode(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom))
    assert replies[-1].get_type() == "COMMAND_ACK" and replies[-1].result == mav.MAV_RESULT_ACCEPTED
    assert replies[-1].command == (mav.MAV_CMD_DO_SET_MODE if autopilot == "px4" else mav.MAVLINK_MSG_ID_SET_MODE)
    b.run(1.1)
    _, hb = b.of_type("HEARTBEAT")[-1]
    assert hb.custom_mode == custom and hb.base_mode == base_flags
    assert hb.autopilot == (mav.MAV_AUTOPILOT_PX4 if autopilot == "px4" else mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.type == mav.MAV_TYPE_QUADROTOR
    assert b.fleet.vehicle(0).mode == mode
    assert b.set_mode("LAND").result == 0
    bad = b.send(b.gcs.set_mode_encode(1, 1, 12345))
    assert bad[-1].result == mav.MAV_RESULT_FAILED and b.fleet.vehicle(0).mode == "LAND"


def test_a_mode_set_during_boot_is_reset_to_stabilize_at_ardupilot_ready():
    b = Bench(boot_s=2.0, ekf_delay_s=3.0)
    b.run(0.5)
    assert b.set_mode("ALT_HOLD").result == mav.MAV_RESULT_ACCEPTED
    assert b.fleet.vehicle(0).mode == "ALT_HOLD"
    b.run(2.0)
    assert "ArduPilot Ready" in b.texts()
    assert b.fleet.vehicle(0).mode == "STABILIZE"
    boot_hb = [m for t, m in b.of_type("HEARTBEAT") if t < 2.0]
    assert boot_hb and all(m.system_status == mav.MAV_STATE_BOOT for m in boot_hb)


def test_boot_text_is_plain_text_before_mavlink():
    b = Bench(boot_text=True)
    out = b.fleet.autopilots[0].step(0.0)
    assert out.startswith(b"Init ArduCopter")
    b.run(1.0)  # the parser skips it and still finds the MAVLink after it
    assert b.of_type("HEARTBEAT")


def test_unknown_command_is_acked_unsupported_and_command_int_works():
    b = Bench()
    assert b.cmd(31999).result == mav.MAV_RESULT_UNSUPPORTED
    b.run(2.1)
    r = b.send(b.gcs.command_int_encode(1, 1, 0, mav.MAV_CMD_DO_SET_MODE, 0, 0, 1, 4, 0, 0, 0, 0, 0))
    assert r[-1].get_type() == "COMMAND_ACK" and r[-1].result == 0 and b.fleet.vehicle(0).mode == "GUIDED"


@pytest.mark.slow
def test_takeoff_needs_arming_then_climbs_to_the_altitude_and_land_disarms():
    b = Bench()
    b.run(2.1)
    b.set_mode("GUIDED")
    assert b.cmd(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == mav.MAV_RESULT_FAILED
    b.airborne(10.0)
    assert b.cmd(mav.MAV_CMD_NAV_LAND).result == 0 and b.fleet.vehicle(0).mode == "LAND"
    b.run(10.0)
    assert b.truth()[0][2] < -4.0  # 0.5 m/s LAND_SPEED
    b.run(15.0)
    assert b.truth()[0][2] == 0.0 and not b.fleet.vehicle(0).armed


@pytest.mark.slow
def test_rtl_climbs_flies_home_and_lands():
    b = Bench()
    b.airborne(5.0)
    b.setpoint(POS_ONLY, pos=(30, 0, -5))
    b.run(12.0)
    assert b.truth()[0][0] == pytest.approx(30, abs=0.5)
    assert b.cmd(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == 0
    b.run(10.0)
    pos = b.truth()[0]
    assert -pos[2] > 14.0  # climbed to RTL_ALT (15 m) first
    b.run(60.0)
    pos = b.truth()[0]
    assert np.hypot(pos[0], pos[1]) < 0.6 and pos[2] == 0.0 and not b.fleet.vehicle(0).armed


# ---- setpoints -------------------------------------------------------------------------------------

def test_arducopter_integrates_the_jerk_limited_acceleration_and_zero_holds_the_velocity():
    """ArduCopter's GUIDED acceleration-only mode: the desired acceleration slews to the command
    at PSC_JERK_XY (5 m/s^3) and the velocity integrates *that*, so 3 s of ``a`` give
    ``a (3 - |a| / 2J)``, not ``3 a`` (less what the airframe's lag and drag still owe: the
    velocity loop's integrator carries the drag); a zero command then holds the velocity reached."""
    b = Bench()
    b.airborne(10.0)
    b.setpoint(ACCEL_ONLY, acc=(0, 0, 0))
    b.run(1.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=(0, 0, 0)))
    v0 = b.truth()[1]
    a = np.array([1.0, -0.5, 0.0])
    b.run(3.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=a))
    jerk = b.fleet.state.controller.params.PSC_JERK_XY
    lag = b.fleet.state.limits.accel_lag_s
    got = b.truth()[1] - v0
    want = a * (3.0 - np.linalg.norm(a) / (2 * jerk))
    assert np.all(np.abs(got - want) <= np.abs(a) * lag + 0.01), (got, want)
    assert np.linalg.norm(got) > 0.9 * np.linalg.norm(want)
    b.run(0.5, every=lambda: b.setpoint(ACCEL_ONLY, acc=(0, 0, 0)))
    v1 = b.truth()[1]
    b.run(2.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=(0, 0, 0)))
    np.testing.assert_allclose(b.truth()[1], v1, atol=0.05)  # zero acceleration holds the velocity
    assert np.linalg.norm(v1[:2]) > 2.5


def test_arducopter_keeps_the_velocity_offset_a_reversing_pulse_leaves():
    """+4 then -4 m/s^2 for 1.5 s each ends at rest on a double integrator; on ArduCopter (as
    recorded on SITL) the jerk-limited shaper leaves ~3.7 m/s, and it keeps it."""
    b = Bench()
    b.airborne(10.0)
    b.setpoint(ACCEL_ONLY, acc=(0, 0, 0))
    b.run(1.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=(0, 0, 0)))
    b.run(1.5, every=lambda: b.setpoint(ACCEL_ONLY, acc=(4.0, 0, 0)), period_s=0.05)
    b.run(1.5, every=lambda: b.setpoint(ACCEL_ONLY, acc=(-4.0, 0, 0)), period_s=0.05)
    b.run(3.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=(0, 0, 0)), period_s=0.05)
    assert b.truth()[1][0] == pytest.approx(3.7, abs=0.4)


def test_px4_acceleration_only_is_damped_and_climbs_velocity_and_acceleration_is_tracked():
    """PX4 closes no loop on an acceleration-only setpoint: the airframe's drag damps it (+1
    m/s^2 for 3 s gives ~1.1 m/s, then it decays at a zero command) and its hover-thrust
    estimate makes ``az = 0`` climb (~1.7 m/s), as recorded on PX4 SIH. With a velocity beside
    the acceleration its velocity loop holds the velocity."""
    b = Bench("px4")
    b.airborne(20.0)
    b.run(1.5, every=lambda: b.setpoint(ACCEL_ONLY, acc=(0, 0, 0)))
    assert b.set_mode("OFFBOARD").result == mav.MAV_RESULT_ACCEPTED
    b.run(3.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=(1.0, 0, 0)))
    v = b.truth()[1]
    assert v[0] == pytest.approx(1.1, abs=0.15)
    assert v[2] == pytest.approx(-1.6, abs=0.3)  # climbing, though az = 0
    b.run(3.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=(0, 0, 0)))
    assert abs(b.truth()[1][0]) < 0.15
    # its velocity loop closes; its integrator (MPC_XY_VEL_I_ACC) takes the drag over in ~15 s
    b.run(4.0, every=lambda: b.setpoint(0x0C07, vel=(2.0, -1.0, 0.0), acc=(0, 0, 0)))
    np.testing.assert_allclose(b.truth()[1], [2.0, -1.0, 0.0], atol=0.35)
    b.run(16.0, every=lambda: b.setpoint(0x0C07, vel=(2.0, -1.0, 0.0), acc=(0, 0, 0)))
    np.testing.assert_allclose(b.truth()[1], [2.0, -1.0, 0.0], atol=0.05)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
@pytest.mark.slow
def test_velocity_then_position_setpoints_are_tracked(autopilot):
    b = Bench(autopilot)
    b.airborne(10.0)
    if autopilot == "px4":
        b.run(1.5, every=lambda: b.setpoint(VEL_ONLY))
        assert b.set_mode("OFFBOARD").result == 0
    # PX4's velocity loop fights the SIH airframe's drag with its integrator (MPC_XY_VEL_I_ACC
    # 0.4): slower to settle than ArduCopter's
    settle = 5.0 if autopilot == "ardupilot" else 20.0
    b.run(settle, every=lambda: b.setpoint(VEL_ONLY, vel=(2.0, -1.0, -0.5)))
    np.testing.assert_allclose(b.truth()[1], [2.0, -1.0, -0.5], atol=0.05)
    b.run(3 * settle, every=lambda: b.setpoint(POS_ONLY, pos=(40.0, 10.0, -20.0)))
    p, v = b.truth()
    np.testing.assert_allclose(p, [40.0, 10.0, -20.0], atol=0.3)
    assert np.linalg.norm(v) < 0.3


@pytest.mark.slow
def test_body_and_offset_frames_are_relative_to_the_vehicle():
    b = Bench()
    b.airborne(10.0)
    b.run(5.0, every=lambda: b.setpoint(VEL_ONLY, vel=(0.0, 2.0, 0.0)))  # heading east now
    b.run(4.0, every=lambda: b.setpoint(VEL_ONLY, vel=(0.0, 0.0, 0.0)))  # stop, still facing east
    here = b.truth()[0]
    b.setpoint(POS_ONLY, pos=(5.0, 0.0, 0.0), frame=mav.MAV_FRAME_BODY_OFFSET_NED)  # 5 m ahead = east
    b.run(10.0)
    np.testing.assert_allclose(b.truth()[0], here + np.array([0.0, 5.0, 0.0]), atol=0.3)
    b.setpoint(POS_ONLY, pos=(-3.0, 0.0, -2.0), frame=mav.MAV_FRAME_LOCAL_OFFSET_NED)
    b.run(10.0)
    np.testing.assert_allclose(b.truth()[0], here + np.array([-3.0, 5.0, -2.0]), atol=0.3)


@pytest.mark.slow
def test_global_setpoint_flies_to_a_latlon_in_the_vehicles_own_frame():
    b = Bench(count=2, spacing_m=50.0)
    b.airborne(10.0, i=1)
    home = b.fleet.state.home_lla[1]
    lat, lon, _ = pymap3d.ned2geodetic(20.0, -10.0, 0.0, *home)
    b.send(b.gcs.set_position_target_global_int_encode(0, 2, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                       POS_ONLY, round(lat * 1e7), round(lon * 1e7), 15.0,
                                                       0, 0, 0, 0, 0, 0, 0, 0), i=1)
    b.run(15.0)
    np.testing.assert_allclose(b.truth(1)[0], [20.0, -10.0, -15.0], atol=0.3)
    # and the vehicle reports it: local relative to its own origin, global consistent
    b.run(0.1)
    b.send(b.gcs.command_long_encode(2, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 100000, 0, 0, 0, 0, 0), i=1)
    b.send(b.gcs.command_long_encode(2, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 100000, 0, 0, 0, 0, 0), i=1)
    b.run(1.0)
    _, lp = b.of_type("LOCAL_POSITION_NED", 1)[-1]
    _, gp = b.of_type("GLOBAL_POSITION_INT", 1)[-1]
    assert (lp.x, lp.y, lp.z) == pytest.approx((20.0, -10.0, -15.0), abs=0.3)
    n, e, d = pymap3d.geodetic2ned(gp.lat / 1e7, gp.lon / 1e7, gp.alt / 1000, *home)
    assert (n, e, d) == pytest.approx((lp.x, lp.y, lp.z), abs=0.05)
    assert gp.relative_alt == pytest.approx(15000, abs=300)


def test_setpoints_outside_guided_are_ignored_silently():
    b = Bench()
    b.airborne(10.0)
    b.set_mode("LOITER")
    p0 = b.truth()[0]
    replies = []
    b.run(3.0, every=lambda: replies.extend(b.send(b.gcs.set_position_target_local_ned_encode(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0))))
    assert not replies
    np.testing.assert_allclose(b.truth()[0], p0, atol=0.05)


def test_force_bit_with_acceleration_stops_the_vehicle_ardupilot():
    b = Bench()
    b.airborne(10.0)
    b.run(4.0, every=lambda: b.setpoint(VEL_ONLY, vel=(5.0, 0, 0)))
    b.setpoint(ACCEL_ONLY | mav.POSITION_TARGET_TYPEMASK_FORCE_SET, acc=(2.0, 0, 0))
    assert b.fleet.vehicle(0).mode == "GUIDED"
    b.run(6.0)
    assert np.linalg.norm(b.truth()[1]) < 0.1


def test_ardupilot_guided_timeout_continues_then_brakes_and_holds():
    b = Bench()
    b.airborne(10.0)
    b.run(2.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=(1.0, 0, 0)))
    v_stop = b.truth()[1][0]
    b.run(2.9)  # no more setpoints: the last acceleration still applies for GUID_TIMEOUT
    assert b.truth()[1][0] == pytest.approx(v_stop + 2.9, abs=0.1)
    b.run(4.1)  # then it brakes to a stop within ~4 s
    assert np.linalg.norm(b.truth()[1]) < 0.3
    p = b.truth()[0]
    b.run(5.0)
    np.testing.assert_allclose(b.truth()[0], p, atol=0.3)  # and holds
    assert b.fleet.vehicle(0).mode == "GUIDED" and b.fleet.vehicle(0).armed


def _offboard_then_silence(b):
    b.airborne(10.0)
    assert b.set_mode("OFFBOARD").result == mav.MAV_RESULT_DENIED  # no setpoints yet
    b.run(1.2, every=lambda: b.setpoint(VEL_ONLY, vel=(1.0, 0, 0)))
    assert b.set_mode("OFFBOARD").result == mav.MAV_RESULT_ACCEPTED
    b.run(2.0, every=lambda: b.setpoint(VEL_ONLY, vel=(1.0, 0, 0)))
    b.run(1.2)  # COM_OF_LOSS_T = 1 s


def test_px4_offboard_loss_without_rc_returns_as_real_px4_does():
    # COM_OBL_RC_ACT = 0 (Position) needs RC; none here, so NAV_RCL_ACT = 2 (Return) applies
    # (commander/failsafe/failsafe.cpp); real PX4 SIH went to RTL the same way
    b = Bench("px4")
    _offboard_then_silence(b)
    assert b.fleet.vehicle(0).mode == "RTL"
    assert any("offboard lost" in t for t in b.texts())


@pytest.mark.parametrize(("obl", "rcl", "mode"), [(5, 2, "HOLD"), (4, 2, "LAND"), (3, 1, "RTL"), (0, 1, "HOLD"),
                                                  (0, 3, "LAND"), (0, 0, "RTL")])
def test_px4_offboard_loss_action_follows_com_obl_rc_act_and_nav_rcl_act(obl, rcl, mode):
    b = Bench("px4")
    assert _set_param(b, "COM_OBL_RC_ACT", obl, mav.MAV_PARAM_TYPE_INT32) == obl  # by PARAM_SET
    assert _set_param(b, "NAV_RCL_ACT", rcl, mav.MAV_PARAM_TYPE_INT32) == rcl
    _offboard_then_silence(b)
    assert b.fleet.vehicle(0).mode == mode


def test_px4_offboard_needs_a_setpoint_stream_and_falls_back_to_hold():
    b = Bench("px4")
    _set_param(b, "COM_OBL_RC_ACT", 5, mav.MAV_PARAM_TYPE_INT32)  # Hold
    b.airborne(10.0)
    ack = b.set_mode("OFFBOARD")
    assert ack.result == mav.MAV_RESULT_DENIED
    b.run(0.6, every=lambda: b.setpoint(VEL_ONLY, vel=(1.0, 0, 0)))
    assert b.set_mode("OFFBOARD").result == mav.MAV_RESULT_DENIED  # < 1 s of setpoints
    b.run(0.6, every=lambda: b.setpoint(VEL_ONLY, vel=(1.0, 0, 0)))
    assert b.set_mode("OFFBOARD").result == mav.MAV_RESULT_ACCEPTED
    b.run(15.0, every=lambda: b.setpoint(VEL_ONLY, vel=(1.0, 0, 0)))
    assert b.truth()[1][0] == pytest.approx(1.0, abs=0.05)
    t_stop = b.eng.t_s
    b.run(0.9)
    assert b.fleet.vehicle(0).mode == "OFFBOARD"
    b.run(0.3)
    assert b.fleet.vehicle(0).mode == "HOLD"  # COM_OF_LOSS_T = 1 s
    assert any("offboard" in t for t in b.texts())
    b.run(4.0)
    assert np.linalg.norm(b.truth()[1]) < 0.1 and b.eng.t_s - t_stop > 4


# ---- streams ---------------------------------------------------------------------------------------

def test_ardupilot_streams_only_heartbeat_until_asked_px4_streams_its_default_set():
    a = Bench()
    a.run(5.0)
    kinds = {m.get_type() for _, _, m in a.broadcast}
    assert kinds <= {"HEARTBEAT", "STATUSTEXT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION"}
    assert len(a.of_type("HEARTBEAT")) in (5, 6)
    p = Bench("px4")
    p.run(5.0)
    kinds = {m.get_type() for _, _, m in p.broadcast}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE",
            "BATTERY_STATUS", "SYSTEM_TIME", "LOCAL_POSITION_NED"} <= kinds


@pytest.mark.slow
def test_message_interval_sets_the_rate_in_sim_time():
    b = Bench()
    b.run(2.1)
    ack = b.cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 40000)
    assert ack.result == 0
    t0 = b.eng.t_s
    b.run(10.0)
    n = len([t for t, _ in b.of_type("LOCAL_POSITION_NED") if t > t0])
    assert n == pytest.approx(250, abs=2)
    msgs = [m for _, m in b.of_type("LOCAL_POSITION_NED")]
    assert msgs[-1].time_boot_ms == pytest.approx(b.eng.t_s * 1000, abs=45)  # sim-time stamps
    b.cmd(mav.MAV_CMD_GET_MESSAGE_INTERVAL, 32)
    mi = [m for m in b.last_replies if m.get_type() == "MESSAGE_INTERVAL"]
    assert mi[0].interval_us == 40000
    b.cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1)
    before = len(b.of_type("LOCAL_POSITION_NED"))
    b.run(2.0)
    assert len(b.of_type("LOCAL_POSITION_NED")) == before
    b.send(b.gcs.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_POSITION, 4, 1))
    t1 = b.eng.t_s
    b.run(10.0)
    assert len([t for t, _ in b.of_type("GLOBAL_POSITION_INT") if t > t1]) == pytest.approx(40, abs=1)
    assert b.cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1000).result == mav.MAV_RESULT_FAILED


def test_request_message_autopilot_version_has_unique_uid_and_capabilities():
    b = Bench(count=300, sysid_base=1)
    assert b.fleet.autopilots[255].sysid == 1  # ids wrap after 255 ...
    uids = []
    for i in (0, 255):
        b.send(b.gcs.command_long_encode(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0), i)
        r = b.send(b.gcs.command_long_encode(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0), i)
        av = next(m for m in r if m.get_type() == "AUTOPILOT_VERSION")
        uids.append(av.uid)
        for cap in (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                    mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                    mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT, mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT):
            assert av.capabilities & cap
    assert uids[0] != uids[1]  # ... but the uid tells the two apart


def test_timesync_echoes_ts1_with_sim_time_nanoseconds():
    b = Bench()
    b.run(1.5)
    r = b.send(b.gcs.timesync_encode(0, 123456789))
    assert r[0].ts1 == 123456789 and r[0].tc1 == pytest.approx(1.5e9, abs=1e7)


# ---- parameters and missions ------------------------------------------------------------------------

def test_parameter_protocol_read_list_set_and_range_check():
    b = Bench()
    pv = b.send(b.gcs.param_request_list_encode(1, 1))
    names = [m.param_id for m in pv]
    assert {"SYSID_THISMAV", "GUID_TIMEOUT"} <= set(names) and pv[0].param_count == len(pv)
    r = b.send(b.gcs.param_request_read_encode(1, 1, b"GUID_TIMEOUT", -1))
    assert r[0].param_value == pytest.approx(3.0)
    r = b.send(b.gcs.param_set_encode(1, 1, b"GUID_TIMEOUT", 1.5, mav.MAV_PARAM_TYPE_REAL32))
    assert r[0].param_id == "GUID_TIMEOUT" and r[0].param_value == pytest.approx(1.5)
    r = b.send(b.gcs.param_set_encode(1, 1, b"GUID_TIMEOUT", 99.0, mav.MAV_PARAM_TYPE_REAL32))
    assert r[0].param_value == pytest.approx(1.5)  # out of range: refused, value kept
    r = b.send(b.gcs.param_set_encode(1, 1, b"SYSID_THISMAV", 9, mav.MAV_PARAM_TYPE_INT16))
    assert r[0].param_value == 9 and b.fleet.autopilots[0].sysid == 1  # applies after a reboot
    assert b.send(b.gcs.param_request_read_encode(1, 1, b"NO_SUCH", -1)) == []
    # the shorter timeout now applies
    b.airborne(5.0)
    b.run(1.0, every=lambda: b.setpoint(ACCEL_ONLY, acc=(1.0, 0, 0)))
    b.run(1.4)
    v = b.truth()[1][0]
    b.run(4.0)
    assert v > 1.8 and abs(b.truth()[1][0]) < 0.2


def test_px4_parameters_are_bytewise_and_com_of_loss_t_is_settable():
    b = Bench("px4")
    r = b.send(b.gcs.param_request_read_encode(1, 1, b"MAV_SYS_ID", -1))
    assert struct.unpack("<i", struct.pack("<f", r[0].param_value))[0] == 1
    r = b.send(b.gcs.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.0, mav.MAV_PARAM_TYPE_REAL32))
    assert r[0].param_value == 2.0


def test_mission_protocol_count_upload_download_clear():
    b = Bench()
    r = b.send(b.gcs.mission_request_list_encode(1, 1, 0))
    assert r[0].get_type() == "MISSION_COUNT" and r[0].count == 0
    r = b.send(b.gcs.mission_count_encode(1, 1, 2, 0))
    assert r[0].get_type() == "MISSION_REQUEST_INT" and r[0].seq == 0
    for seq in (0, 1):
        r = b.send(b.gcs.mission_item_int_encode(1, 1, seq, 6, 16, 0, 1, 0, 0, 0, 0, 100 + seq, 200, 10.0, 0))
    assert r[0].get_type() == "MISSION_ACK" and r[0].type == mav.MAV_MISSION_ACCEPTED
    assert b.send(b.gcs.mission_request_list_encode(1, 1, 0))[0].count == 2
    item = b.send(b.gcs.mission_request_int_encode(1, 1, 1, 0))[0]
    assert item.get_type() == "MISSION_ITEM_INT" and item.x == 101
    assert b.send(b.gcs.mission_clear_all_encode(1, 1, 0))[0].type == mav.MAV_MISSION_ACCEPTED
    assert b.send(b.gcs.mission_request_list_encode(1, 1, 0))[0].count == 0


# ---- bad input ------------------------------------------------------------------------------------

def test_bad_input_is_counted_and_ignored_and_the_vehicle_keeps_flying():
    b = Bench()
    b.airborne(10.0)
    b.run(1.0, every=lambda: b.setpoint(VEL_ONLY, vel=(2.0, 0, 0)))
    good = b.gcs.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(b.gcs)
    c = b.fleet.autopilots[0].counters
    before = c.as_dict()
    assert b.raw(good[:-5]) == []  # truncated
    assert c.truncated == before["truncated"] + 1
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert b.raw(bytes(bad_crc)) == []
    assert c.bad_crc == before["bad_crc"] + 1
    rng = np.random.default_rng(0)
    junk = bytes(v for v in rng.integers(0, 256, 500, dtype=np.uint8) if v not in (0xFD, 0xFE))
    assert b.raw(junk) == []
    assert c.garbage_bytes >= before["garbage_bytes"] + 400
    # an unknown message id (not in the dialect) with a valid frame layout
    payload = b"\x01\x02\x03"
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, 0xBEEF, 0x7F)
    assert b.raw(hdr + payload + b"\x00\x00") == []
    assert c.unknown_id == before["unknown_id"] + 1
    # addressed to another system
    other = b.gcs.command_long_encode(77, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
    assert b.send(other) == []
    assert c.other_sysid == before["other_sysid"] + 1 and b.fleet.vehicle(0).armed
    # a datagram mixing all of it with a good command still gets the good one through
    assert any(m.get_type() == "COMMAND_ACK" for m in b.raw(junk[:50] + good))
    b.run(2.0, every=lambda: b.setpoint(VEL_ONLY, vel=(2.0, 0, 0)))
    assert b.truth()[1][0] == pytest.approx(2.0, abs=0.05)
    assert b.fleet.stats.total.bad >= 5 and b.fleet.autopilots[0].internal_errors == 0


@pytest.mark.slow
def test_the_setpoint_fast_path_flies_exactly_like_pymavlinks_path():
    """A datagram of nothing but acceleration setpoints skips pymavlink (the ground station's
    stream at 20 Hz x 1,000 vehicles); the same setpoints behind a HEARTBEAT in one datagram go
    through pymavlink. Both vehicles must end in the same state, counters included."""
    fast, slow = Bench(), Bench()
    for b in (fast, slow):
        b.airborne(10.0)
    hb = fast.gcs.heartbeat_encode(6, 8, 0, 0, 0)

    def stream(b: Bench, via_pymavlink: bool) -> None:
        t = b.eng.t_s
        sp = b.gcs.set_position_target_local_ned_encode(
            int(t * 1000), b.sysid(), 1, mav.MAV_FRAME_LOCAL_NED, ACCEL_ONLY,
            0, 0, 0, 0, 0, 0, math.sin(t), -0.5, math.nan if 2.0 < t % 5 < 2.2 else 0.1, 0, 0)
        data = (hb.pack(b.gcs) if via_pymavlink else b"") + sp.pack(b.gcs)
        b.raw(data)

    for b, via in ((fast, False), (slow, True)):
        b.run(4.0, every=lambda b=b, via=via: stream(b, via), period_s=0.05)
    s_f, s_s = fast.fleet.state, slow.fleet.state
    for name in ("pos_sp", "vel_sp", "acc_sp", "use_pos", "use_vel", "use_acc"):
        np.testing.assert_array_equal(getattr(s_f, name), getattr(s_s, name), err_msg=name)
    np.testing.assert_allclose(fast.truth()[0], slow.truth()[0], atol=1e-9)
    np.testing.assert_allclose(fast.truth()[1], slow.truth()[1], atol=1e-9)
    assert fast.truth()[1][1] == pytest.approx(-0.5 * 4.0, abs=0.3)  # the setpoints did act
    c_f, c_s = fast.fleet.autopilots[0].counters, slow.fleet.autopilots[0].counters
    assert c_f.bad == c_s.bad == 0 and c_s.packets - c_f.packets == 80  # the heartbeats
    # addressed to another system: counted, not applied, on the fast path too
    before = c_f.other_sysid
    fast.raw(fast.gcs.set_position_target_local_ned_encode(
        0, 77, 1, mav.MAV_FRAME_LOCAL_NED, ACCEL_ONLY, 0, 0, 0, 0, 0, 0, 5.0, 5.0, 0, 0, 0).pack(fast.gcs))
    assert c_f.other_sysid == before + 1 and s_f.acc_sp[0][0] != 5.0
    # the guided timeout still runs off the fast path's setpoints: 3 s on, then a brake to a stop
    fast.run(8.0)
    assert np.linalg.norm(fast.truth()[1]) < 0.1


# ---- the GCS-loss failsafe (vehicle_sim.failsafe) -------------------------------------------------

def _gcs_heartbeat(b: Bench, sysid: int = 255, mav_type: int = mav.MAV_TYPE_GCS) -> None:
    hb = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    b.raw(hb.heartbeat_encode(mav_type, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE).pack(hb))


def _set_param(b: Bench, name: str, value: float, ptype: int) -> float:
    if b.fleet.flavour is PX4 and ptype != mav.MAV_PARAM_TYPE_REAL32:
        value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
    (echo,) = b.send(b.gcs.param_set_encode(1, 1, name.encode(), value, ptype))
    assert echo.param_id == name
    if b.fleet.flavour is PX4 and ptype != mav.MAV_PARAM_TYPE_REAL32:
        return float(struct.unpack("<i", struct.pack("<f", echo.param_value))[0])
    return echo.param_value


def _mode(b: Bench) -> str:
    return b.fleet.autopilots[0].mode.name


def test_gcs_failsafe_defaults_are_the_autopilots_own_off_with_5_and_10_s_timeouts():
    ap = Bench().fleet.autopilots[0].params
    assert (ap["FS_GCS_ENABLE"], ap["FS_GCS_TIMEOUT"], ap["SYSID_MYGCS"]) == (0, 5.0, 255)
    px = Bench("px4").fleet.autopilots[0].params
    assert (px["NAV_DLL_ACT"], px["COM_DL_LOSS_T"]) == (0, 10)


@pytest.mark.slow
def test_ardupilot_without_fs_gcs_enable_hovers_armed_when_the_gcs_goes_silent():
    b = Bench()
    _gcs_heartbeat(b)
    b.airborne(8.0)
    b.run(30.0)
    assert b.fleet.autopilots[0].armed and _mode(b) == "GUIDED"
    assert b.truth()[0][2] == pytest.approx(-8.0, abs=0.3)


@pytest.mark.slow
def test_ardupilot_fs_gcs_land_pauses_then_lands_and_disarms_after_fs_gcs_timeout():
    b = Bench()
    assert _set_param(b, "FS_GCS_ENABLE", 5, mav.MAV_PARAM_TYPE_INT8) == 5
    assert _set_param(b, "FS_GCS_TIMEOUT", 3.0, mav.MAV_PARAM_TYPE_REAL32) == 3.0
    b.airborne(8.0)
    b.run(2.0, every=lambda: _gcs_heartbeat(b), period_s=1.0)
    last_hb = b.eng.t_s - 1.0
    b.run(1.5)
    assert _mode(b) == "GUIDED"  # 2.5 s of silence: not yet
    b.run(1.0)
    assert _mode(b) == "LAND" and "GCS Failsafe" in b.texts()
    b.run(3.0)  # ArduCopter's land_with_pause: 4 s at altitude first
    assert b.truth()[0][2] == pytest.approx(-8.0, abs=0.3)
    b.run(30.0)
    ap = b.fleet.autopilots[0]
    assert not ap.armed and b.fleet.state.model.is_on_ground(0)
    assert ap.gcs.losses == 1 and ap.gcs.last_heard_s == pytest.approx(last_hb, abs=1e-6)


@pytest.mark.slow
def test_ardupilot_counts_only_heartbeats_of_sysid_mygcs_and_rtl_is_value_1():
    b = Bench()
    _set_param(b, "FS_GCS_ENABLE", 1, mav.MAV_PARAM_TYPE_INT8)
    b.airborne(8.0)
    _gcs_heartbeat(b)
    b.run(6.0, every=lambda: _gcs_heartbeat(b, sysid=254), period_s=1.0)  # another GCS
    assert _mode(b) == "RTL"


@pytest.mark.slow
def test_ardupilot_gcs_regained_clears_the_failsafe_and_keeps_the_mode():
    b = Bench()
    _set_param(b, "FS_GCS_ENABLE", 7, mav.MAV_PARAM_TYPE_INT8)  # brake or land
    b.airborne(8.0)
    _gcs_heartbeat(b)
    b.run(5.5)
    assert _mode(b) == "BRAKE"
    b.run(2.0, every=lambda: _gcs_heartbeat(b), period_s=1.0)
    assert "GCS Failsafe Cleared" in b.texts() and _mode(b) == "BRAKE"


def test_a_vehicle_that_never_heard_a_gcs_does_not_fail_safe():
    b = Bench()
    _set_param(b, "FS_GCS_ENABLE", 5, mav.MAV_PARAM_TYPE_INT8)
    b.airborne(8.0)
    b.run(10.0)
    assert _mode(b) == "GUIDED" and b.fleet.autopilots[0].gcs.losses == 0


@pytest.mark.parametrize(("act", "mode"), [(1, "HOLD"), (2, "RTL"), (3, "LAND")])
def test_px4_nav_dll_act_after_com_dl_loss_t(act, mode):
    b = Bench("px4")
    assert _set_param(b, "NAV_DLL_ACT", act, mav.MAV_PARAM_TYPE_INT32) == act
    assert _set_param(b, "COM_DL_LOSS_T", 5, mav.MAV_PARAM_TYPE_INT32) == 5
    assert _set_param(b, "COM_DL_LOSS_T", 2, mav.MAV_PARAM_TYPE_INT32) == 5  # under PX4's minimum
    _gcs_heartbeat(b, mav_type=mav.MAV_TYPE_ONBOARD_CONTROLLER)  # not a GCS: does not count
    assert b.fleet.autopilots[0].gcs.last_heard_s == -math.inf
    b.airborne(8.0)
    _gcs_heartbeat(b, sysid=200)  # PX4 takes any GCS
    b.run(4.9)
    assert "Connection to ground station lost" not in b.texts() and b.fleet.autopilots[0].gcs.losses == 0
    b.run(0.3)
    assert _mode(b) == mode and "Connection to ground station lost" in b.texts()


def test_px4_nav_dll_act_disarm():
    b = Bench("px4")
    _set_param(b, "NAV_DLL_ACT", 6, mav.MAV_PARAM_TYPE_INT32)
    b.airborne(8.0)
    _gcs_heartbeat(b)
    b.run(11.0)
    assert not b.fleet.autopilots[0].armed
