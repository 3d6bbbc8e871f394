"""The feasibility check agrees with the flight: a property test over random missions.

Every mission the check admits (the loader's linear check, then the closed loop through the flight
kernel, as ``gcs-swarm check --autopilot ideal``) flies offline (``gcs_swarm.offline.simulate``)
with every deadline met within its tolerance and the safety radius and obstacle distances held
(the flight's verdict passes); every mission it refuses names a reason (a field and a message
with the figures).
"""

from __future__ import annotations

import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from gcs_swarm.errors import InfeasibleStageError, MissionError
from gcs_swarm.flight.predict import predict_flight
from gcs_swarm.mission import build_mission
from gcs_swarm.offline import simulate
from gcs_swarm.verdict import flight_verdict


@st.composite
def missions(draw: st.DrawFn) -> dict:
    groups = draw(st.integers(1, 3))
    followers = draw(st.integers(0, 3))
    spacing = draw(st.floats(5.0, 10.0))
    speed = draw(st.floats(1.5, 5.0))
    segments: list[dict] = [{"leg_m": draw(st.floats(20.0, 120.0))}]
    if draw(st.booleans()):
        segments.append({"turn": {"radius_m": draw(st.floats(40.0, 120.0)),
                                  "angle_deg": draw(st.sampled_from([-60.0, -30.0, 30.0, 60.0]))}})
    stages = []
    t = 0.0
    kinds = ["form", *draw(st.lists(st.sampled_from(["reshape", "turn", "restore"]), max_size=2))]
    for k, kind in enumerate(kinds):
        dur = draw(st.floats(8.0, 30.0))
        stage: dict = {"name": f"s{k}", "kind": kind, "t_start_s": t, "duration_s": dur}
        if kind == "reshape":
            stage["stretch"] = [draw(st.floats(0.6, 1.6)), draw(st.floats(0.5, 1.4))]
            stage["group_scale"] = draw(st.floats(0.7, 1.2))
        stages.append(stage)
        t += dur
    heading = draw(st.floats(-180.0, 180.0))
    fwd = np.array([np.cos(np.radians(heading)), np.sin(np.radians(heading))])
    right = np.array([-fwd[1], fwd[0]])
    items = []
    for _ in range(draw(st.integers(0, 2))):
        # along the first leg, beside or across the corridor
        along, across = draw(st.floats(20.0, 160.0)), draw(st.floats(-45.0, 45.0))
        north, east = (along * fwd + across * right).round(2).tolist()
        if draw(st.booleans()):
            items.append({"type": "cylinder", "center_ne_m": [north, east], "radius_m": draw(st.floats(2.0, 8.0)),
                          "height_m": 60.0})
        else:
            items.append({"type": "sphere", "center_ned_m": [north, east, -20.0], "radius_m": draw(st.floats(2.0, 8.0))})
    return {
        "name": "random", "altitude_m": 20.0,
        "fleet": {"groups": groups, "followers_per_group": followers, "spacing_m": spacing, "safety_radius_m": 2.0,
                  "limits": {"max_accel_mps2": 3.5, "max_speed_mps": 8.0, "accel_lag_s": 0.15}},
        "route": {"heading_deg": heading, "speed_mps": speed, "accel_mps2": 0.5,
                  "segments": segments},
        "obstacles": {"safety_distance_m": 3.0, "items": items},
        "stages": stages,
        "control": {"rate_hz": 20.0, "nominal_omega_rad_s": 0.08},
    }


def _found(groups: int, heading: float, speed: float, items: list, stages: list) -> dict:
    """A mission hypothesis once found (kept as an example: it is run every time)."""
    return {"name": "random", "altitude_m": 20.0,
            "fleet": {"groups": groups, "followers_per_group": 0, "spacing_m": 5.0, "safety_radius_m": 2.0,
                      "limits": {"max_accel_mps2": 3.5, "max_speed_mps": 8.0, "accel_lag_s": 0.15}},
            "route": {"heading_deg": heading, "speed_mps": speed, "accel_mps2": 0.5, "segments": [{"leg_m": 20.0}]},
            "obstacles": {"safety_distance_m": 3.0, "items": items}, "stages": stages,
            "control": {"rate_hz": 20.0, "nominal_omega_rad_s": 0.08}}


#: two slots 5 m apart within sensing range: the pair repulsion holds them off (the linear
#: prediction admitted it, 0.04 m; flown: 0.69 m)
PAIR_HELD_OFF = _found(2, 30.0, 3.293, [], [{"name": "s0", "kind": "form", "t_start_s": 0.0, "duration_s": 8.0}])
#: a sphere 1 m beside the route: no detour passes it (named by its field, obstacles.items[0])
SPHERE_ON_THE_ROUTE = _found(1, 0.0, 2.0, [
    {"type": "sphere", "center_ned_m": [20.0, 1.0, -20.0], "radius_m": 2.0},
    {"type": "sphere", "center_ned_m": [49.0, 0.0, -20.0], "radius_m": 2.0}], [
    {"name": "s0", "kind": "form", "t_start_s": 0.0, "duration_s": 19.0},
    {"name": "s1", "kind": "turn", "t_start_s": 19.0, "duration_s": 8.0}])


@pytest.mark.slow  # 25 closed-loop predictions and flights: ~25 s
@settings(max_examples=int(__import__("os").environ.get("PROP_N", "25")), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(data=missions())
@example(data=PAIR_HELD_OFF)
@example(data=SPHERE_ON_THE_ROUTE)
def test_every_admitted_mission_flies_within_tolerance_and_every_refused_one_names_a_reason(data):
    # what `gcs-swarm check --autopilot ideal` does: the loader's linear check, then the closed
    # loop through the flight kernel on the plant that flies it (the linear prediction alone
    # does not see, e.g., the pair repulsion of slots within sensing range holding two UAVs off)
    try:
        mission = build_mission(data, path="random.yaml")
    except InfeasibleStageError as exc:
        # a stage's figures, or an obstacle the route meets (the detour cannot pass it)
        assert exc.field and exc.field.startswith(("stages[", "obstacles.items[")), exc
        assert str(exc).startswith(f"random.yaml: {exc.field}: stage '"), exc
        assert exc.errors and all(msg for _, msg, _ in exc.errors)
        event(f"refused by the linear prediction: {exc.field.split('.')[0].split('[')[0]}")
        return
    except MissionError as exc:  # refused by the geometry (slots too close, a start in an obstacle...)
        assert exc.field, exc
        assert str(exc).startswith(f"random.yaml: {exc.field}: "), exc
        event("refused by the geometry")
        return
    flown, result = predict_flight(mission, "ideal")
    if not result.ok:
        assert all(p.field and p.message and p.field.split("[")[0] in ("stages", "obstacles", "fleet")
                   for p in result.refusals), result.refusals
        event("refused by the closed-loop prediction")
        return
    with tempfile.TemporaryDirectory() as log:
        summary = simulate(flown, log)
    verdict = flight_verdict(summary)
    event("admitted")
    assert verdict.ok, (verdict.line, [(p.name, p.residual_m, p.min_separation_m, p.clearance_m)
                                       for p in result.stages])
