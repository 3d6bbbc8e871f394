"""Geofence (issue 22): the mission's fence from its envelope or its ``geofence:`` section, the
check's verdict, and the upload through the mission protocol to vehicle-sim over real UDP."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs_swarm.autopilots import ARDUCOPTER, PX4
from gcs_swarm.errors import MissionError
from gcs_swarm.fence import Fence, Zone, check_fence, envelope_polygon, mission_fence
from gcs_swarm.fence.items import fence_items, fence_params
from gcs_swarm.link import FleetLink
from gcs_swarm.link.codec import mavlink2 as m2
from gcs_swarm.live.geofence import GeofenceUpload
from gcs_swarm.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
SEVEN = ROOT / "missions" / "seven_real.yaml"


def _mission_with(tmp_path: Path, geofence: str) -> Path:
    text = SEVEN.read_text().split("control:")[0] + geofence
    p = tmp_path / "fenced.yaml"
    p.write_text(text)
    return p


def test_the_envelope_polygon_keeps_every_point_the_margin_inside():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(400, 2)) * [60.0, 15.0] + [80.0, 5.0]
    poly = envelope_polygon(pts, 5.0)
    assert poly.shape == (24, 2)
    d = Zone.polygon(poly).signed_distance_m(pts)
    assert d.min() >= 5.0 - 1e-9
    assert d.min() < 5.0 + 0.5  # and not much more on the tightest side


def test_the_mission_fence_is_the_predicted_paths_plus_the_margin_and_the_ceiling_over_altitude():
    m = load_mission(SEVEN)
    path = np.array([[0.0, 0.0, -15.0], [150.0, 20.0, -15.0], [160.0, 40.0, -15.2]])
    f = mission_fence(m, path)
    assert f.source == "envelope" and f.action == "rtl" and f.margin_m == 5.0
    assert f.ceiling_m == m.altitude_m + 5.0
    v = check_fence(f, path)
    assert v.ok and v.horizontal_clearance_m == pytest.approx(5.0, abs=0.01)
    assert "the plan stays inside" in v.line()
    # a vehicle 30 m off the path is outside, and said so with where
    out = check_fence(f, np.array([[150.0, 80.0, -15.0], [10.0, 0.0, -30.0]]))
    assert not out.ok and any("outside the inclusion polygon" in b for b in out.breaches)
    assert any("above the 20 m ceiling" in b for b in out.breaches)


def test_a_geofence_section_is_used_and_a_plan_leaving_it_is_refused(tmp_path):
    p = _mission_with(tmp_path, "geofence:\n  inclusion: {type: circle, center_ne_m: [60, 0], radius_m: 80}\n"
                                "  exclusions: [{type: polygon, vertices_ne_m: [[90, 30], [90, 40], [100, 40]]}]\n"
                                "  ceiling_m: 25\n  action: land\n")
    m = load_mission(p)
    f = mission_fence(m, np.zeros((1, 3)))
    assert (f.source, f.inclusion.kind, f.ceiling_m, f.action, len(f.exclusions)) == ("mission", "circle", 25, "land", 1)
    # the route runs 130 m north and turns: beyond the 140 m circle's north edge
    v = check_fence(f, np.array([[150.0, 0.0, -15.0], [95.0, 38.0, -15.0]]))
    assert not v.ok and len(v.breaches) == 2 and "exclusion zone 0" in v.breaches[1]


def test_bad_geofence_fields_are_named(tmp_path):
    p = _mission_with(tmp_path, "geofence:\n  inclusion: {type: polygon, vertices_ne_m: [[0, 0], [10, 10], [10, 0], [0, 10]]}\n"
                                "  exclusions: [{type: circle, center_ne_m: [1, 2], radius_m: 0, colour: red}]\n"
                                "  ceiling_m: 10\n  floor_m: 12\n  action: explode\n")
    with pytest.raises(MissionError) as err:
        load_mission(p)
    text = str(err.value)
    assert "geofence.inclusion: edges 0-1 and 2-3 cross" in text
    assert "geofence.exclusions[0].colour: unknown field; known fields: center_ne_m, radius_m, type" in text
    assert "geofence.exclusions[0].radius_m: Input should be greater than 0" in text
    assert "geofence.action: Input should be 'rtl', 'land', 'hold' or 'report'; got 'explode'" in text
    p = _mission_with(tmp_path, "geofence: {ceiling_m: 10, floor_m: 12}\n")
    with pytest.raises(MissionError, match=r"geofence: floor_m \(12\) must be below ceiling_m \(10\)"):
        load_mission(p)


@pytest.mark.slow  # the closed-loop prediction: ~2.5 s
def test_check_prints_the_fence_and_its_verdict(capsys):
    from gcs_swarm.cli import main

    assert main(["check", str(SEVEN)]) == 0
    out = capsys.readouterr().out
    assert "geofence (the mission envelope + 5 m; breach action rtl):" in out
    assert "ceiling 20 m, no floor above the start" in out
    assert "the plan stays inside: 5.0 m from the nearest edge, 5.0 m under the ceiling" in out


def test_the_autopilots_parameters_of_a_fence():
    f = Fence(Zone.circle([0, 0], 50), (), ceiling_m=20.0, floor_m=3.0, margin_m=5.0, action="rtl", source="mission")
    assert fence_params(ARDUCOPTER, f, ground_down_m=0.5) == {
        "FENCE_ALT_MAX": 20.5, "FENCE_ALT_MIN": 3.5, "FENCE_MARGIN": 2.0, "FENCE_ACTION": 1.0,
        "FENCE_TYPE": 13.0, "FENCE_ENABLE": 1.0}
    assert fence_params(PX4, f, ground_down_m=0.0) == {"GF_MAX_VER_DIST": 20.0, "GF_ACTION": 3.0}
    with pytest.raises(ValueError, match="ArduCopter's FENCE_ALT_MAX takes 10-1000 m"):
        fence_params(ARDUCOPTER, Fence(f.inclusion, (), 5.0, None, 5.0, "rtl", "mission"), ground_down_m=0.0)


def test_fence_items_are_lat_lon_from_the_vehicles_origin():
    f = Fence(Zone.polygon([[0, 0], [100, 0], [100, 50]]), (Zone.circle([50, 20], 5.0),), 20.0, None, 5.0, "rtl", "m")
    items = fence_items(f, mission_to_local_ne_m=[10.0, -20.0], origin=(47.0, 8.0, 400.0))
    assert [i.command for i in items] == [m2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 3 + [
        m2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION]
    assert [i.params[0] for i in items] == [3, 3, 3, 5.0]
    # the first corner: 10 m north, 20 m west of the origin (a sphere's figures, within 8 cm)
    assert items[0].x == pytest.approx(47e7 + 10 / 111_200 * 1e7, abs=10)
    assert items[0].y == pytest.approx(8e7 - 20 / (111_320 * np.cos(np.radians(47))) * 1e7, abs=10)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
async def test_the_fence_is_uploaded_read_back_and_restored_on_vehicle_sim_over_udp(flavour):
    from vehicle_sim.fleet import SimFleet

    fence = Fence(Zone.polygon([[-20, -20], [120, -20], [120, 30], [-20, 30]]), (Zone.circle([60, 0], 4.0),),
                  ceiling_m=20.0, floor_m=None, margin_m=5.0, action="land", source="mission")
    async with SimFleet(count=2, autopilot=flavour, speedup=5.0, ekf_delay_s=1.0, seed=2) as sim, \
            FleetLink.connect([f"udp://{e.host}:{e.port}" for e in sim.endpoints], expected=2,
                              command_timeout_s=0.2) as fleet:
        vehicles = await fleet.discover(timeout_s=10, settle_s=0.2)
        await fleet.request_telemetry(rate_hz=5.0)
        await fleet.wait_ready(timeout_s=20)  # the origins the fence is placed from
        kinds = [v.session.autopilot for v in vehicles]
        said: list[str] = []
        up = GeofenceUpload(fence, message=said.append)
        await up.apply(vehicles, kinds, mission_to_local_ne_m=np.zeros((2, 2)), ground_down_m=np.zeros(2))
        assert "geofence uploaded and verified on 2 vehicle(s)" in said[-1]
        for ap in sim.autopilots:
            stored = ap._missions[m2.MAV_MISSION_TYPE_FENCE]
            assert [it.command for it in stored] == [m2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4 + [
                m2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION]
            if flavour == "ardupilot":
                assert (ap.params["FENCE_ENABLE"], ap.params["FENCE_ALT_MAX"], ap.params["FENCE_ACTION"]) == (1, 20, 2)
            else:
                assert (ap.params["GF_MAX_VER_DIST"], ap.params["GF_ACTION"]) == (20, 5)
            # the sim judges its own position against what it stored: home is inside, the
            # exclusion circle and 150 m north are not
            assert ap._fence_breach((0.0, 0.0, -5.0)) is None
            assert ap._fence_breach((60.0, 1.0, -5.0)) == "inside an exclusion zone"
            assert ap._fence_breach((150.0, 0.0, -5.0)) == "outside the inclusion fence"
            assert "above the 20 m maximum" in ap._fence_breach((0.0, 0.0, -25.0))
        await up.restore(vehicles)
        assert "geofence parameters restored on 2 vehicle(s)" in said[-1]
        for ap in sim.autopilots:
            assert ap._missions[m2.MAV_MISSION_TYPE_FENCE] == []
            assert (ap.params["GF_ACTION"] if flavour == "px4" else ap.params["FENCE_ENABLE"]) == (1 if flavour == "px4" else 0)
