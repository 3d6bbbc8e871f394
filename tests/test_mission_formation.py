"""Formation geometry: Eq. 49 pattern, the bijection transform (Eq. 43-47), turning angle (Eq. 40-42)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_swarm.mission import (
    FanBijection,
    Route,
    RouteSegment,
    standard_pattern,
    turn_angle_from_chord,
)
from gcs_swarm.mission.formation import PAPER_EQ49, launch_grid, swarm_slots
from gcs_swarm.swarm import SwarmLayout


def test_six_slot_pattern_is_eq49_and_patterns_keep_unit_spacing():
    np.testing.assert_allclose(standard_pattern(6) * math.sqrt(2), PAPER_EQ49[:, :6].T)
    for n in (1, 2, 3, 4, 5, 6, 7, 12, 30, 100):
        p = standard_pattern(n)
        assert p.shape == (n, 2)
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n) * 9
        assert d.min() >= 1 - 1e-9 if n > 1 else True
        assert np.linalg.norm(p, axis=1).min() >= 1 - 1e-9  # none on the co-leader


def _real_coleaders(draw_scale, draw_rot, virtual):
    ang = np.arctan2(virtual[:, 1], virtual[:, 0]) + draw_rot
    r = np.linalg.norm(virtual, axis=1) * draw_scale
    return np.stack((r * np.cos(ang), r * np.sin(ang)), axis=1)


@settings(max_examples=60, deadline=None)
@given(scales=st.lists(st.floats(0.4, 2.5), min_size=6, max_size=6), rot=st.floats(-0.3, 0.3),
       pts=st.lists(st.tuples(st.floats(-80, 80), st.floats(-80, 80)), min_size=1, max_size=20))
def test_bijection_is_invertible_on_its_triangles(scales, rot, pts):
    virtual = standard_pattern(6) * 30.0
    real = _real_coleaders(np.array(scales), rot, virtual)
    bij = FanBijection(virtual, real)
    assert bij.triangles == 6
    # the triangles' vertices go where they should (Eq. 43: one map per triangle)
    np.testing.assert_allclose(bij.to_real_points(virtual), real, atol=1e-9)
    p = np.array(pts)
    p = p[np.linalg.norm(p, axis=1) > 1e-3]
    if len(p) == 0:
        return
    q = bij.to_real_points(p)
    np.testing.assert_allclose(bij.to_virtual_points(q), p, atol=1e-7 * (1 + np.abs(p).max()))
    # neighbouring triangles agree on their shared edge: the pieces join into one bijection
    for k in range(6):
        edge = virtual[bij.order[(k + 1) % 6]]
        np.testing.assert_allclose(bij.to_real[k] @ edge, bij.to_real[(k + 1) % 6] @ edge, atol=1e-9)


def test_bijection_refuses_a_reordering_of_coleaders():
    virtual = standard_pattern(6) * 30.0
    real = virtual[[1, 0, 2, 3, 4, 5]]
    with pytest.raises(ValueError, match="angular order"):
        FanBijection(virtual, real)


def test_virtual_control_mapped_back_equals_the_real_law_with_mapped_targets():
    """Eq. 45-46: u = T^-1 u'(T q): with isotropic gains this is the real-frame law to T^-1 slots."""
    virtual = standard_pattern(6) * 30.0
    real = virtual * [1.5, 0.5]
    bij = FanBijection(virtual, real)
    rng = np.random.default_rng(0)
    k, b = 0.3, 0.8
    for sector in range(6):
        A = bij.to_real[sector]  # virtual -> real (T^-1 of the paper)
        Tm = bij.to_virtual[sector]
        e = rng.normal(size=2)
        v = rng.normal(size=2)
        u_virtual = -k * (Tm @ e) - b * (Tm @ v)
        np.testing.assert_allclose(A @ u_virtual, -k * e - b * v, atol=1e-12)


def test_turn_angle_from_chord_is_the_arc_angle():
    route = Route(0.0, 10.0, 0.5, [RouteSegment(100.0), RouteSegment(1200.0 * math.pi / 2, 1200.0, 1)], 40.0)
    t0 = (100 + 100) / 10  # arc starts once s = 100 (ramp covers 100 m)
    for dur in (15.0, 45.0, 100.0):
        p0 = np.array(route.state(t0)[0])
        p1 = np.array(route.state(t0 + dur)[0])
        theta = turn_angle_from_chord(float(np.linalg.norm(p1 - p0)), 1200.0)
        assert theta == pytest.approx(route.heading_at(t0 + dur) - route.heading_at(t0), rel=1e-9)
        assert theta == pytest.approx(10.0 * dur / 1200.0, rel=1e-9)  # omega = V / R (Eq. 42)


def test_route_velocity_and_acceleration_are_derivatives_of_position():
    route = Route(30.0, 8.0, 0.5, [RouteSegment(50.0), RouteSegment(200.0, 150.0, -1), RouteSegment(40.0)], 20.0)
    for t in (3.0, 17.0, 25.0, 40.0, 60.0):
        h = 1e-4
        p = lambda x: np.array(route.state(x)[0])  # noqa: E731
        v = lambda x: np.array(route.state(x)[1])  # noqa: E731
        np.testing.assert_allclose(v(t), (p(t + h) - p(t - h)) / (2 * h), atol=1e-5)
        np.testing.assert_allclose(route.state(t)[2], (v(t + h) - v(t - h)) / (2 * h), atol=1e-4)


def test_launch_grid_start_paths_do_not_cross():
    layout = SwarmLayout.hierarchical(6, 6)
    slots = swarm_slots(layout, standard_pattern(6) * 30.6, standard_pattern(6) * 8.0)
    start = launch_grid(slots, 8.0)
    # synchronous straight paths start -> slot never bring two uavs closer than min(start, goal) / 2
    s = np.linspace(0, 1, 101)[:, None, None]
    path = (1 - s) * start[None] + s * slots[None]
    d = np.linalg.norm(path[:, :, None] - path[:, None, :], axis=3) + np.eye(layout.size) * 1e9
    assert d.min() > 4.0


def test_two_groups_abreast_reshape_and_fly_instead_of_a_singular_matrix(tmp_path):
    """Issue 20: the default 2-group pattern puts both co-leaders on one line through the leader,
    which determines no linear map ('Singular matrix'). The line across them is kept fixed and
    each quadrant mapped linearly: the reshape flies; slots that cross that line are refused
    naming the group and the fix."""
    from pathlib import Path

    import yaml

    from gcs_swarm.errors import MissionError
    from gcs_swarm.mission import build_mission
    from gcs_swarm.offline import simulate
    from gcs_swarm.verdict import flight_verdict

    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "missions" / "quick_demo.yaml").read_text())
    data["fleet"]["groups"] = 2
    m = build_mission(data, path="two.yaml")
    v = flight_verdict(simulate(m, tmp_path, plant="ideal"))
    assert v.ok, v.line
    b = FanBijection(np.array([[0.0, 7.5], [0.0, -7.5]]), np.array([[2.0, 9.0], [-1.0, -5.0]]))
    pts = np.random.default_rng(0).uniform(-20, 20, (200, 2))
    assert np.allclose(b.to_virtual_points(b.to_real_points(pts)), pts)  # a bijection, 4 quadrants
    data["stages"][1].pop("stretch")
    data["stages"][1]["coleader_slots_m"] = [[5, -8], [5, 8]]  # group 1 is on the right
    with pytest.raises(MissionError) as info:
        build_mission(data, path="two.yaml")
    assert info.value.field == "stages[1].coleader_slots_m"
    assert "group 1's standard slot" in str(info.value) and "swap the two slots, or use stretch" in str(info.value)
