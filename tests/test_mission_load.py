"""Mission files: the shipped missions load; bad files fail naming file, field and value."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_swarm.errors import InfeasibleStageError, MissionError
from gcs_swarm.mission import ObstacleSet, build_mission, load_mission

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def test_paper_missions_have_the_papers_fleet_and_timing():
    ob = load_mission(MISSIONS / "paper_obstacle.yaml")
    assert ob.layout.size == 43 and ob.layout.groups == 6
    assert [(s.t_start_s, s.duration_s) for s in ob.stages] == [(0, 105), (105, 115), (220, 130), (350, 80)]
    assert ob.duration_s == 430 and ob.control_rate_hz == 20
    tu = load_mission(MISSIONS / "paper_turn.yaml")
    assert [(s.t_start_s, s.duration_s) for s in tu.stages] == [
        (0, 115), (115, 45), (160, 55), (215, 25), (240, 15), (255, 50)]
    # the turning stages' angles (Eq. 40-41) add up to the route's 90 degree arc
    assert sum(s.turn_angle_rad for s in tu.stages) == pytest.approx(np.pi / 2, abs=0.01)
    for s in tu.stages[1:]:
        assert s.turn_rate_rad_s == pytest.approx(s.turn_angle_rad / s.duration_s)  # Eq. 42


def test_quick_demo_is_small_short_and_flyable_by_multirotors():
    m = load_mission(MISSIONS / "quick_demo.yaml")
    assert m.layout.size == 10 and m.duration_s < 60
    assert 3 <= m.limits.max_accel_mps2 <= 5 and m.limits.max_speed_mps <= 10 and m.spacing_m >= 5
    assert {s.kind for s in m.stages} >= {"form", "reshape", "turn"}


def _demo():
    return yaml.safe_load((MISSIONS / "quick_demo.yaml").read_text())


@pytest.mark.parametrize(("edit", "field", "value"), [
    (lambda d: d["stages"][1].__setitem__("duration_s", -3), "stages[1].duration_s", -3),
    (lambda d: d["fleet"].__setitem__("groups", "three"), "fleet.groups", "three"),
    (lambda d: d["fleet"]["limits"].__setitem__("max_accel_mps2", 0), "fleet.limits.max_accel_mps2", 0),
    (lambda d: d["stages"][0].__setitem__("kind", "hover"), "stages[0].kind", "hover"),
    (lambda d: d["fleet"].__setitem__("colour", "red"), "fleet.colour", "red"),
    (lambda d: d["obstacles"]["items"][0].__setitem__("radius_m", "big"), "obstacles.items[0].radius_m", "big"),
    (lambda d: d["stages"][2].__setitem__("t_start_s", 25), "stages[2].t_start_s", 25),
    (lambda d: d["stages"][1].pop("stretch"), "stages[1]", "squeeze"),
    (lambda d: d["stages"][1].__setitem__("stretch", [1.0, 0.2]), "stages[1]", "squeeze"),
    (lambda d: d.__setitem__("duration_s", 30), "duration_s", 30),
])
def test_bad_field_is_named_with_file_field_and_value(edit, field, value):
    data = _demo()
    edit(data)
    with pytest.raises(MissionError) as info:
        build_mission(data, path="missions/bad.yaml")
    err = info.value
    assert err.path == "missions/bad.yaml" and err.field == field and err.value == value
    assert str(err).startswith(f"missions/bad.yaml: {field}: ")


def test_missing_and_garbled_files(tmp_path):
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nfleet: [1, 2\n")
    with pytest.raises(MissionError, match=r"bad.yaml: not valid YAML at line \d+, column \d+"):
        load_mission(bad)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(MissionError, match="must be a mapping"):
        load_mission(bad)
    bad.write_bytes(b"name: \xff\xfe\n")
    with pytest.raises(MissionError, match="not UTF-8 text"):
        load_mission(bad)
    with pytest.raises(MissionError, match="not a usable file path"):
        load_mission("missions/quick\0demo.yaml")


def test_infeasible_stage_is_refused_with_the_numbers():
    data = _demo()
    data["stages"][0]["duration_s"] = 4  # form 20 m of change in 4 s
    with pytest.raises(InfeasibleStageError) as info:
        build_mission(data, path="missions/fast.yaml")
    msg = str(info.value)
    assert info.value.field == "stages[0].duration_s" and info.value.value == 4
    assert "stage 'form': needs" in msg and "m/s^2" in msg and "max_accel_mps2 3.5" in msg


def test_a_stage_through_an_obstacle_is_detoured_and_the_mission_says_so():
    data = _demo()
    data["obstacles"]["items"].append({"type": "sphere", "center_ned_m": [40, 0, -20], "radius_m": 3})
    m = build_mission(data, path="missions/wall.yaml")
    assert [d.obstacles for d in m.detours.detours] == [(0,)]  # the sphere: plan.json puts spheres first
    notes = m.feasibility.notes if m.feasibility is not None else []
    assert any(n.startswith("detour around obstacle 0: opens") for n in notes), notes


def test_obstacles_round_trip_through_json():
    m = load_mission(MISSIONS / "paper_obstacle.yaml")
    again = ObstacleSet.from_json(m.obstacles.to_json())
    pts = np.random.default_rng(0).uniform(-200, 2000, (50, 3)) * [1, 0.1, 0.05]
    np.testing.assert_allclose(again.clearance_m(pts), m.obstacles.clearance_m(pts))
    assert again.safety_distance_m == m.obstacles.safety_distance_m
    # the lower bound used to skip far uavs never exceeds the clearance
    assert np.all(m.obstacles.lower_bound_m(pts) <= m.obstacles.clearance_m(pts) + 1e-9)
