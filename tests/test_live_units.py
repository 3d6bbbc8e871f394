"""The live loop's pure parts: who is flown, mission time from vehicle clocks, form-up law, status."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from gcs_swarm.control import SwarmController
from gcs_swarm.errors import ControllerError
from gcs_swarm.flight import (
    FleetTime,
    HealthTracker,
    MissionClock,
    VehicleCondition,
    goto_accel,
    settled,
)
from gcs_swarm.live import (
    FlyOptions,
    LoopStats,
    StatusPrinter,
    format_status,
    group_errors,
    launch_homes,
    min_separation,
)
from gcs_swarm.mission import load_mission
from vehicle_sim.dynamics import PointMassModel, VehicleLimits

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def test_stale_vehicle_is_lost_then_rejoins_with_hysteresis():
    h = HealthTracker(["a", "b", "c"], ["GUIDED", "GUIDED", "OFFBOARD"], stale_s=1.0)
    modes = ["GUIDED", "GUIDED", "OFFBOARD"]
    armed = np.ones(3, dtype=bool)
    assert h.update(0.0, np.array([0.1, 0.1, 0.1]), modes, armed) == []
    (ev,) = h.update(1.0, np.array([0.1, 1.2, 0.1]), modes, armed)
    assert ev.kind == "vehicle_lost" and ev.uav == 1 and "1.20 s old" in ev.detail
    assert h.flying.tolist() == [True, False, True]
    # 0.7 s is fresh for a flying vehicle but not yet for a lost one to rejoin (rejoin_s = 0.5)
    assert h.update(2.0, np.array([0.1, 0.7, 0.1]), modes, armed) == []
    (ev,) = h.update(3.0, np.array([0.1, 0.2, 0.1]), modes, armed)
    assert ev.kind == "vehicle_rejoined" and h.flying.all()
    assert h.lost_count.tolist() == [0, 1, 0]


def test_vehicle_that_left_guided_is_excluded_not_fought():
    h = HealthTracker(["a", "b"], ["GUIDED", "OFFBOARD"], stale_s=1.0)
    armed = np.ones(2, dtype=bool)
    events = h.update(0.0, np.array([0.1, 0.1]), ["LOITER", "HOLD"], armed)
    assert [e.condition for e in events] == [VehicleCondition.MODE_LEFT] * 2
    assert "not switched back" in events[0].detail and not h.flying.any()
    back, silent = h.update(1.0, np.array([0.1, np.nan]), ["GUIDED", "OFFBOARD"], np.array([True, True]))
    assert back.uav == 0 and back.kind == "vehicle_rejoined"
    assert silent.uav == 1 and silent.kind == "vehicle_lost" and "no telemetry" in silent.detail
    assert h.counts() == {"flying": 1, "lost": 1, "mode_left": 0, "disarmed": 0}


def test_fleet_time_aligns_boot_offsets_takes_the_median_and_never_runs_back():
    ft = FleetTime([100.0, 40.0, 7.0])  # three vehicles booted at different times
    assert ft([101.0, 41.0, 8.0]) == pytest.approx(101.0)
    assert ft([102.0, 42.0, 50.0]) == pytest.approx(102.0)  # one bad clock does not move it
    assert ft([101.5, 41.5, 8.5]) == pytest.approx(102.0)  # a clock corrected backwards: wait
    assert ft([np.nan, np.nan, np.nan]) == pytest.approx(102.0)
    with pytest.raises(ValueError, match="synchronised"):
        FleetTime([np.nan])


def test_mission_clock_pause_resume_and_jump():
    c = MissionClock()
    assert not c.started and math.isnan(c.now(5.0))
    c.start(10.0)
    assert c.now(12.5) == pytest.approx(2.5)
    c.pause(13.0)
    assert c.paused and c.now(20.0) == pytest.approx(3.0)
    c.resume(20.0)
    assert c.now(21.0) == pytest.approx(4.0)
    c.jump(21.0, 30.0)
    assert c.now(22.0) == pytest.approx(31.0)
    assert c.rate(22.0) == (1.0, 0.0)
    # a resume that ramps: the rate grows linearly from 0 to 1 over 4 s, mission time follows
    # its integral, and afterwards runs 2 s (ramp / 2) behind an unramped resume
    c.pause(22.0)
    assert c.rate(25.0) == (0.0, 0.0)
    c.resume(30.0, ramp_s=4.0)
    assert c.now(30.0) == pytest.approx(31.0) and c.rate(30.0) == (0.0, 0.25)
    assert c.now(32.0) == pytest.approx(31.0 + 0.5) and c.rate(32.0) == (0.5, 0.25)
    assert c.now(34.0) == pytest.approx(33.0) and c.rate(34.0) == (1.0, 0.0)
    assert c.now(40.0) == pytest.approx(39.0)
    ts = np.linspace(29.0, 36.0, 701)
    tm = np.array([c.now(t) for t in ts])
    assert np.all(np.diff(tm) >= 0) and np.allclose(np.gradient(tm, ts), [c.rate(t)[0] for t in ts], atol=0.02)
    with pytest.raises(ValueError, match="ramp_s"):
        c.resume(40.0, ramp_s=-1.0)


def test_goto_accel_brings_the_dynamics_model_to_rest_at_its_targets():
    limits = VehicleLimits(max_accel_mps2=3.5, max_speed_mps=8.0, accel_lag_s=0.15)
    pos0 = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [0.0, 6.0, -2.0]])
    model = PointMassModel.at_rest(pos0, limits)
    target = pos0 + np.array([0.0, 0.0, -20.0])
    dt = 0.05
    peak_speed = 0.0
    for _ in range(int(40 / dt)):
        a = goto_accel(model.pos_ned_m, model.vel_ned_mps, target, max_speed_mps=3.0, max_accel_mps2=1.75)
        assert np.all(np.linalg.norm(a, axis=1) <= 1.75 + 1e-9)
        model.step(a, dt)
        peak_speed = max(peak_speed, float(np.linalg.norm(model.vel_ned_mps, axis=1).max()))
    assert settled(model.pos_ned_m, model.vel_ned_mps, target, tol_m=0.05, speed_tol_mps=0.05).all()
    assert peak_speed <= 3.0 + 0.1
    # no overshoot past the target altitude on the way up
    assert np.all(model.pos_ned_m[:, 2] >= target[:, 2] - 0.2)


def test_status_line_and_its_figures():
    pos = np.array([[0.0, 0, 0], [3.0, 0, 0], [3.0, 4.0, 0], [np.nan, np.nan, np.nan]])
    assert min_separation(pos) == pytest.approx(3.0)
    assert min_separation(pos, alive=[True, False, True, False]) == pytest.approx(5.0)
    assert min_separation(pos[:1]) == math.inf
    group = np.array([0, 1, 1, 2])
    gerr = group_errors([0.1, 0.5, 0.2, 9.0], group, alive=[True, True, True, False])
    assert gerr[:2] == [0.1, 0.5] and math.isnan(gerr[2])  # group 2 has no live vehicle
    assert group_errors([math.nan, 0.5, 0.7, 9.0], group) == [pytest.approx(math.nan, nan_ok=True), 0.7, 9.0]
    line = format_status(mission="quick_demo", phase="mission", t_s=25.3, duration_s=58, stage="squeeze",
                         stage_index=1, stages=4, stage_progress=0.44, group_err_m=[0.1, 0.4, 0.3],
                         flying=9, total=10, lost=1, excluded=0, max_age_s=0.05, min_sep_m=1.5,
                         safety_radius_m=2.0)
    assert "[squeeze 2/4 |####------|  44%]" in line and "t=25.3/58.0s" in line
    assert "link 9/10 ok, 1 lost" in line and "BELOW SAFETY RADIUS" in line


def test_status_printer_is_sparse_into_a_pipe():
    out = io.StringIO()
    p = StatusPrinter(out, pipe_interval_s=10.0)
    assert not p.tty and p.due("formup")
    p.show("one", key="formup")
    assert not p.due("formup")  # not again within 10 s...
    assert p.due("mission")  # ...unless the phase changed
    p.message("event")
    assert out.getvalue() == "one\nevent\n"


def test_fly_options_refuse_bad_values():
    with pytest.raises(ValueError, match="rate_hz"):
        FlyOptions(rate_hz=0)
    with pytest.raises(ValueError, match="on_exit"):
        FlyOptions(on_exit="crash")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="two control periods"):
        FlyOptions(rate_hz=20, stale_s=0.05)
    with pytest.raises(ValueError, match=r"substeps must be an integer within 1\.\.100, got 0"):
        FlyOptions(substeps=0)
    with pytest.raises(ValueError, match="substeps"):
        FlyOptions(substeps=2.5)  # type: ignore[arg-type]


def test_demo_homes_put_each_uav_on_its_launch_position():
    import pymap3d

    m = load_mission("missions/quick_demo.yaml")
    homes = launch_homes(m, (-35.0, 149.0, 500.0))
    assert homes.shape == (m.layout.size, 3) and np.allclose(homes[0], (-35.0, 149.0, 500.0))
    ned = np.array(pymap3d.geodetic2ned(homes[:, 0], homes[:, 1], homes[:, 2], -35.0, 149.0, 500.0)).T
    expect = m.launch_ned_m[:, :2] - m.launch_ned_m[0, :2]
    assert np.allclose(ned[:, :2], expect, atol=1e-3) and np.allclose(ned[:, 2], 0.0, atol=1e-3)


def test_ten_percent_telemetry_loss_never_marks_a_vehicle_lost_at_one_second():
    # 20 Hz LOCAL_POSITION_NED, each sample lost with p = 0.1: a loss only makes the previous
    # sample 50 ms older, so ages stay far below the 1 s staleness (10 vehicles, 10 min).
    rng = np.random.default_rng(4)
    n, dt = 10, 0.05
    h = HealthTracker([f"v{i}" for i in range(n)], ["GUIDED"] * n, stale_s=1.0)
    last = np.zeros(n)
    worst = 0.0
    for k in range(1, 12000):
        t = k * dt
        last = np.where(rng.random(n) < 0.9, t, last)
        age = t - last + 0.005  # plus the link latency
        worst = max(worst, float(age.max()))
        assert h.update(t, age, ["GUIDED"] * n, np.ones(n, dtype=bool)) == []
    assert 0.2 < worst < 0.6


def test_loop_stats_report_how_far_telemetry_lags_the_vehicle_clock():
    s = LoopStats(setpoints=np.zeros(2, dtype=np.int64))
    assert math.isnan(s.as_dict()["telemetry_lag_s"]["p50"])
    s.telemetry_lag_s.extend([0.005] * 99 + [0.8])  # one stretch of a simulator falling behind
    lag = s.as_dict()["telemetry_lag_s"]
    assert lag["p50"] == pytest.approx(0.005) and lag["max"] == pytest.approx(0.8)


def _fly_with_a_pause(ramp_s: float, pause_at_s: float, hold_s: float = 5.0) -> tuple[dict[str, float], float]:
    """The live loop's pause / resume on the dynamics model, offline: fly the demo mission,
    hold in place (the runner's goto_accel) for ``hold_s`` from mission time ``pause_at_s``,
    resume with a clock ramp of ``ramp_s``; return each stage's worst error just before its
    deadline, and the tolerance."""
    m = load_mission(MISSIONS / "quick_demo.yaml")
    ctrl = SwarmController(m)
    pos, vel = ctrl.initial_state()
    model = PointMassModel.at_rest(pos, m.limits)
    model.vel_ned_mps[:] = vel
    dt = 1.0 / m.control_rate_hz
    clock = MissionClock()
    clock.start(0.0)
    deadlines = {s.name: s.t_start_s + s.duration_s for s in m.stages}
    err: dict[str, float] = {}
    f, hold, paused_f, resumed = 0.0, None, 0.0, False
    while (t_m := clock.now(f)) < m.duration_s:
        if not clock.paused and not resumed and t_m >= pause_at_s:
            clock.pause(f)
            paused_f = f
        p, v = model.pos_ned_m.copy(), model.vel_ned_mps.copy()
        if clock.paused:
            hold = p.copy() if hold is None else hold
            a = goto_accel(p, v, hold, max_speed_mps=3.0, max_accel_mps2=0.5 * m.limits.max_accel_mps2)
            if f - paused_f >= hold_s:
                clock.resume(f, ramp_s=ramp_s)
                resumed = True
        else:
            r, r_dot = clock.rate(f)
            out = ctrl.step(t_m, p, v, time_rate=r, time_rate_dot=r_dot)
            a = out.accel_ned_mps2
            for name, d in deadlines.items():
                if d - 0.25 <= t_m < d:  # the last ticks of the stage
                    err[name] = float(out.err_m.max())
        model.step(a, dt)
        f += dt
    return err, m.deadline_tolerance_m


@pytest.mark.parametrize("pause_at_s", [22.0, 35.0])  # mid 'squeeze', mid 'restore'
def test_a_mission_paused_mid_stage_and_resumed_still_meets_its_deadlines(pause_at_s):
    m = load_mission(MISSIONS / "quick_demo.yaml")
    ramp = m.route.speed_mps / m.route.accel_mps2  # what MissionRunner.resume uses
    err, tol = _fly_with_a_pause(ramp, pause_at_s)
    assert set(err) == {s.name for s in m.stages}
    assert max(err.values()) <= tol, err
    # resuming straight at cruise speed (no ramp) jolts the formation: a deadline is missed
    # or nearly so (0.19 m and 0.6 m against 0.3 m, measured)
    jolted, _ = _fly_with_a_pause(0.0, pause_at_s)
    assert max(jolted.values()) > 0.5 * tol and max(jolted.values()) > 5 * max(err.values()), (jolted, err)


def test_controller_follows_a_route_reference_whose_clock_runs_slow():
    """With the mission clock at rate r (and r'), the leader's feed-forward is the route's
    motion in physical time: r v and r^2 a + r' v (chain rule)."""
    m = load_mission(MISSIONS / "quick_demo.yaml")
    ctrl = SwarmController(m, time_scaling=False)
    t = 2.0  # accelerating from rest: a != 0
    p_ref, v_ref, a_ref, _ = m.route.state(t)
    pos, vel = ctrl.initial_state()
    pos = pos - pos[0] + np.array(p_ref)
    for r, r_dot in ((1.0, 0.0), (0.5, 0.2)):
        vel = np.tile(r * np.array(v_ref), (len(pos), 1))
        out = SwarmController(m, time_scaling=False).step(t, pos, vel, time_rate=r, time_rate_dot=r_dot)
        np.testing.assert_allclose(out.accel_ned_mps2[0], r**2 * np.array(a_ref) + r_dot * np.array(v_ref),
                                   atol=1e-9)
    with pytest.raises(ControllerError, match="time_rate"):
        ctrl.step(t, pos, vel, time_rate=-1.0)


def _form_up_crossing(guarded: bool) -> tuple[float, bool, float]:
    """10 vehicles at altitude fly to start points mirrored through a common centre: every
    straight path crosses the others there. Returns (closest pair [m], all settled, time [s])."""

    m = load_mission(MISSIONS / "quick_demo.yaml")
    ctrl = SwarmController(m)
    n = m.layout.size
    ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False) + 0.05 * np.arange(n)  # a little asymmetry
    start = np.column_stack((25 * np.cos(ang), 25 * np.sin(ang), np.full(n, -20.0)))
    target = np.column_stack((-start[:, 0], -start[:, 1], start[:, 2]))
    model = PointMassModel.at_rest(start, VehicleLimits(max_accel_mps2=m.limits.max_accel_mps2,
                                                        max_speed_mps=m.limits.max_speed_mps,
                                                        accel_lag_s=m.limits.accel_lag_s))
    dt, closest = 0.05, math.inf
    for k in range(int(180 / dt)):
        pos, vel = model.pos_ned_m, model.vel_ned_mps
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(n) * 1e9
        closest = min(closest, float(d.min()))
        if settled(pos, vel, target, tol_m=1.0, speed_tol_mps=0.3).all():
            return closest, True, k * dt
        acc = goto_accel(pos, vel, target, max_speed_mps=3.0, max_accel_mps2=0.5 * m.limits.max_accel_mps2)
        if guarded:  # as MissionRunner does in form-up
            acc = ctrl.guard(pos, vel, acc, closing_speed_mps=6.0)
        model.step(acc, dt)
    return closest, False, 180.0


def test_form_up_from_anywhere_keeps_the_safety_radius_where_straight_paths_would_collide():
    bare, _, _ = _form_up_crossing(guarded=False)
    closest, ok, t = _form_up_crossing(guarded=True)
    m = load_mission(MISSIONS / "quick_demo.yaml")
    assert bare < 0.5 * m.safety_radius_m  # without it they would collide at the centre
    assert closest > m.safety_radius_m, f"closest pair {closest:.2f} m"
    assert ok, "the guarded form-up did not settle"
    print(f"form-up through a common centre: closest {bare:.2f} m bare, {closest:.2f} m guarded, settled in {t:.0f} s")


def test_guard_leaves_unknown_vehicles_alone_and_treats_lost_ones_as_obstacles():
    m = load_mission(MISSIONS / "quick_demo.yaml")
    ctrl = SwarmController(m)
    n = m.layout.size
    pos = np.column_stack((np.arange(n) * 20.0, np.zeros(n), np.full(n, -20.0)))
    pos[1] = pos[0] + (1.0, 0.0, 0.0)  # uav 1 (lost) sits 1 m from uav 0
    pos[2] = np.nan  # never heard of
    vel = np.zeros((n, 3))
    acc = np.zeros((n, 3))
    alive = np.ones(n, dtype=bool)
    alive[1] = False
    out = ctrl.guard(pos, vel, acc, alive=alive)
    assert out[0, 0] < -0.5 * m.limits.max_accel_mps2  # pushed away from the lost one...
    np.testing.assert_array_equal(out[1], 0.0)  # ...which is not commanded
    np.testing.assert_array_equal(out[2], 0.0)
    np.testing.assert_allclose(out[3:], 0.0)  # the others are far apart
    assert np.linalg.norm(out[0]) <= m.limits.max_accel_mps2 + 1e-9
    with pytest.raises(ControllerError, match=r"guard: pos_ned_m must have shape \(10, 3\)"):
        ctrl.guard(pos[:3], vel, acc)


def test_the_mission_clock_slows_down_smoothly_and_a_pause_keeps_the_slower_rate():
    """Issue 20: the ground station's answer to vehicles that cannot follow is a slower mission
    clock: its rate ramps to the new one (continuous mission time, a finite dr/dt), a pause
    and a ramped resume come back to that rate, and retime(1.0) restores the normal one."""
    c = MissionClock()
    c.start(0.0)
    assert c.now(10.0) == pytest.approx(10.0)
    c.retime(10.0, 0.5, ramp_s=2.0)
    assert c.rate(11.0) == pytest.approx((0.75, -0.25))
    assert c.now(12.0) == pytest.approx(10.0 + 0.5 * (1.0 + 0.5) * 2.0)
    assert c.now(14.0) == pytest.approx(11.5 + 1.0) and c.rate(14.0) == (0.5, 0.0)
    c.pause(14.0)
    assert c.now(20.0) == pytest.approx(12.5) and c.rate(20.0) == (0.0, 0.0) and c.target_rate == 0.0
    c.resume(20.0, ramp_s=1.0)
    assert c.rate(20.5) == pytest.approx((0.25, 0.5)) and c.rate(22.0) == (0.5, 0.0)
    c.retime(22.0, 1.0)
    assert c.rate(23.0) == (1.0, 0.0)
    with pytest.raises(ValueError, match="rate within"):
        c.retime(23.0, 0.0)
