"""The live loop's pure parts: the phase table, the control policy and the live step policy.

Arrays and fleet states in, accelerations, send masks and events out: no sockets, no event
loop, no clock but the times passed in.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_live_memory import TRIO

from gcs_swarm.control import SwarmController
from gcs_swarm.errors import FlightError
from gcs_swarm.flight import ControlPolicy, FlightKernel
from gcs_swarm.link import FleetTelemetry
from gcs_swarm.live.phases import TRANSITIONS, PhaseError, PhaseMachine
from gcs_swarm.mission import build_mission


@pytest.fixture(scope="module")
def trio():
    return build_mission(TRIO, path="trio")


# ---------------------------------------------------------------- phases
def test_a_flight_goes_through_the_phases_the_table_lists():
    m = PhaseMachine()
    for phase in ("preparing", "takeoff", "formup", "mission", "mission", "landing", "done"):
        m.go(phase)
    assert m.phase == "done"


def test_an_illegal_transition_names_both_phases_and_the_legal_ones():
    m = PhaseMachine()
    with pytest.raises(PhaseError, match=r"illegal phase transition connecting -> mission; "
                                          r"from connecting: failed, preparing"):
        m.go("mission")
    assert m.phase == "connecting"  # unchanged
    m.go("failed")
    with pytest.raises(PhaseError, match="from failed: none"):
        m.go("landing")


def test_every_phase_but_the_final_ones_can_fail_and_an_abort_lands_from_any_flying_phase():
    for phase, nxt in TRANSITIONS.items():
        assert ("failed" in nxt) == (phase not in ("done", "failed")), phase
    for phase in ("preparing", "takeoff", "formup", "mission"):
        assert "landing" in TRANSITIONS[phase]


# ---------------------------------------------------------------- the control policy
def test_the_mission_flies_the_controller_on_the_mission_clock(trio):
    policy = ControlPolicy(trio)
    pos, vel = policy.ctrl.initial_state()
    policy.start_mission(100.0)
    accel, out, t_m = policy.accel("mission", 100.5, pos, vel)
    assert t_m == 0.5 and out is not None and out.stage == 0
    np.testing.assert_array_equal(accel, out.accel_ned_mps2)
    assert [(e.kind, e.fields["name"]) for e in policy.take_events()] == [("stage_start", "form")]
    # bit for bit what the bare controller commands (so the offline flight's log is unchanged)
    np.testing.assert_array_equal(accel, SwarmController(trio).step(0.5, pos, vel).accel_ned_mps2)


def test_a_pause_stops_the_mission_clock_and_holds_where_it_found_the_swarm(trio):
    policy = ControlPolicy(trio)
    pos, _ = policy.ctrl.initial_state()
    vel = np.tile([2.0, 0.0, 0.0], (len(pos), 1))  # cruising north
    policy.start_mission(0.0)
    policy.accel("mission", 5.0, pos, vel)
    assert policy.pause(5.0) and not policy.pause(5.1)  # a second pause changes nothing
    accel, out, t_m = policy.accel("mission", 6.0, pos, vel)
    assert out is None and t_m == 5.0  # the clock stood still
    np.testing.assert_array_equal(policy.hold_ned_m, pos)
    assert np.all(accel[:, 0] < 0)  # braking the northward speed toward the hold point
    _, _, t_later = policy.accel("mission", 60.0, pos + 1.0, vel)
    assert t_later == 5.0
    np.testing.assert_array_equal(policy.hold_ned_m, pos)  # the hold point does not follow
    assert policy.resume(60.0)
    _, out, t_m = policy.accel("mission", 61.0, pos, vel)
    assert out is not None and 5.0 < t_m < 6.0  # ramped back up: less than a second flown
    assert [e.kind for e in policy.take_events()] == ["stage_start", "paused", "resumed"]


def test_the_form_up_needs_a_target_and_nobody_flying_stops_the_mission(trio):
    policy = ControlPolicy(trio)
    pos, vel = policy.ctrl.initial_state()
    with pytest.raises(FlightError, match="no target to fly to"):
        policy.accel("formup", 0.0, pos, vel)
    policy.target_ned_m = pos + np.array([0.0, 0.0, -5.0])
    accel, out, _ = policy.accel("formup", 0.0, pos, vel)
    assert out is None and np.all(accel[:, 2] < 0)  # climbing
    policy.start_mission(0.0)
    with pytest.raises(FlightError, match="every vehicle is lost"):
        policy.accel("mission", 1.0, pos, vel, np.zeros(len(pos), dtype=bool))


# ---------------------------------------------------------------- the live step
def fleet_state(pos, *, samples, rx_age_s, mode="GUIDED", t_s=0.0) -> FleetTelemetry:
    n = len(pos)
    return FleetTelemetry(pos_ned_m=np.asarray(pos, dtype=float), vel_ned_mps=np.zeros((n, 3)),
                      age_s=np.asarray(rx_age_s, dtype=float), rx_age_s=np.asarray(rx_age_s, dtype=float),
                      mode=[mode] * n, armed=np.ones(n, dtype=bool), time_s=t_s,
                      samples=np.asarray(samples, dtype=np.int64))


def live_policy(mission) -> FlightKernel:
    control = ControlPolicy(mission)
    n = mission.layout.size
    return FlightKernel(control, names=[f"sys{i + 1}" for i in range(n)], flying_modes=["GUIDED"] * n,
                      px4=np.zeros(n, dtype=bool), offset_ned_m=np.zeros(3), rate_hz=20.0, stale_s=1.0)


def test_each_vehicle_gets_one_setpoint_per_sample_and_a_keepalive_when_its_sample_is_late(trio):
    policy = live_policy(trio)
    pos, _ = policy.control.ctrl.initial_state()
    policy.control.start_mission(0.0)
    first = policy.step("mission", 0.0, fleet_state(pos, samples=[1, 1, 1], rx_age_s=[0.0] * 3), frame=True)
    assert first.send.tolist() == [True, True, True] and first.vel_ned_mps is not None
    # 50 ms later only uav 1 reported: only it is sent one
    cmd = policy.step("mission", 0.05, fleet_state(pos, samples=[1, 2, 1], rx_age_s=[0.05, 0.0, 0.05]), frame=True)
    assert cmd.send.tolist() == [False, True, False]
    assert cmd.fresh.tolist() == [False, True, False]
    # 1.5 periods after their last setpoint the silent two are owed a keepalive
    assert policy.next_keepalive_s() == pytest.approx(0.075)
    cmd = policy.step("mission", 0.076, fleet_state(pos, samples=[1, 2, 1], rx_age_s=[0.076, 0.026, 0.076]),
                      frame=False)
    assert cmd.send.tolist() == [True, False, True] and not cmd.fresh.any()
    assert cmd.max_gap_s == pytest.approx(0.076)


def test_a_vehicle_with_stale_telemetry_is_not_flown_and_is_reported_lost_then_back(trio):
    policy = live_policy(trio)
    pos, _ = policy.control.ctrl.initial_state()
    policy.control.start_mission(0.0)
    policy.step("mission", 0.0, fleet_state(pos, samples=[1, 1, 1], rx_age_s=[0.0] * 3), frame=True)
    cmd = policy.step("mission", 1.2, fleet_state(pos, samples=[30, 30, 1], rx_age_s=[0.0, 0.0, 1.2]), frame=True)
    assert cmd.flying.tolist() == [True, True, False] and not cmd.send[2]
    assert [(e.kind, e.fields["uav"]) for e in cmd.events] == [("vehicle_lost", 2)]
    assert cmd.output is not None and not cmd.output.accel_ned_mps2[2].any()  # an obstacle, no command
    cmd = policy.step("mission", 1.3, fleet_state(pos, samples=[32, 32, 2], rx_age_s=[0.0] * 3), frame=True)
    assert cmd.flying.all() and cmd.send[2]
    assert [(e.kind, e.fields["uav"]) for e in cmd.events] == [("vehicle_rejoined", 2)]


def test_a_px4_vehicle_is_sent_its_velocity_in_its_own_estimators_frame(trio):
    # PX4 flies its EKF's velocity, which runs 0.25 m/s (north) behind the derivative of the
    # position it reports: the ground station regulates that position, so it sends PX4 the
    # velocity reference minus the bias it measured; an ArduCopter (whose two agree) gets the
    # reference as it is
    control = ControlPolicy(trio)
    policy = FlightKernel(control, names=["px4", "ac1", "ac2"], flying_modes=["OFFBOARD", "GUIDED", "GUIDED"],
                        px4=np.array([True, False, False]), offset_ned_m=np.zeros(3), rate_hz=20.0,
                        stale_s=1.0)
    pos0, _ = control.ctrl.initial_state()
    control.start_mission(0.0)
    true_v = np.array([0.0, 1.0, 0.0])
    bias = np.array([0.25, 0.0, 0.0])
    cmd = None
    for k in range(60):  # 3 s at 20 Hz
        st = fleet_state(pos0 + true_v * 0.05 * k, samples=[k + 1] * 3, rx_age_s=[0.0] * 3, t_s=0.05 * k)
        st = dataclasses.replace(st, vel_ned_mps=np.tile(true_v - bias, (3, 1)), stamp_s=np.full(3, 0.05 * k),
                                 mode=["OFFBOARD", "GUIDED", "GUIDED"])
        cmd = policy.step("mission", 0.05 * k, st, frame=True)
    assert cmd is not None and cmd.vel_ned_mps is not None and cmd.send.all()
    # the controller sees the position's own velocity for the PX4 vehicle only
    np.testing.assert_allclose(cmd.vel_meas_ned_mps[0], true_v, atol=0.01)
    np.testing.assert_allclose(cmd.vel_meas_ned_mps[1:], [true_v - bias] * 2)
    np.testing.assert_allclose(cmd.vel_ned_mps[0], policy.vref.vel_ned_mps[0] - bias, atol=0.01)
    np.testing.assert_array_equal(cmd.vel_ned_mps[1:], policy.vref.vel_ned_mps[1:])


# ---------------------------------------------------------------- the overload watch
def test_the_overload_watch_judges_setpoints_per_vehicle_second_over_a_full_window():
    from gcs_swarm.live.overload import OverloadWatch

    w = OverloadWatch(20.0, window_s=3.0, min_rate_fraction=0.25)
    # a healthy loop at speed-up 2: 20 setpoints per vehicle second, fleet time twice the wall's
    for k in range(200):
        assert w.update(0.025 * k, 0.05 * k, k) is None
    assert w.rate_fraction == pytest.approx(1.0)
    # a lockstep simulator that stalls and jumps: the fleet clock jumps 1 s, the setpoints kept up
    assert w.update(5.0, 11.0, 200) is None
    # starved: 3 setpoints per vehicle second from here on
    verdict = None
    t, f, n = 5.0, 11.0, 200.0
    while verdict is None and t < 20.0:
        t, f, n = t + 0.1, f + 0.2, n + 0.6
        verdict = w.update(t, f, n)
    assert verdict is not None and "setpoints per second of their own time" in verdict, verdict
    assert w.rate_fraction < 0.25
    # a new phase starts a new window: no verdict before a full one
    w.reset()
    assert w.update(30.0, 60.0, 500) is None and w.update(31.0, 62.0, 501) is None


def test_the_overload_watch_reports_old_telemetry_but_does_not_stop_for_it():
    # a lockstep PX4 SIH that stalls looks 0.5 s old for seconds of a healthy flight
    from gcs_swarm.live.overload import OverloadWatch

    w = OverloadWatch(20.0)
    assert all(w.update(0.05 * k, 0.05 * k, k, 1.0) is None for k in range(200))
    assert w.lag_s == 1.0
