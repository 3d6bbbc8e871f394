"""The flight log: recorder round trip, summary numbers on a hand-built flight, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs_swarm.errors import FlightLogError
from gcs_swarm.flightlog import (
    COLUMNS,
    NO_STAGE,
    FlightRecorder,
    flight_grid,
    obstacle_clearance_m,
    read_flight,
    read_plan,
    summarize,
)
from gcs_swarm.swarm import ControlOutput, SwarmLayout


def make_plan(n: int, stages: list[tuple[str, float, float]], *, obstacles: list[dict] | None = None,
              targets: list[list[float]] | None = None) -> dict:
    tg = targets if targets is not None else [[0.0, 10.0 * i, 0.0] for i in range(n)]
    return {
        "mission": "hand_built",
        "safety_radius_m": 2.0,
        "max_accel_mps2": 5.0,
        "max_speed_mps": 10.0,
        "spacing_m": 10.0,
        "control_rate_hz": 2.0,
        "obstacles": obstacles or [],
        "layout": {"role": ["leader"] + ["x"] * (n - 1), "group": [0] * n},
        "stages": [{"name": name, "kind": "form", "t_start": t0, "t_deadline": td, "targets": tg}
                   for name, t0, td in stages],
    }


def output(n: int, *, accel=None, err=None, saturated=None, stage: int = 0) -> ControlOutput:
    return ControlOutput(
        accel_ned_mps2=np.zeros((n, 3)) if accel is None else np.asarray(accel, dtype=float),
        target_ned_m=np.zeros((n, 3)),
        err_m=np.zeros(n) if err is None else np.asarray(err, dtype=float),
        stage=stage,
        saturated=np.zeros(n, dtype=bool) if saturated is None else np.asarray(saturated, dtype=bool),
    )


def as_logged(x: np.ndarray, decimals: int) -> np.ndarray:
    """What the log keeps of a float: its fixed-point text read back."""
    return np.array([float(f"{v:.{decimals}f}") for v in np.ravel(x)]).reshape(np.shape(x))


# -- round trip -------------------------------------------------------------------------------


def test_round_trip_keeps_every_value_to_the_documented_precision(tmp_path):
    layout = SwarmLayout.hierarchical(2, 2)
    n = layout.size
    rng = np.random.default_rng(7)
    plan = make_plan(n, [("form", 0.0, 1.0), ("move", 1.0, 2.0)])
    ticks = []
    with FlightRecorder(tmp_path, layout, sysid=np.arange(n) + 11, plan=plan) as rec:
        for k in range(5):
            t = 0.25 * k + 1e-4 * rng.random()
            pos = rng.uniform(-5000, 5000, (n, 3))
            vel = rng.uniform(-20, 20, (n, 3))
            acc = rng.uniform(-5, 5, (n, 3))
            err = rng.uniform(0, 50, n)
            sat = rng.random(n) < 0.5
            alive = np.ones(n, dtype=bool)
            if k == 4:
                alive[3] = False
                pos[3] = np.nan
            stage = -1 if k == 0 else (0 if k < 3 else 1)
            out = output(n, accel=acc, err=err, saturated=sat, stage=stage)
            rec.record(t, pos, vel, out, None if stage < 0 else ["form", "move"][stage], alive=alive)
            ticks.append((t, pos, vel, acc, err, sat, alive, stage))
    rows = read_flight(tmp_path)
    assert rows.dtype.names == COLUMNS
    assert rows.shape == (5 * n,)
    for k, (t, pos, vel, acc, err, sat, alive, stage) in enumerate(ticks):
        r = rows[k * n:(k + 1) * n]
        assert np.all(r["tick"] == k)
        assert np.all(r["t"] == as_logged(t, 3))
        np.testing.assert_array_equal(r["uav"], np.arange(n))
        np.testing.assert_array_equal(r["sysid"], np.arange(n) + 11)
        np.testing.assert_array_equal(r["group"], layout.group)
        assert list(r["role"]) == [layout.role_name(i) for i in range(n)]
        for j, c in enumerate("xyz"):
            np.testing.assert_array_equal(r[c], as_logged(pos[:, j], 3))
            np.testing.assert_array_equal(r["v" + c], as_logged(vel[:, j], 3))
            np.testing.assert_array_equal(r[f"a{c}_cmd"], as_logged(acc[:, j], 4))
        np.testing.assert_array_equal(r["err"], as_logged(err, 4))
        assert set(r["stage"]) == {NO_STAGE if stage < 0 else ["form", "move"][stage]}
        np.testing.assert_array_equal(r["alive"], alive)
        np.testing.assert_array_equal(r["saturated"], sat)
    assert np.isnan(rows["x"][4 * n + 3])


def test_uav_index_stays_unique_past_255_vehicles(tmp_path):
    layout = SwarmLayout.hierarchical(20, 14)  # 301 uavs
    n = layout.size
    plan = make_plan(n, [("form", 0.0, 1.0)])
    with FlightRecorder(tmp_path, layout, plan=plan) as rec:
        rec.record(0.0, np.zeros((n, 3)) + np.arange(n)[:, None], np.zeros((n, 3)), output(n), "form")
    rows = read_flight(tmp_path)
    np.testing.assert_array_equal(rows["uav"], np.arange(n))
    np.testing.assert_array_equal(rows["sysid"], np.arange(n) % 255 + 1)
    assert rows["sysid"][255] == rows["sysid"][0] == 1


def test_rows_reach_the_disk_in_chunks_before_close(tmp_path):
    layout = SwarmLayout.hierarchical(1, 1)
    n = layout.size
    rec = FlightRecorder(tmp_path, layout, plan=make_plan(n, [("form", 0.0, 10.0)]),
                         flush_interval_s=1.0)
    csv_path = tmp_path / "flight.csv"
    for k in range(3):  # t = 0, 0.5, 1.0: the third tick spans 1 s and flushes the chunk
        rec.record(0.5 * k, np.zeros((n, 3)), np.zeros((n, 3)), output(n), "form")
        lines = csv_path.read_text().splitlines()
        assert len(lines) == (1 if k < 2 else 1 + 3 * n)
    rec.record(1.5, np.zeros((n, 3)), np.zeros((n, 3)), output(n), "form")
    # A crash now loses only the unflushed tick; what is on disk reads back.
    assert read_flight(tmp_path).shape == (3 * n,)
    summary = rec.close()
    assert summary is not None and summary["flight"]["ticks"] == 4
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    assert rec.close() is summary


def test_chunk_rows_bounds_the_buffer(tmp_path):
    layout = SwarmLayout.hierarchical(1, 1)
    n = layout.size
    rec = FlightRecorder(tmp_path, layout, chunk_rows=2 * n)
    for k in range(3):
        rec.record(0.001 * k, np.zeros((n, 3)), np.zeros((n, 3)), output(n), "a")
    assert len((tmp_path / "flight.csv").read_text().splitlines()) == 1 + 2 * n
    assert rec.close() is None  # no plan: rows only, no summary
    assert not (tmp_path / "summary.json").exists()


def test_a_line_cut_short_by_a_crash_is_dropped_with_a_warning(tmp_path):
    layout = SwarmLayout.hierarchical(1, 1)
    n = layout.size
    with FlightRecorder(tmp_path, layout, plan=make_plan(n, [("form", 0.0, 1.0)])) as rec:
        for k in range(2):
            rec.record(float(k), np.ones((n, 3)), np.zeros((n, 3)), output(n), "form")
    path = tmp_path / "flight.csv"
    path.write_text(path.read_text()[:-7])
    with pytest.warns(UserWarning, match=f"last line {1 + 2 * n} is incomplete"):
        rows = read_flight(tmp_path)
    assert rows.shape == (2 * n - 1,)


def test_an_error_inside_the_with_block_keeps_the_rows_and_skips_the_summary(tmp_path):
    layout = SwarmLayout.hierarchical(1, 1)
    n = layout.size
    with pytest.raises(RuntimeError, match="boom"), \
            FlightRecorder(tmp_path, layout, plan=make_plan(n, [("form", 0.0, 1.0)])) as rec:
        rec.record(0.0, np.zeros((n, 3)), np.zeros((n, 3)), output(n), "form")
        raise RuntimeError("boom")
    assert read_flight(tmp_path).shape == (n,)
    assert not (tmp_path / "summary.json").exists()


def test_recorder_refuses_bad_calls(tmp_path):
    layout = SwarmLayout.hierarchical(1, 1)
    n = layout.size
    rec = FlightRecorder(tmp_path, layout, plan=make_plan(n, [("form", 0.0, 1.0)]))
    z = np.zeros((n, 3))
    with pytest.raises(ValueError, match=r"pos_ned_m must have shape \(3, 3\), got \(2, 3\)"):
        rec.record(0.0, np.zeros((2, 3)), z, output(n), "form")
    with pytest.raises(ValueError, match="stage 'cruise' is not in the plan"):
        rec.record(0.0, z, z, output(n), "cruise")
    rec.record(1.0, z, z, output(n), "form")
    with pytest.raises(ValueError, match="must be finite and not decrease"):
        rec.record(0.5, z, z, output(n), "form")
    with pytest.raises(ValueError, match="must be finite"):
        rec.record(float("nan"), z, z, output(n), "form")
    rec.close()
    with pytest.raises(ValueError, match="is closed"):
        rec.record(2.0, z, z, output(n), "form")
    with pytest.raises(ValueError, match="sysid must have shape"):
        FlightRecorder(tmp_path / "b", layout, sysid=[1, 2])
    rec2 = FlightRecorder(tmp_path / "c", layout)
    with pytest.raises(ValueError, match="without commas"):
        rec2.record(0.0, z, z, output(n), "a,b")
    rec2.close()


# -- the summary on a hand-built flight --------------------------------------------------------


def hand_built_flight(tmp_path):
    """4 uavs (leader, co-leader, 2 followers) in a line 10 m apart, flying north at 1 m/s.

    Seven ticks at 2 Hz, t = 0 .. 3 s. Stage "form" is in force for t < 1.5 (deadline 1.5),
    "hold" from 1.5 (deadline 3.0). Planted facts:
    * t = 1.0: errs [0, 0.5, 0.25, 0.75]; uav 2 off its slot by (0.3, 0.4, 0) -> formation err 0.5
    * t = 1.5: (a "hold" tick) err 9 everywhere: must not count for "form"
    * t = 2.0: uav 3 is 2.5 m from uav 2 (the closest approach); uav 1 speed 10 (the limit)
    * t = 1.5 and 2.0: uav 2 saturated, commanding (3, 0, 4) at t = 1.5 (norm 5 = the limit)
    * t = 2.5: uav 1 lost (alive 0) on top of the leader, saturated, inside the cylinder: ignored
    * t = 3.0: errs [0.1, 0.2, 0.3, 0.05]; uav 0 at (3, 0): 5 m from the cylinder's surface
    """
    layout = SwarmLayout.hierarchical(1, 2)
    n = layout.size
    obstacles = [
        {"type": "sphere", "center_ned_m": [100.0, 20.0, -10.0], "radius_m": 5.0},
        {"type": "cylinder", "center_ned_m": [3.0, -8.0], "radius_m": 3.0},
    ]
    plan = make_plan(n, [("form", 0.0, 1.5), ("hold", 1.5, 3.0)], obstacles=obstacles)
    base = np.array([[0.0, 10.0 * i, -10.0] for i in range(n)])
    with FlightRecorder(tmp_path, layout, plan=plan) as rec:
        for k in range(7):
            t = 0.5 * k
            pos = base + np.array([t, 0.0, 0.0])
            vel = np.tile([1.0, 0.0, 0.0], (n, 1))
            acc = np.zeros((n, 3))
            err = np.full(n, 0.01)
            sat = np.zeros(n, dtype=bool)
            alive = np.ones(n, dtype=bool)
            stage = 0 if t < 1.5 else 1
            if k == 2:
                err = np.array([0.0, 0.5, 0.25, 0.75])
                pos[2] += [0.3, 0.4, 0.0]
            if k == 3:
                err[:] = 9.0
                acc[2] = [3.0, 0.0, 4.0]
                sat[2] = True
            if k == 4:
                pos[3] = pos[2] + [0.0, 2.5, 0.0]
                vel[1] = [6.0, 8.0, 0.0]
                sat[2] = True
            if k == 5:
                alive[1] = False
                pos[1] = [3.0, -8.0, -10.0]
                sat[1] = True
                acc[1] = [50.0, 0.0, 0.0]
            if k == 6:
                err = np.array([0.1, 0.2, 0.3, 0.05])
            rec.record(t, pos, vel, output(n, accel=acc, err=err, saturated=sat, stage=stage),
                       ["form", "hold"][stage], alive=alive)
    return rec.summary


def test_summary_reports_the_planted_numbers(tmp_path):
    s = hand_built_flight(tmp_path)
    assert s == summarize(tmp_path)
    assert s["mission"] == "hand_built"
    assert s["flight"] == {"ticks": 7, "uavs": 4, "t_start": 0.0, "t_end": 3.0, "min_alive": 3,
                           "lost_uavs": []}
    form, hold = s["stages"]
    assert form["t_deadline"] == 1.5 and form["t_used"] == 1.0  # the 1.5 tick is "hold"
    assert form["max_err_m"] == 0.75 and form["worst_uav"] == 3
    assert form["mean_err_m"] == pytest.approx(0.375)
    assert form["max_err_m_by_group"] == {"0": 0.0, "1": 0.75}
    assert form["max_formation_err_m"] == pytest.approx(0.5) and form["worst_formation_uav"] == 2
    assert hold["t_used"] == 3.0 and hold["max_err_m"] == 0.3 and hold["worst_uav"] == 2
    assert hold["max_formation_err_m"] == pytest.approx(0.0, abs=1e-12)

    pair = s["min_pairwise_distance"]
    assert pair["distance_m"] == pytest.approx(2.5) and pair["t"] == 2.0 and pair["uavs"] == [2, 3]
    assert pair["safety_radius_m"] == 2.0 and pair["below_safety_radius"] is False

    cl = s["min_obstacle_clearance"]
    assert cl["clearance_m"] == pytest.approx(5.0) and cl["t"] == 3.0
    assert cl["uav"] == 0 and cl["obstacle"] == 1 and cl["inside_obstacle"] is False

    lim = s["limits"]
    assert lim["max_accel_cmd_mps2"] == pytest.approx(5.0)
    assert lim["accel_limit_reached"] is True and lim["accel_limit_exceeded"] is False
    assert lim["max_speed_observed_mps"] == pytest.approx(10.0)
    assert lim["speed_limit_reached"] is True and lim["speed_limit_exceeded"] is False
    assert lim["saturated_uav_ticks"] == 2
    assert lim["ticks_with_saturation"] == 2
    assert lim["uavs_ever_saturated"] == 1


def test_min_pairwise_distance_matches_brute_force_on_a_random_flight(tmp_path):
    layout = SwarmLayout.hierarchical(3, 3)
    n = layout.size
    rng = np.random.default_rng(3)
    plan = make_plan(n, [("form", 0.0, 5.0)])
    best = (math.inf, -1, (-1, -1))
    with FlightRecorder(tmp_path, layout, plan=plan) as rec:
        for k in range(50):
            # Swarms of very different extents tick to tick, far from the origin.
            pos = rng.uniform(-1, 1, (n, 3)) * rng.choice([1.0, 30.0, 800.0]) + [5000.0, -300.0, -50.0]
            pos = np.round(pos, 3)
            alive = rng.random(n) > 0.1
            rec.record(0.1 * k, pos, np.zeros((n, 3)), output(n), "form", alive=alive)
            idx = np.flatnonzero(alive)
            d = np.linalg.norm(pos[idx, None] - pos[None, idx], axis=2) + np.eye(idx.size) * 1e9
            i, j = np.unravel_index(np.argmin(d), d.shape)
            if d[i, j] < best[0]:
                best = (d[i, j], k, (int(idx[min(i, j)]), int(idx[max(i, j)])))
    pair = rec.summary["min_pairwise_distance"]
    assert pair["distance_m"] == pytest.approx(best[0], rel=1e-12)
    assert pair["tick"] == best[1] and pair["uavs"] == list(best[2])


def test_obstacle_clearance_sphere_and_cylinders():
    obstacles = [
        {"type": "sphere", "center_ned_m": [0.0, 0.0, 0.0], "radius_m": 2.0},
        {"type": "cylinder", "center_ned_m": [10.0, 0.0], "radius_m": 1.0},
        {"type": "cylinder", "center_ned_m": [0.0, 10.0, 0.0], "radius_m": 1.0,
         "top_down_m": -20.0, "bottom_down_m": 0.0},
    ]
    pts = np.array([
        [3.0, 4.0, 0.0],      # sphere: 5 - 2 = 3
        [10.0, 4.0, -500.0],  # infinite column: 4 - 1, at any height
        [0.0, 13.0, -24.0],   # above the capped cylinder: hypot(2, 4)
        [0.0, 10.5, -19.0],   # inside it: -0.5 (nearest face: the side, 0.5 m; the top is 1 m)
        [0.0, 0.0, 0.0],      # sphere centre: -2
    ])
    cl = obstacle_clearance_m(obstacles, pts)
    assert cl.shape == (5, 3)
    assert cl[0, 0] == pytest.approx(3.0)
    assert cl[1, 1] == pytest.approx(3.0)
    assert cl[2, 2] == pytest.approx(math.hypot(2.0, 4.0))
    assert cl[3, 2] == pytest.approx(-0.5)
    assert cl[4, 0] == pytest.approx(-2.0)


def test_obstacle_clearance_is_the_controllers_geometry():
    """One geometry: the summary judges a flight against what the controller avoided."""
    from gcs_swarm.control import ObstacleSet

    obstacles = [
        {"type": "cylinder", "center_ned_m": [0.0, 10.0, 0.0], "radius_m": 1.0, "top_down_m": -20.0},
        {"type": "sphere", "center_ned_m": [5.0, -5.0, -10.0], "radius_m": 2.0},
        {"type": "cylinder", "center_ned_m": [-10.0, 0.0], "radius_m": 3.0, "top_down_m": None},
    ]
    rng = np.random.default_rng(3)
    pts = rng.uniform([-20, -15, -30], [15, 20, 5], size=(500, 3))
    ours = obstacle_clearance_m(obstacles, pts)
    ctrl, _ = ObstacleSet.from_json(obstacles).surfaces(pts)
    np.testing.assert_array_equal(ObstacleSet.from_json(obstacles).clearances_m(pts), ctrl)  # no normals, same numbers
    np.testing.assert_allclose(ours, ctrl[:, [1, 0, 2]])  # ObstacleSet lists the spheres first
    # a cylinder stands on the ground and goes on into it: a point in its footprint just below
    # the start level is inside it (no bottom face to be "under")
    legacy = [dict(obstacles[0], bottom_down_m=0.0)]
    assert obstacle_clearance_m(legacy, [[0.0, 10.5, 1.0]])[0, 0] == pytest.approx(-0.5)


def test_a_floating_cylinder_is_refused_by_name(tmp_path):
    plan = make_plan(1, [("form", 0.0, 1.0)], obstacles=[
        {"type": "cylinder", "center_ned_m": [0.0, 0.0], "radius_m": 1.0, "top_down_m": -20.0,
         "bottom_down_m": -5.0}])
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    with pytest.raises(FlightLogError, match=r"bottom_down_m must be >= 0") as info:
        read_plan(tmp_path)
    assert info.value.column == "obstacles[0].bottom_down_m"


def test_summary_json_is_always_valid_json(tmp_path):
    """The recorder is the one writer of summary.json; a live flight's figures go in as ``extra``,
    and a NaN among them is written as null, never as the non-JSON ``NaN``."""
    layout = SwarmLayout.hierarchical(1, 1)
    n = layout.size
    rec = FlightRecorder(tmp_path, layout, plan=make_plan(n, [("form", 0.0, 1.0)]))
    for k in range(3):
        rec.record(0.5 * k, np.zeros((n, 3)) + [0.0, 10.0, 0.0] * np.arange(n)[:, None],
                   np.zeros((n, 3)), output(n), "form")
    summary = rec.close(extra={"live": {"p99_ms": float("nan"), "late": np.int64(2), "inf": math.inf}})

    def refuse(name):
        raise ValueError(f"not JSON: {name}")
    on_disk = json.loads((tmp_path / "summary.json").read_text(), parse_constant=refuse)
    assert on_disk["live"] == {"p99_ms": None, "late": 2, "inf": None}
    assert math.isnan(summary["live"]["p99_ms"])  # in memory as the flight computed it
    assert {k: v for k, v in summary.items() if k != "live"} == {k: v for k, v in on_disk.items() if k != "live"}
    assert rec.close() is summary


def test_grid_fills_missing_rows_as_not_alive(tmp_path):
    hand_built_flight(tmp_path)
    plan = read_plan(tmp_path)
    rows = read_flight(tmp_path)
    keep = np.ones(rows.size, dtype=bool)
    keep[4 * 3 + 1] = False  # tick 3, uav 1 missing
    grid = flight_grid(rows[keep], plan)
    assert grid.pos_ned_m.shape == (7, 4, 3)
    assert not grid.alive[3, 1] and np.isnan(grid.pos_ned_m[3, 1]).all()
    assert grid.alive[3, 0] and grid.pos_ned_m[3, 0, 0] == 1.5
    np.testing.assert_array_equal(grid.stage, [0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(grid.role, [0, 1, 2, 2])


# -- bad input ---------------------------------------------------------------------------------


def edit_line(path, lineno: int, column: str, value: str) -> None:
    lines = path.read_text().splitlines(keepends=True)
    header = lines[0].strip().split(",")
    fields = lines[lineno - 1].rstrip("\n").split(",")
    fields[header.index(column)] = value
    lines[lineno - 1] = ",".join(fields) + "\n"
    path.write_text("".join(lines))


@pytest.mark.parametrize(
    ("lineno", "column", "value", "message"),
    [
        (5, "vx", "fast", "line 5, column 'vx': 'fast' is not a number"),
        (7, "uav", "2.5", "line 7, column 'uav': '2.5' is not an integer"),
        (3, "stage", "cruise", "line 3, column 'stage': stage 'cruise' is not a stage of plan.json"),
        (4, "role", "pilot", "line 4, column 'role': role must be one of"),
        (6, "alive", "2", "line 6, column 'alive': must be 0 or 1, got 2"),
        (9, "t", "0.1", "line 9, column 't': time must not decrease"),
    ],
)
def test_garbled_flight_csv_names_file_line_and_column(tmp_path, lineno, column, value, message):
    hand_built_flight(tmp_path)
    edit_line(tmp_path / "flight.csv", lineno, column, value)
    with pytest.raises(FlightLogError) as info:
        summarize(tmp_path)
    assert str(tmp_path / "flight.csv") in str(info.value)
    assert message in str(info.value)
    assert info.value.line == lineno and info.value.column == column


def test_flight_csv_structure_errors(tmp_path):
    hand_built_flight(tmp_path)
    path = tmp_path / "flight.csv"
    good = path.read_text()
    lines = good.splitlines(keepends=True)

    path.write_text("".join(lines[:4]) + "1,2,3\n" + "".join(lines[4:]))
    with pytest.raises(FlightLogError, match=r"line 5: expected 19 comma-separated fields, found 3"):
        read_flight(tmp_path)

    path.write_text("".join(lines[:3]) + "\n" + "".join(lines[3:]))
    with pytest.raises(FlightLogError, match=r"line 4: blank line"):
        read_flight(tmp_path)

    path.write_text(lines[0].replace(",err,", ",error,") + "".join(lines[1:]))
    with pytest.raises(FlightLogError, match=r"line 1: header lacks column\(s\) \['err'\]"):
        read_flight(tmp_path)

    path.write_text("")
    with pytest.raises(FlightLogError, match="empty file"):
        read_flight(tmp_path)

    path.write_text(lines[0] + lines[1] + lines[1])
    with pytest.raises(FlightLogError, match=r"line 3, column 'uav': uav 0 appears twice in tick 0"):
        summarize(tmp_path)

    path.unlink()
    with pytest.raises(FlightLogError, match=r"flight.csv: file not found"):
        summarize(tmp_path)


def test_extra_columns_are_ignored_and_optional_ones_defaulted(tmp_path):
    hand_built_flight(tmp_path)
    path = tmp_path / "flight.csv"
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    drop = [header.index(c) for c in ("tick", "alive", "saturated")]
    out = []
    for line in lines:
        f = [v for i, v in enumerate(line.split(",")) if i not in drop]
        out.append(",".join([*f, "extra" if line is lines[0] else "x"]))
    path.write_text("\n".join(out) + "\n")
    rows = read_flight(tmp_path)
    assert rows.dtype.names == COLUMNS
    np.testing.assert_array_equal(rows["tick"], np.repeat(np.arange(7), 4))
    assert rows["alive"].all() and not rows["saturated"].any()


def test_bad_plan_json_names_file_line_and_field(tmp_path):
    hand_built_flight(tmp_path)
    path = tmp_path / "plan.json"
    good = json.loads(path.read_text())

    text = path.read_text().splitlines()
    text[3] = text[3].rstrip(",")  # drop a comma: invalid JSON on line 5
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(FlightLogError, match=r"plan.json, line 5: not valid JSON") as info:
        read_plan(tmp_path)
    assert info.value.line == 5

    bad = json.loads(json.dumps(good))
    bad["stages"][1]["t_deadline"] = "soon"
    path.write_text(json.dumps(bad, indent=2))
    with pytest.raises(FlightLogError, match=r"column 'stages\[1\].t_deadline': must be a finite number, got 'soon'"):
        summarize(tmp_path)

    bad = json.loads(json.dumps(good))
    del bad["max_accel_mps2"]
    path.write_text(json.dumps(bad))
    with pytest.raises(FlightLogError, match=r"column 'max_accel_mps2': missing"):
        read_plan(tmp_path)

    bad = json.loads(json.dumps(good))
    bad["stages"][0]["targets"] = bad["stages"][0]["targets"][:2]
    path.write_text(json.dumps(bad))
    with pytest.raises(FlightLogError, match=r"stages\[0\].targets'.*has 2 targets, expected 4"):
        read_plan(tmp_path)

    bad = json.loads(json.dumps(good))
    bad["obstacles"][1]["type"] = "cube"
    path.write_text(json.dumps(bad))
    with pytest.raises(FlightLogError, match=r"obstacles\[1\].type'.*'cube'"):
        read_plan(tmp_path)

    path.unlink()
    with pytest.raises(FlightLogError, match=r"plan.json: file not found"):
        summarize(tmp_path)


def test_a_recorder_that_keeps_its_rows_summarises_as_the_file_reads_back(tmp_path):
    """The offline flight summarises the rows it kept instead of parsing flight.csv again: the
    summary must be the one `gcs-swarm summarize` computes from the file (rounded alike), with
    lost uavs, NaN rows, obstacles, saturation and a tick outside any stage."""
    layout = SwarmLayout.hierarchical(3, 2)
    n = layout.size
    rng = np.random.default_rng(11)
    obstacles = [{"type": "cylinder", "center_ned_m": [40.0, 5.0, 0.0], "radius_m": 3.0, "top_down_m": -25.0},
                 {"type": "sphere", "center_ned_m": [10.0, -20.0, -15.0], "radius_m": 2.5}]
    plan = make_plan(n, [("form", 0.0, 3.0), ("turn", 3.0, 6.0)], obstacles=obstacles)
    with FlightRecorder(tmp_path, layout, plan=plan, keep_rows=True, chunk_rows=n * 7) as rec:
        for k in range(70):
            pos = rng.uniform(-1, 1, (n, 3)) * [30.0, 30.0, 8.0] + [20.0, 0.0, -20.0]
            vel = rng.normal(0, 3, (n, 3))
            alive = rng.random(n) > 0.15
            if k == 33:
                pos[2] = np.nan
            out = output(n, accel=rng.normal(0, 2, (n, 3)), err=rng.uniform(0, 3, n),
                         saturated=rng.random(n) > 0.8, stage=-1 if k < 2 else int(k >= 35))
            rec.record(0.1 * k, pos, vel, out, ("form", "turn")[int(k >= 35)], alive=alive)
    # (compared as JSON text: a NaN is not equal to itself)
    assert json.dumps(rec.summary, sort_keys=True) == json.dumps(summarize(tmp_path), sort_keys=True)


def test_the_compiled_row_writer_writes_what_printf_writes():
    """flight.csv's rows come from a compiled fixed-point writer; its text must be printf's:
    random values of every magnitude the log sees, negative zero, small negatives, exact halves,
    NaN and infinities, and a value too large for fixed point (printf's route)."""
    from gcs_swarm.flightlog.rows_text import RowText, format_tick, format_tick_printf

    rng = np.random.default_rng(5)
    n = 9
    text = RowText([f",{i},{i + 1},{i % 3},{'leader' if i == 0 else 'follower'}," for i in range(n)])
    for trial in range(300):
        row = np.empty((n, 14))
        row[:, 0] = trial
        row[:, 1] = trial * 0.05
        row[:, 2:12] = rng.normal(0, 1, (n, 10)) * 10.0 ** rng.integers(-5, 5, (n, 10))
        row[:, 12] = rng.random(n) > 0.3
        row[:, 13] = rng.random(n) > 0.7
        stage = ("form", "-", "turn 2 ü")[trial % 3]
        assert format_tick(text, row, stage) == format_tick_printf(text, row, stage)
    row[:, 2:12] = 0.0
    row[0, 2:9] = [-0.0, -0.0004, 2.0625, -2.0625, 0.125, 1e13, -99999.9995]
    row[1, 2:5] = [np.nan, np.inf, -np.inf]
    assert format_tick(text, row, "form") == format_tick_printf(text, row, "form")
    row[2, 4] = 3e15  # too large for the fixed-point writer: printf writes the tick
    assert format_tick(text, row, "form") == format_tick_printf(text, row, "form")


@pytest.mark.parametrize("n", [2, 9, 40])
def test_the_compiled_closest_approach_is_the_kd_tree_one(n):
    """Up to SMALL_FLEET_MAX uavs the summary compares every pair of every tick in a compiled
    loop; the one-k-d-tree twin must find the same approach (distance, tick, pair), with uavs
    lost, unseen (NaN) and ticks with fewer than two alive."""
    from gcs_swarm.flightlog.analysis import _min_pairwise, _min_pairwise_kdtree
    from gcs_swarm.flightlog.reader import FlightGrid

    rng = np.random.default_rng(n)
    for _trial in range(10):
        t_count = 60
        pos = rng.uniform(-1, 1, (t_count, n, 3)) * rng.choice([1.0, 30.0, 800.0], (t_count, 1, 1)) + [5000.0, -300.0, -50.0]
        alive = rng.random((t_count, n)) > 0.2
        pos[rng.random((t_count, n)) < 0.05] = np.nan
        alive[:5] = False
        grid = FlightGrid(tick=np.arange(t_count), t_s=0.05 * np.arange(t_count), stage=np.zeros(t_count, dtype=np.int64),
                          pos_ned_m=pos, vel_ned_mps=np.zeros_like(pos), accel_cmd_ned_mps2=np.zeros_like(pos),
                          err_m=np.zeros((t_count, n)), alive=alive, saturated=np.zeros((t_count, n), bool),
                          group=np.zeros(n, dtype=np.int64), role=np.zeros(n, dtype=np.int8), sysid=np.arange(1, n + 1))
        assert _min_pairwise(grid) == _min_pairwise_kdtree(grid)
        grid.alive[:] = False
        assert _min_pairwise(grid) is None and _min_pairwise_kdtree(grid) is None
