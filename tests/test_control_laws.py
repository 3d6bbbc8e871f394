"""The control laws: Eq. 48 graphs, vector offsets, safety terms and saturation."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs_swarm.control import (
    FormationGraph,
    PrescribedTimeScaling,
    barrier_accel,
    choose_a0,
    formation_accel,
    group_laplacian,
    pair_repulsion,
    saturate_with_priority,
)
from gcs_swarm.control.laws import formation_accel_vectorised
from gcs_swarm.control.obstacles import ObstacleSet
from gcs_swarm.control.repulsion import pair_repulsion_vectorised
from gcs_swarm.swarm import SwarmLayout
from vehicle_sim.dynamics import PointMassModel, VehicleLimits

EQ48 = np.array([
    [6, -1, -1, -1, -1, -1, -1],
    [-1, 3, -1, 0, 0, 0, -1],
    [-1, -1, 3, -1, 0, 0, 0],
    [-1, 0, -1, 3, -1, 0, 0],
    [-1, 0, 0, -1, 3, -1, 0],
    [-1, 0, 0, 0, -1, 3, -1],
    [-1, -1, 0, 0, 0, -1, 3],
], dtype=float)


def test_group_graph_is_eq48_and_follower_rows_match_it():
    np.testing.assert_array_equal(group_laplacian(6, 1.0), EQ48)
    layout = SwarmLayout.hierarchical(6, 6)
    g = FormationGraph.build(layout, mutual_weight=1.0)
    M = g.dense_M()
    grp = np.flatnonzero(layout.group == 3)  # co-leader then its 6 followers
    np.testing.assert_array_equal(M[np.ix_(grp[1:], grp)], EQ48[1:])
    # followers talk to nobody outside their group (other groups are obstacles to them)
    outside = np.setdiff1d(np.arange(layout.size), grp)
    assert not M[np.ix_(grp[1:], outside)].any()
    # co-leaders: leader + ring of co-leaders only
    cl = layout.coleader[1:]
    assert set(np.flatnonzero(M[cl[0]])) == {0, cl[0], cl[1], cl[-1]}


def _slots(layout):
    rng = np.random.default_rng(1)
    s = np.zeros((layout.size, 3))
    s[1:, :2] = rng.normal(0, 20, (layout.size - 1, 2))
    return s


def test_vector_offsets_pin_the_formation_rotation_a_distance_law_would_not():
    layout = SwarmLayout.hierarchical(3, 3)
    g = FormationGraph.build(layout)
    slots = _slots(layout)
    at_slots = slots + np.array([5.0, -3.0, -20.0])
    u = formation_accel(at_slots - slots, np.zeros_like(slots), g, 1.0, 1.0, 0.0)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)
    # the same formation rotated 90 degrees about the leader has all pair distances right ...
    rot = slots @ np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1.0]])
    d = lambda p: np.linalg.norm(p[:, None] - p[None], axis=2)  # noqa: E731
    np.testing.assert_allclose(d(rot), d(slots), atol=1e-9)
    # ... but is not an equilibrium of the vector-offset law
    u = formation_accel(rot - slots, np.zeros_like(slots), g, 1.0, 1.0, 0.0)
    assert np.abs(u).max() > 1.0


def test_damping_is_relative_to_the_leader_so_a_moving_formation_does_not_lag():
    layout = SwarmLayout.hierarchical(2, 2)
    g = FormationGraph.build(layout)
    slots = _slots(layout)
    moving = np.tile([8.0, 2.0, 0.0], (layout.size, 1))
    u = formation_accel(slots * 0 + 1.0, moving, g, 0.1, 0.6, 0.0)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(err=arrays(np.float64, (10, 2), elements=st.floats(-15, 15)), T=st.floats(10, 60))
def test_random_feasible_initial_errors_converge_by_the_deadline(err, T):
    layout = SwarmLayout.hierarchical(3, 2)
    g = FormationGraph.build(layout)
    w0, dt, lag = 0.05, 0.05, 0.15
    e = np.zeros((10, 3))
    e[1:, :2] = err[1:]
    delta = max(np.linalg.norm(e, axis=1).max(), 1e-6)
    a0, _ = choose_a0(T, omega0_rad_s=w0, omega_max_rad_s=2.5, zeta=1.0, dt_s=dt, accel_lag_s=lag,
                      residual_max=0.05 / delta)
    s = PrescribedTimeScaling(T, a0, w0, 2.5)
    model = PointMassModel.at_rest(e, VehicleLimits(max_accel_mps2=50, max_speed_mps=100, accel_lag_s=lag))
    for n in range(round(T / dt)):
        ks, bs, cs = s.gains(n * dt)
        u = formation_accel(model.pos_ned_m, model.vel_ned_mps, g, ks * w0**2, bs * 2 * w0, cs)
        model.step(u, dt)
    assert np.linalg.norm(model.pos_ned_m, axis=1).max() < 0.3  # 5 % of a 6 m spacing


@settings(max_examples=100, deadline=None)
@given(f=arrays(np.float64, (8, 3), elements=st.floats(-50, 50)), lim=st.floats(0.1, 10))
def test_saturation_keeps_direction_without_safety_terms(f, lim):
    out, sat = saturate_with_priority(np.zeros_like(f), f, lim)
    n_out = np.linalg.norm(out, axis=1)
    n_in = np.linalg.norm(f, axis=1)
    assert np.all(n_out <= lim * (1 + 1e-9))
    keep = n_in > 1e-9
    cos = np.einsum("ij,ij->i", out[keep], f[keep]) / (n_out[keep] * n_in[keep] + 1e-300)
    assert np.all((cos > 1 - 1e-9) | (n_out[keep] < 1e-12))
    clear = np.abs(n_in - lim) > 1e-9 * lim  # away from the boundary, where rounding decides
    np.testing.assert_array_equal(sat[clear], (n_in > lim)[clear])
    np.testing.assert_allclose(out[~sat], f[~sat])


@settings(max_examples=100, deadline=None)
@given(s=arrays(np.float64, (8, 3), elements=st.floats(-50, 50)),
       f=arrays(np.float64, (8, 3), elements=st.floats(-50, 50)), lim=st.floats(0.1, 10))
def test_safety_terms_are_served_first(s, f, lim):
    out, _ = saturate_with_priority(s, f, lim)
    assert np.all(np.linalg.norm(out, axis=1) <= lim * (1 + 1e-9))
    s_norm = np.linalg.norm(s, axis=1)
    has = s_norm > 1e-9
    # the formation never undoes the safety push: the output's component along it is kept
    along = np.einsum("ij,ij->i", out[has], s[has]) / s_norm[has]
    assert np.all(along >= np.minimum(s_norm[has], lim) * (1 - 1e-9) - 1e-12)
    # where safety alone reaches the limit, the output is the safety command at the limit
    big = s_norm >= lim
    if big.any():
        ref = s[big] * (lim / s_norm[big])[:, None]
        np.testing.assert_allclose(out[big], ref, atol=1e-7 * lim)


def test_barrier_grows_without_bound_toward_the_safety_radius_and_vanishes_at_sensing():
    d = np.array([2.0001, 2.01, 2.1, 3.0, 3.999, 4.0, 5.0])
    a = barrier_accel(d, np.zeros_like(d), 2.0, 4.0, 4.0)
    assert np.all(np.diff(a) <= 0)
    assert a[0] > 100 and a[5] == 0 and a[6] == 0


def test_pair_repulsion_matches_all_pairs_computation():
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 30, (60, 3))
    vel = rng.normal(0, 1, (60, 3))
    got, dmin = pair_repulsion(pos, vel, safety_radius_m=1.0, sensing_radius_m=4.0, scale_mps2=3.0)
    want = np.zeros_like(pos)
    dists = []
    for i, j in itertools.combinations(range(60), 2):
        dv = pos[i] - pos[j]
        d = np.linalg.norm(dv)
        if d >= 4.0:
            continue
        dists.append(d)
        u = dv / d
        close = -np.dot(vel[i] - vel[j], u)
        mag = barrier_accel(np.array([d]), np.array([0.0]), 1.0, 4.0, 3.0)[0]
        brk = barrier_accel(np.array([d]), np.array([close]), 1.0, 4.0, 0.0)[0]
        want[i] += (mag + 0.5 * brk) * u
        want[j] -= (mag + 0.5 * brk) * u
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert dmin == pytest.approx(min(dists))


@pytest.mark.parametrize("n", [2, 7, 43, 96])
def test_the_compiled_pair_repulsion_of_a_small_swarm_is_the_kd_tree_one(n):
    """Up to SMALL_FLEET_MAX uavs pair_repulsion is a compiled loop over every pair; the k-d
    tree twin must push alike, with lost uavs, position uncertainty and coincident pairs."""
    rng = np.random.default_rng(n)
    for trial in range(20):
        pos = rng.uniform(0, 4.0 * n ** (1 / 3), (n, 3))
        if trial % 4 == 0:
            pos[-1] = pos[0]
        vel = rng.normal(0, 2, (n, 3))
        alive = None if trial % 3 == 0 else rng.random(n) > 0.2
        unc = None if trial % 2 == 0 else np.where(rng.random(n) < 0.1, np.nan, rng.uniform(0, 0.6, n))
        kw = dict(safety_radius_m=1.0, sensing_radius_m=5.0, scale_mps2=3.0, alive=alive, uncertainty_m=unc)
        small, d_small = pair_repulsion(pos, vel, **kw)
        tree, d_tree = pair_repulsion_vectorised(pos, vel, **kw)
        np.testing.assert_allclose(small, tree, rtol=1e-12, atol=1e-12)
        assert d_small == pytest.approx(d_tree, rel=1e-12)


@pytest.mark.parametrize("groups,followers", [(1, 1), (4, 3), (6, 6)])
def test_the_compiled_formation_law_is_the_matrix_one(groups, followers):
    """A small swarm's dense graph goes through one compiled loop; the matrix products are its
    twin: the same commands with and without lost uavs, in 3-D and for the vertical column."""
    layout = SwarmLayout.hierarchical(groups, followers)
    graph = FormationGraph.build(layout)
    rng = np.random.default_rng(groups * 10 + followers)
    n = layout.size
    for trial in range(10):
        x, v = rng.normal(0, 5, (n, 3)), rng.normal(0, 2, (n, 3))
        dead = None if trial % 2 else rng.random(n) < 0.2
        k, b, c = rng.uniform(0.1, 3.0, 3)
        np.testing.assert_allclose(formation_accel(x, v, graph, k, b, c, dead),
                                   formation_accel_vectorised(x, v, graph, k, b, c, dead), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(formation_accel(x[:, 2:], v[:, 2:], graph, k, b, 0.0, dead),
                                   formation_accel_vectorised(x[:, 2:], v[:, 2:], graph, k, b, 0.0, dead),
                                   rtol=1e-10, atol=1e-10)


def test_the_compiled_obstacle_screen_is_the_lower_bound():
    obstacles = ObstacleSet.from_json([
        {"type": "cylinder", "center_ned_m": [0.0, 0.0, 0.0], "radius_m": 4.0, "top_down_m": -20.0},
        {"type": "sphere", "center_ned_m": [30.0, 10.0, -12.0], "radius_m": 3.0}], safety_distance_m=2.0)
    pos = np.random.default_rng(2).uniform(-40, 50, (200, 3))
    pos[7] = np.nan
    for reach in (0.5, 6.0, 25.0):
        np.testing.assert_array_equal(obstacles.near_rows(pos, reach), obstacles.lower_bound_m(pos) < reach)
    assert not ObstacleSet.from_json([]).near_rows(pos, 10.0).any()


def test_head_on_pair_never_closer_than_the_safety_radius():
    """Two UAVs flown straight at each other, their formation law holding 3 m/s each, stay apart.

    The closing speed (6 m/s) can be stopped inside the band (6 - 2 m) within the limits:
    v^2 / (2 band) = 4.5 m/s^2 of relative deceleration, the pair has 2 x 4.
    """
    lim = VehicleLimits(max_accel_mps2=4.0, max_speed_mps=10.0, accel_lag_s=0.15)
    model = PointMassModel.at_rest([[0, 0, -20], [0, 30, -20]], lim)
    model.vel_ned_mps[:] = [[0, 3.0, 0], [0, -3.0, 0]]
    alive = np.ones(2, bool)
    dmin = np.inf
    for _ in range(400):
        form = -0.3 * (model.vel_ned_mps - [[0, 3, 0], [0, -3, 0]])
        safe, _ = pair_repulsion(model.pos_ned_m, model.vel_ned_mps, safety_radius_m=2.0, sensing_radius_m=6.0,
                                 scale_mps2=4.0, alive=alive)
        acc, _ = saturate_with_priority(safe, form, 4.0)
        model.step(acc, 0.05)
        dmin = min(dmin, np.linalg.norm(model.pos_ned_m[0] - model.pos_ned_m[1]))
    assert 2.0 < dmin < 6.0
