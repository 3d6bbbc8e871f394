"""Issue 23: a mission anchored to the Earth. Its ``origin`` in WGS-84, obstacles placed in
latitude / longitude, ``check`` printing where every deadline and obstacle lies on the Earth,
``demo`` starting its fleet at the origin and ``fly`` refusing vehicles away from their slots.

Pure tests first (files and arrays in, errors and numbers out), then one live flight over
loopback UDP against vehicle-sim.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pymap3d
import pytest
import yaml
from hostspeed import affordable_speedup
from memfleet import TRIO, SimulatedTimeLoop, fly

from gcs_swarm.cli import main
from gcs_swarm.errors import FlightError, MissionError
from gcs_swarm.flightlog import read_plan, summarize
from gcs_swarm.live import FlyOptions
from gcs_swarm.live.anchoring import anchored_assignment, ground_note, launch_tolerance_m
from gcs_swarm.live.demo import fly_demo, launch_homes, start_homes
from gcs_swarm.mission import build_mission, load_mission
from gcs_swarm.mission.geo import fixed_origin
from gcs_swarm.web.mapscene import replay_origin

ROOT = Path(__file__).resolve().parents[1]
GEO = ROOT / "missions" / "quick_demo_geo.yaml"
ORIGIN = (47.397742, 8.545594, 488.0)


def _geo() -> dict:
    return yaml.safe_load(GEO.read_text())


def test_the_mast_given_in_lat_lon_lies_where_quick_demos_mast_lies_in_metres():
    geo = load_mission(GEO, check=False)
    plain = load_mission(ROOT / "missions" / "quick_demo.yaml", check=False)
    assert fixed_origin(geo) == ORIGIN
    # 1e-7 deg of the file's rounding is ~1 cm
    assert geo.obstacles.cylinder_center_ne_m == pytest.approx(plain.obstacles.cylinder_center_ne_m, abs=0.01)
    assert geo.obstacles.cylinder_top_down_m.tolist() == [-40.0]


def test_a_sphere_in_lat_lon_alt_is_placed_in_the_frame_its_altitude_above_the_origins_ground():
    data = _geo()
    lat, lon, alt = pymap3d.ned2geodetic(300.0, -40.0, -25.0, *ORIGIN)
    data["obstacles"]["items"].append({"type": "sphere", "center_latlon_alt": [float(lat), float(lon), float(alt)],
                                       "radius_m": 3})
    m = build_mission(data, check=False)
    assert m.obstacles.sphere_center_ned_m[0] == pytest.approx([300.0, -40.0, -25.0], abs=1e-3)
    assert alt == pytest.approx(ORIGIN[2] + 25.0, abs=0.01)


@pytest.mark.parametrize(("change", "field", "words"), [
    (lambda d: d.pop("origin"), "obstacles.items[0].center_latlon_deg", "the mission has no origin"),
    (lambda d: d.update(origin="home"), "obstacles.items[0].center_latlon_deg", "known only in flight"),
    (lambda d: d["obstacles"]["items"][0].update(center_latlon_deg=[91.0, 8.5]),
     "obstacles.items[0].center_latlon_deg", "latitude must be within -90..90"),
    (lambda d: d["obstacles"]["items"][0].update(center_latlon_deg=[47.0, 181.0]),
     "obstacles.items[0].center_latlon_deg", "longitude must be within -180..180"),
    (lambda d: d["obstacles"]["items"][0].update(center_ne_m=[75, 30]), "obstacles.items[0]",
     "either center_ne_m"),
    (lambda d: d["origin"].update(lat_deg=147.4), "origin.lat_deg", "less than or equal to 90"),
    (lambda d: d["origin"].pop("alt_amsl_m"), "origin.alt_amsl_m", "required field missing"),
    (lambda d: d.update(origin="hmoe"), "origin", "'home'"),
])
def test_a_bad_origin_or_lat_lon_obstacle_is_refused_naming_the_field(change, field, words):
    data = _geo()
    change(data)
    with pytest.raises(MissionError) as exc:
        build_mission(data, path="site.yaml", check=False)
    assert exc.value.field == field
    assert words in str(exc.value) and "site.yaml" in str(exc.value)


def test_check_prints_every_deadline_and_the_mast_in_latitude_and_longitude(capsys):
    assert main(["check", str(GEO), "--linear"]) == 0
    out = capsys.readouterr().out
    assert "origin (the leader's start, WGS-84): lat 47.3977420, lon 8.5455940, 488.0 m AMSL" in out
    m = load_mission(GEO, check=False)
    for st in m.stages:  # the leader at each deadline, converted back here independently
        n, e, d = m.route.state(st.t_deadline_s)[0]
        lat, lon, alt = pymap3d.ned2geodetic(n, e, d, *ORIGIN)
        assert f"{st.name:<18} {lat:>12.7f} {lon:>13.7f} {alt:>12.1f}" in out
    assert "obstacle 0 (cylinder): axis lat 47.3984165, lon 8.5459914, from 488.0 m AMSL to 528.0 m AMSL" in out
    assert main(["check", str(GEO), "--linear", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["global"]["origin"] == {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_amsl_m": 488.0}
    assert [s["name"] for s in report["global"]["stages"]] == [s.name for s in m.stages]


def test_the_demo_fleet_stands_on_its_launch_slots_around_the_origin():
    m = load_mission(GEO, check=False)
    homes = launch_homes(m)
    assert homes[0] == pytest.approx(ORIGIN)  # the leader's start is the origin
    n, e, _ = pymap3d.geodetic2ned(homes[:, 0], homes[:, 1], homes[:, 2], *ORIGIN)
    assert np.column_stack([n, e]) == pytest.approx(m.start_ned_m[:, :2], abs=1e-3)
    line = start_homes(m, "line:15")  # elsewhere starts are laid around the origin too
    assert line[0] == pytest.approx(ORIGIN)


def test_vehicles_away_from_their_slots_are_refused_by_name_and_the_rest_assigned():
    grid = np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0], [6.0, 6.0]])
    names = ["uav-a", "uav-b", "uav-c", "uav-d"]
    ground = grid[[2, 0, 3, 1]] + np.random.default_rng(1).normal(0, 0.5, (4, 2))
    order = anchored_assignment(ground, grid, names)
    assert order.tolist() == [1, 3, 0, 2]  # each slot taken by the vehicle standing on it
    assert launch_tolerance_m(grid) == 3.0
    ground[3] += [0.0, 40.0]  # uav-d carried 40 m east
    with pytest.raises(FlightError) as exc:
        anchored_assignment(ground, grid, names)
    msg = str(exc.value)
    assert "1 vehicle(s) stand farther than 3.0 m" in msg and "uav-d stands 34.3 m from the nearest launch slot (uav 3's; it lies west)" in msg
    assert "uav-a" not in msg
    # --sysids: vehicle i is uav i, and one standing on another's slot is named with its own
    with pytest.raises(FlightError, match=r"uav-a stands 6\.\d m from the slot of uav 0 \(it lies"):
        anchored_assignment(grid[[1, 0, 2, 3]], grid, names, keep_order=True)
    assert ground_note(2.0, "uav-a") == "" and "12.0 m below the mission's origin" in ground_note(-12.0, "uav-a")


def test_fly_refuses_a_fleet_standing_away_from_the_origins_slots_before_anything_arms(tmp_path):
    """The real runner against the simulator in memory (tests/memfleet.py), in simulated time:
    the trio anchored at the origin, one co-leader's vehicle carried 30 m south of its slot."""
    mission = build_mission({**TRIO, "origin": {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1], "alt_amsl_m": ORIGIN[2]}},
                            path="trio_geo")
    homes = launch_homes(mission)
    n, e, _ = mission.start_ned_m[2]
    homes[2] = pymap3d.ned2geodetic(n - 30.0, e, 0.0, *ORIGIN)
    seen: list = []

    async def watch(runner, fleet) -> None:
        seen.append(fleet)

    opts = FlyOptions(log_dir=tmp_path, plots=False, predict=False, status=False)
    with SimulatedTimeLoop() as loop, pytest.raises(FlightError) as exc:
        loop.run_until_complete(fly(mission, opts, script=watch, homes=homes))
    msg = str(exc.value)
    assert "anchored to the Earth" in msg and "1 vehicle(s)" in msg
    assert "stands 30.0 m from the nearest launch slot (uav 2's; it lies north)" in msg
    assert seen and not seen[0].armed().any()  # refused before anything armed


# ---- live: the anchored mission flown on vehicle-sim -------------------------------------------

@pytest.mark.slow
@pytest.mark.flight
async def test_an_anchored_mission_flies_from_homes_at_its_origin_and_meets_every_deadline(tmp_path):
    speedup = affordable_speedup(6.0)  # what the host affords (tests/hostspeed.py)
    log = tmp_path / "log"
    runner = await fly_demo(GEO, FlyOptions(log_dir=log, plots=False, status=False, stale_s=1.2,
                                            formup_timeout_s=240.0), speedup=speedup, seed=3)
    assert runner.phase == "done"
    assert runner.fleet is not None and runner.fleet.frame.origin == pytest.approx(ORIGIN)
    homes = json.loads((log / "homes.json").read_text())
    assert homes[0] == pytest.approx(list(ORIGIN))  # the simulated fleet stood at the origin
    s = summarize(log)
    m = load_mission(GEO)
    errs = [st["max_formation_err_m"] for st in s["stages"]]
    assert len(errs) == len(m.stages) and max(errs) <= m.deadline_tolerance_m, errs
    assert s["min_pairwise_distance"]["distance_m"] >= m.safety_radius_m
    # the replay finds where the flight was on the Earth in the log (its takeover record's frame)
    origin = replay_origin(log, read_plan(log))
    assert origin is not None and origin[:2] == pytest.approx(list(ORIGIN[:2]), abs=1e-7)
