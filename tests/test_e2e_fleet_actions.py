"""Issue 22 over loopback UDP: the readiness board names a vehicle without a position estimate
and take-off waits for it; in flight a fleet-wide hold, then land, is confirmed on every vehicle.

One short flight: vehicle-sim (SimFleetThread, UDP on loopback, its own thread) with uav 3's EKF
held without a position for its first 12 sim seconds; the real runner and fleet link in this
process, the operator's fleet-wide actions given as the keyboard, the web view and MQTT give
them (:meth:`MissionRunner.fleet_action`).
"""

from __future__ import annotations

import asyncio
import io
import json
import time

import pytest
from hostspeed import affordable_speedup

from gcs_swarm.live import FlyOptions, MissionRunner, launch_homes
from gcs_swarm.mission import load_mission
from vehicle_sim.fleet import SimFleetThread

pytestmark = [pytest.mark.slow, pytest.mark.flight, pytest.mark.timeout(300)]
SPEEDUP = 5.0
QUAD = {"name": "quad", "altitude_m": 10,
        "fleet": {"groups": 3, "followers_per_group": 0, "spacing_m": 6, "safety_radius_m": 2},
        "route": {"speed_mps": 2}, "control": {"deadline_tolerance_frac": 0.5},
        "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": 30}]}


def test_readiness_names_the_vehicle_without_a_position_then_hold_and_land_are_confirmed_fleet_wide(tmp_path):
    path = tmp_path / "quad.yaml"
    path.write_text(json.dumps(QUAD))
    mission = load_mission(path)
    speedup = affordable_speedup(SPEEDUP)
    status = io.StringIO()
    with SimFleetThread(count=4, homes=launch_homes(mission), speedup=speedup, ekf_delay_s=2.0, seed=3) as sim:
        sim.delay_ekf(3, until_s=12.0)  # no GPS for uav 3 for its first 12 s
        connect = [f"udp://{e.host}:{e.port}" for e in sim.endpoints]
        options = FlyOptions(plots=False, predict=False, stale_s=0.3 * speedup, gcs_loss_timeout_s=5 * speedup,
                             readiness_timeout_s=60.0, land_timeout_s=120.0)
        runner = MissionRunner(mission, connect, options, status_stream=status)

        async def operator() -> None:
            while not (runner.phase == "mission" and (s := runner.snapshot()) is not None and s.t_s >= 3.0):
                assert runner.phase not in ("done", "failed"), runner.phase
                await asyncio.sleep(0.05)
            runner.fleet_action("hold")
            while not any(e.kind == "fleet_action_result" for e in runner.events):
                await asyncio.sleep(0.05)
            runner.fleet_action("land")

        async def main() -> None:
            side = asyncio.create_task(operator())
            try:
                await runner.run()
            finally:
                side.cancel()

        t0 = time.monotonic()
        asyncio.run(main())
        wall_s = time.monotonic() - t0
        armed = [sim.vehicle(i).armed for i in range(4)]
    lines = status.getvalue().splitlines()
    named = [ln for ln in lines if "readiness: ready 3/4" in ln]
    assert named and "no position estimate" in named[0] and f"{sim.endpoints[3].port}/4" in named[0], lines[:20]
    assert any("readiness: ready 4/4" in ln for ln in lines)
    results = [e for e in runner.events if e.kind == "fleet_action_result"]
    assert [e.fields["action"] for e in results] == ["hold", "land"], [str(e) for e in runner.events][-10:]
    for e in results:
        assert e.fields["ok"] and e.fields["confirmed"] == 4 and not e.fields["not_confirmed"]
    assert runner.phase == "done" and not any(armed)
    print(f"readiness + hold + land on 4 vehicles at speed-up {speedup:g}: {wall_s:.1f} s wall")
