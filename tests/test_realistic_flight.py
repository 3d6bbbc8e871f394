"""Flying autopilots as they are: the velocity reference, the start from where the fleet is,
the vehicles that cannot follow, and whole flights on vehicle-sim's fitted ArduCopter and PX4.

Pure tests first (arrays in, arrays out), then offline flights through the autopilot models
(no MAVLink), then live flights over loopback UDP against vehicle-sim from several starts.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from hostspeed import affordable_speedup

from gcs_swarm.autopilots import PX4, profile_for
from gcs_swarm.control.feedforward import VelocityReference, lead_limit_mps
from gcs_swarm.control.timescale import (
    LOOP_LATENCY_S,
    default_omega_max,
    loop_latency_for,
)
from gcs_swarm.flight import FollowMonitor, launch_assignment
from gcs_swarm.flight.fly import LinkDelay
from gcs_swarm.flightlog import summarize
from gcs_swarm.live import FlyOptions
from gcs_swarm.live.demo import fly_demo, start_homes
from gcs_swarm.mission import load_mission, with_loop_latency
from gcs_swarm.mission.feasibility import omega_max_of
from gcs_swarm.offline import simulate

ROOT = Path(__file__).resolve().parents[1]
SEVEN = ROOT / "missions" / "seven_real.yaml"


# ---- the velocity reference -------------------------------------------------------------------

def test_the_reference_integrates_what_was_sent_as_the_autopilot_does():
    ref = VelocityReference(1, max_speed_mps=8.0, max_lead_mps=5.0)
    one = np.array([True])
    v, a = ref.update(0.0, [[1.0, 0.0, 0.0]], [[0.5, 0.0, 0.0]], one)
    assert v[0].tolist() == [0.5, 0.0, 0.0]  # starts from the measured velocity
    v, a = ref.update(0.05, [[-2.0, 0.0, 0.0]], [[0.5, 0.0, 0.0]], one)
    assert v[0, 0] == pytest.approx(0.55)  # moved on with the acceleration sent *before*
    assert a[0, 0] == -2.0  # the new one is the feed-forward


def test_the_reference_restarts_after_a_gap_and_never_winds_up():
    ref = VelocityReference(1, max_speed_mps=8.0, max_lead_mps=1.0, max_gap_s=0.5)
    one = np.array([True])
    for k in range(40):  # the vehicle does not move, however hard it is pushed
        v, _ = ref.update(0.05 * k, [[3.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]], one)
    assert v[0, 0] == pytest.approx(1.0)  # anti-windup: at most max_lead ahead
    assert ref.lead_mps[0] > 1.0  # and it says by how much it was held back
    v, _ = ref.update(10.0, [[0.0, 0.0, 0.0]], [[0.2, 0.0, 0.0]], one)
    assert v[0, 0] == pytest.approx(0.2)  # after a gap: from the measured velocity again
    ref2 = VelocityReference(1, max_speed_mps=2.0, max_lead_mps=50.0)
    for k in range(100):
        v, _ = ref2.update(0.05 * k, [[3.0, 0.0, 0.0]], v if k else [[0.0, 0.0, 0.0]], one)
    assert np.linalg.norm(v[0]) == pytest.approx(2.0)  # the speed limit


def test_drag_feed_forward_is_added_per_vehicle():
    ref = VelocityReference(2, max_speed_mps=8.0, max_lead_mps=5.0, drag_per_s=[0.0, 0.78])
    _, a = ref.update(0.0, [[0.0, 0.0, 0.0]] * 2, [[3.0, 0.0, 0.0]] * 2, np.array([True, True]))
    assert a[0, 0] == 0.0 and a[1, 0] == pytest.approx(0.78 * 3.0)
    with pytest.raises(ValueError, match="drag_per_s"):
        VelocityReference(1, max_speed_mps=8.0, max_lead_mps=1.0, drag_per_s=-1.0)


def test_the_compiled_reference_is_the_numpy_one():
    """update() is one compiled loop; update_vectorised() its numpy twin: the same references,
    feed-forwards, leads and state over a random flight with rows skipped, gaps, drag and
    measurements lost (NaN) or absurd (inf)."""
    rng = np.random.default_rng(4)
    n = 12
    kw = dict(max_speed_mps=6.0, max_lead_mps=1.5, max_gap_s=0.3, drag_per_s=np.where(rng.random(n) < 0.5, 0.0, 0.7))
    fast, twin = VelocityReference(n, **kw), VelocityReference(n, **kw)
    t = 0.0
    for k in range(300):
        t += 0.05 if k % 37 else 0.6  # now and then a gap longer than max_gap_s
        acc = rng.normal(0, 3, (n, 3))
        meas = rng.normal(0, 4, (n, 3))
        meas[rng.random(n) < 0.05] = np.nan
        meas[rng.random(n) < 0.02, 1] = np.inf
        rows = rng.random(n) < 0.8
        v1, a1 = fast.update(t, acc, meas, rows)
        v2, a2 = twin.update_vectorised(t, acc, meas, rows)
        np.testing.assert_allclose(v1, v2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a1, a2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fast.lead_mps, twin.lead_mps, rtol=1e-12)
    assert fast.update(t, acc, meas, np.zeros(n, bool))[1] is not None


def test_the_time_scaling_cap_allows_for_the_loops_delay():
    assert default_omega_max(0.15, 0.05) == pytest.approx(0.5 / (0.2 + LOOP_LATENCY_S))
    assert default_omega_max(0.15, 0.05, latency_s=0.0) == pytest.approx(2.5)
    assert lead_limit_mps(3.0) == pytest.approx(1.8) and lead_limit_mps(0.1) == 0.5


# ---- the start from where the fleet is ----------------------------------------------------------

def test_the_launch_grid_is_laid_over_the_fleet_and_the_nearest_vehicle_takes_each_point():
    grid = np.array([[0.0, 0.0], [0.0, 6.0], [6.0, 0.0], [6.0, 6.0], [3.0, 3.0]])
    rng = np.random.default_rng(3)
    ground = grid[[3, 0, 4, 1, 2]] + [100.0, -50.0] + rng.normal(0, 0.3, (5, 2))
    order, origin = launch_assignment(ground, grid)
    assert origin == pytest.approx(ground.mean(axis=0) - grid.mean(axis=0))
    # the minimum sum of squares, checked against every permutation
    cost = lambda perm: float((((origin + grid) - ground[list(perm)]) ** 2).sum())  # noqa: E731
    best = min(itertools.permutations(range(5)), key=cost)
    assert cost(order) == pytest.approx(cost(best))
    assert order.tolist() == [1, 3, 4, 0, 2]
    keep, _ = launch_assignment(ground, grid, keep_order=True)  # --sysids: the roles stay
    assert keep.tolist() == list(range(5))
    with pytest.raises(ValueError, match="4 vehicles for a launch grid of 5"):
        launch_assignment(ground[:4], grid)


@pytest.mark.parametrize("start", ["grid", "line", "line:20", "scatter:4"])
def test_start_homes_shapes(start):
    m = load_mission(SEVEN)
    homes = start_homes(m, start)
    assert homes.shape == (7, 3)
    import pymap3d

    ne = np.column_stack(pymap3d.geodetic2ned(homes[:, 0], homes[:, 1], homes[:, 2], *homes[0])[:2])
    d = np.linalg.norm(ne[:, None] - ne[None], axis=2)[np.triu_indices(7, 1)]
    assert d.min() >= 2 * m.safety_radius_m
    if start.startswith("line"):
        assert d.min() == pytest.approx(float(start.partition(":")[2] or 15), rel=1e-3)
    with pytest.raises(ValueError, match="expected grid"):
        start_homes(m, "circle")


# ---- who cannot follow -----------------------------------------------------------------------

def test_a_vehicle_saturated_for_seconds_or_behind_its_reference_is_named_with_the_figure():
    mon = FollowMonitor(["a", "b", "c"], max_accel_mps2=3.0, lead_limit_mps=1.8, hold_s=2.0)
    fly = np.ones(3, dtype=bool)
    events = []
    for k in range(60):
        t = 0.05 * k
        sat = np.array([k >= 10, False, False])
        lead = np.array([0.0, 1.6 if k >= 20 else 0.1, 0.5])
        events += mon.update(t, fly, sat, lead)
    kinds = [(e.uav, e.kind) for e in events]
    assert kinds == [(0, "cannot_follow")]
    assert "saturated for 2.0 s at the 3 m/s^2 limit" in events[0].detail
    for k in range(60, 70):
        events += mon.update(0.05 * k, fly, np.array([k < 65, False, False]), np.array([0.0, 1.6, 0.0]))
    assert [(e.uav, e.kind) for e in events[1:]] == [(1, "cannot_follow"), (0, "following")]
    assert "1.6 m/s behind its velocity reference" in events[1].detail
    assert mon.laggards().startswith("slow: uav 1 (1.6 m/s behind")
    assert mon.worst_saturated_s[0] == pytest.approx(2.7)  # saturated from t = 0.5 to 3.2 s


# ---- offline flights through the autopilot models ---------------------------------------------

@pytest.mark.parametrize("plant", ["arducopter", "px4"])
@pytest.mark.slow
def test_seven_real_flies_its_deadlines_on_the_autopilot_models_with_100_ms_of_latency(plant, tmp_path):
    """What broke on the real autopilots: with telemetry 0.1 s old the prescribed-time gains,
    capped for the airframe lag alone, drove the loop unstable in the last seconds of each
    stage (metres of error). Velocity + acceleration setpoints and a cap re-planned for the
    link's measured round trip (0.2 s) fly every deadline within 5 % of the spacing."""
    # the live ground station measures the 0.2 s round trip and re-plans for it (as it does)
    kind = "px4" if plant == "px4" else "ardupilot"
    m = with_loop_latency(load_mission(SEVEN), loop_latency_for(profile_for(kind).loop_latency_s, 0.2))
    s = simulate(m, tmp_path / plant, plant=plant, setpoints="velaccel", link=LinkDelay(telemetry_s=0.1))
    tol = 0.05 * load_mission(SEVEN).spacing_m
    assert max(st["max_formation_err_m"] for st in s["stages"]) < tol
    assert s["min_pairwise_distance"]["distance_m"] >= 2.5


def test_a_mission_is_replanned_for_px4s_loop_delay():
    """The ground station re-plans for the loop delay of the autopilot it found (PX4's is its
    own: a cap of its own, every stage's clock chosen and checked again); a mission that sets its
    own cap keeps it."""
    m = load_mission(SEVEN)
    px4 = with_loop_latency(m, PX4.loop_latency_s)
    assert omega_max_of(m) == pytest.approx(0.5 / (0.15 + 0.05 + LOOP_LATENCY_S))
    assert omega_max_of(px4) == pytest.approx(1.25)  # 0.5 / (0.15 + 0.05 + 0.2)
    assert px4.control_plan().gains.omega_max_rad_s == pytest.approx(1.25)
    assert all(st.scaling is not None and st.scaling.omega_max_rad_s == pytest.approx(1.25) for st in px4.stages)
    assert px4.feasibility is not None and not px4.feasibility.refusals
    assert with_loop_latency(m, LOOP_LATENCY_S) is m
    with pytest.raises(ValueError, match="latency_s"):
        with_loop_latency(m, -1.0)


@pytest.mark.slow
def test_px4_with_its_allowance_rides_out_the_delay_that_made_it_oscillate(tmp_path):
    """Real PX4 SIH flew seven_real like its model with 0.15 s more latency: at the default cap
    the last seconds of every stage oscillated, saturated (measured: 938 uav-ticks); re-planned
    for PX4's loop delay it does not."""
    m = load_mission(SEVEN)
    before = simulate(m, tmp_path / "default", plant="px4", link=LinkDelay(telemetry_s=0.15))
    after = simulate(with_loop_latency(m, PX4.loop_latency_s), tmp_path / "px4", plant="px4",
                     link=LinkDelay(telemetry_s=0.15))
    assert before["limits"]["saturated_uav_ticks"] > 300
    assert after["limits"]["saturated_uav_ticks"] < 100
    assert max(st["max_formation_err_m"] for st in after["stages"]) < 0.5 * 0.05 * m.spacing_m


@pytest.mark.slow
def test_px4_flown_with_acceleration_only_misses_by_metres(tmp_path):
    """The measured reason for the scheme: PX4 closes no loop on an acceleration-only setpoint."""
    m = ROOT / "missions" / "quick_demo.yaml"
    bad = simulate(m, tmp_path / "acc", plant="px4", setpoints="accel")
    good = simulate(m, tmp_path / "va", plant="px4", setpoints="velaccel")
    assert bad["limits"]["saturated_uav_ticks"] > 100
    assert max(st["max_formation_err_m"] for st in good["stages"]) < 0.1
    assert good["limits"]["saturated_uav_ticks"] == 0


# ---- live flights over loopback UDP, from several starts --------------------------------------

def _fly_opts(log: Path) -> FlyOptions:
    return FlyOptions(log_dir=log, plots=False, status=False, stale_s=1.2, formup_timeout_s=240.0)


@pytest.mark.slow
@pytest.mark.flight
# ArduCopter and PX4 from a line are the real-autopilot tier's start (test_real_autopilots.py),
# PX4's re-plan before take-off is flown in memory (test_live_memory.py) and over UDP
# (test_e2e_live.py's PX4 flavour); here the scatter, the assignment's hard case
@pytest.mark.parametrize(("autopilot", "start"), [("ardupilot", "scatter:2")])
async def test_a_fleet_started_anywhere_is_assigned_formed_up_and_flies_within_tolerance(autopilot, start, tmp_path):
    speedup = affordable_speedup(6.0)  # what the host affords (tests/hostspeed.py)
    runner = await fly_demo(SEVEN, _fly_opts(tmp_path / "log"), autopilot=autopilot, speedup=speedup,
                            start=start, seed=3)
    assert runner.phase == "done"
    kinds = [e.kind for e in runner.events]
    assert "assigned" in kinds and kinds.index("assigned") < kinds.index("formed_up")
    assert not [e for e in runner.events if e.kind == "replanned"]  # ArduCopter: flown as checked
    s = summarize(tmp_path / "log")
    m = load_mission(SEVEN)
    errs = [st["max_formation_err_m"] for st in s["stages"]]
    assert max(errs) <= 0.05 * m.spacing_m, errs
    assert s["min_pairwise_distance"]["distance_m"] >= m.safety_radius_m
    live = json.loads((tmp_path / "log" / "summary.json").read_text())["live"]
    assert all("max_saturated_s" in v for v in live["vehicles"])


# ---- an estimator's velocity that disagrees with its own position ------------------------------

def test_a_biased_velocity_is_made_consistent_with_the_position():
    """PX4 SIH reports a velocity ~0.2 m/s off the derivative of its own position; the
    controller gets the velocity of the position it regulates."""
    from gcs_swarm.flight import ConsistentVelocity

    est = ConsistentVelocity(2, tau_s=1.0)
    true_v = np.array([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    bias = np.array([[0.0, 0.25, 0.0], [0.0, 0.0, 0.0]])
    pos = np.zeros((2, 3))
    out = None
    for k in range(200):  # 10 s at 20 Hz
        pos = pos + true_v * 0.05
        out = est.update(np.full(2, 0.05 * k), pos, true_v + bias, np.ones(2, dtype=bool))
    np.testing.assert_allclose(out, true_v, atol=0.01)
    # a gap (the vehicle lost and back) starts over instead of differentiating across it
    est.update(np.full(2, 30.0), pos + 50.0, true_v + bias, np.array([True, False]))
    assert np.all(est.bias_mps[0] == 0.0)


def test_vehicle_sims_px4_reports_the_velocity_bias_of_px4_sih():
    from vehicle_sim.state import FleetState

    st = FleetState(np.tile([[-35.36, 149.16, 584.0]], (20, 1)), autopilot="px4", seed=4)
    biases = []
    for k in range(1, 2001):
        st.step(0.01)
        if k % 10 == 0:
            biases.append(np.array(st.snapshot(k * 0.01).vel_ned_mps) - st.model.vel_ned_mps)
    b = np.array(biases)
    assert 0.12 < b[..., :2].std() < 0.28  # ~0.2 m/s, wandering
    assert FleetState(np.tile([[-35.36, 149.16, 584.0]], (2, 1))).vel_bias_mps == 0.0  # ArduCopter: none


def test_vehicle_sims_px4_flies_its_estimate_so_its_reported_position_wanders_off_the_setpoint():
    # as PX4 flies its EKF's velocity: the reported velocity follows a velocity setpoint, the
    # reported position moves at the setpoint minus the estimator's wandering error
    from vehicle_sim.state import FleetState

    st = FleetState(np.tile([[-35.36, 149.16, 584.0]], (20, 1)), autopilot="px4", seed=5)
    st.model.pos_ned_m[:, 2] = -20.0
    st.armed[:] = True
    v_sp = np.zeros(3)  # hold still (no airframe drag to carry)
    for i in range(20):
        st.set_targets(i, vel=v_sp)
    for _ in range(300):  # 3 s to settle
        st.step(0.01)
    rows = []
    for k in range(301, 3001):
        st.step(0.01)
        if k % 100 == 0:  # 1 Hz
            snap = st.snapshot(k * 0.01)
            rows.append((np.array(snap.pos_ned_m), np.array(snap.vel_ned_mps), st.model.vel_ned_mps.copy()))
    pos, vel, truth = (np.array([r[j] for r in rows]) for j in range(3))
    # the autopilot's loop holds its estimate near the setpoint, not the truth
    est_off = np.abs(vel[..., :2] - v_sp[:2]).mean()
    true_off = np.abs(truth[..., :2] - v_sp[:2]).mean()
    assert est_off < 0.5 * true_off and 0.08 < true_off < 0.25, (est_off, true_off)
    off = np.diff(pos, axis=0)[..., :2] - v_sp[:2]  # the position's own speed, against it
    assert 0.1 < off.std() < 0.3, off.std()
