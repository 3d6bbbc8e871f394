"""Flying in a field (issue 22), end to end over loopback UDP: a vehicle-sim trio (a child
process) flies with the mission's fence uploaded and verified on every vehicle; one pack drops
to 9.6 V (3.2 V a cell, SITL's SIM_BATT_VOLTAGE) mid-mission, and that vehicle leaves the
formation, lands and disarms, while the rest meet every deadline and keep the safety radius.
Seven real ArduCopters fly the same story in tests/test_real_autopilots.py."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
from hostspeed import affordable_speedup, starved
from memfleet import TRIO

from gcs_swarm.flightlog import summarize
from gcs_swarm.live import FlyOptions, fly_demo
from gcs_swarm.mission import build_mission

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow, pytest.mark.flight]
ROOT = Path(__file__).resolve().parents[1]
MISSION = build_mission(TRIO, path="trio")
DROP_AT_S = 36.0  # sim time: boot, take-off and form-up take ~28 s, so ~8 s into the 30 s mission


def _missed(runner, log: Path) -> bool:
    """Whether a deadline was missed or a vehicle crossed the fence."""
    s = summarize(log)
    late = any(st["max_err_m"] is None or st["max_err_m"] > s["deadline_tolerance_m"] for st in s["stages"])
    return late or any(e.kind == "fence_breach" for e in runner.events)


async def test_a_vehicle_whose_battery_drops_leaves_and_lands_while_the_rest_meet_their_deadlines(tmp_path):
    async def flown(log: Path, speedup: float):
        opts = FlyOptions(log_dir=log, stale_s=max(1.0, 0.3 * speedup), plots=False, status=False)
        return await fly_demo(MISSION, opts, speedup=speedup, sim_args=f"--batt-voltage 2@{DROP_AT_S:g}=9.6", seed=5)

    speedup = affordable_speedup(3.0)
    runner = await flown(tmp_path, speedup)
    why = starved(runner.summary["live"]) if runner.summary else ""
    if why and speedup > 1.0 and _missed(runner, tmp_path):
        # a starved simulator flies open-loop bursts no ground station can correct (the
        # vehicles overshoot, and may cross the fence): flown once more, slower, as fly() does
        warnings.warn(f"the machine starved the flight ({why}); flying it again at speed-up 1", stacklevel=1)
        tmp_path = tmp_path / "again"
        runner = await flown(tmp_path, 1.0)
    kinds = [e.kind for e in runner.events]
    # the fence: uploaded, read back and its parameters verified on all seven
    assert "geofence_set" in kinds
    assert runner.geofence is not None and len(runner.geofence.verified) == 3
    for got in runner.geofence.verified.values():
        assert got["FENCE_ENABLE"] == 1 and got["FENCE_ALT_MAX"] <= 15 + 5 + 1.0 and got["items"] == 24
    assert runner.geofence.saved == {}  # and restored after the landing
    energy = next(e for e in runner.events if e.kind == "energy_checked")
    assert energy.fields["short"] == 0 and energy.fields["vehicles"] == 3
    # the low pack: reported once, on the vehicle the simulator drained
    low = [e for e in runner.events if e.kind == "battery_low"]
    assert len(low) == 1 and low[0].fields["voltage_v"] < 10.2, low
    uav = low[0].fields["uav"]
    assert runner.vehicles[uav].sysid == 3  # vehicle-sim index 2
    # it left the formation (out of GUIDED, into LAND), came down and disarmed
    left = [e for e in runner.events if e.kind == "vehicle_mode_left" and e.fields.get("uav") == uav]
    assert left and "LAND" in left[0].fields["detail"], [e for e in runner.events if e.fields.get("uav") == uav]
    landed = [e for e in runner.events if e.kind == "battery_landed"]
    assert len(landed) == 1 and landed[0].fields["uav"] == uav and landed[0].t_s > low[0].t_s
    # the rest: every deadline within 5 % of spacing, nobody closer than the safety radius
    s = summarize(tmp_path)
    tol = s["deadline_tolerance_m"]
    assert uav in s["flight"]["lost_uavs"]
    for st in s["stages"]:
        assert st["max_err_m"] is not None and st["max_err_m"] <= tol, st
    assert not s["min_pairwise_distance"]["below_safety_radius"]
    assert not [e for e in runner.events if e.kind == "fence_breach"]
