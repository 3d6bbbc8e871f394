"""Flying in a field (issue 22), in memory and in simulated time: the fence on every vehicle, a
pack too short to fly, an autopilot's own fence breach.

The real :class:`MissionRunner`, :class:`FleetLink` and pymavlink against ``vehicle_sim``'s
engine through :class:`memfleet.MemoryLink` (``tests/memfleet.py``): no sockets, a simulated
clock, so the flight does not depend on how busy the machine is. The battery's story (a pack
dropping to 9.6 V mid-mission) is flown over loopback UDP in ``test_e2e_field.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from memfleet import TRIO, SimulatedTimeLoop, fly, until

from gcs_swarm.errors import FlightError
from gcs_swarm.flightlog import read_plan, summarize
from gcs_swarm.link.codec import mavlink2 as m2
from gcs_swarm.live import FlyOptions
from gcs_swarm.mission import build_mission

pytestmark = [pytest.mark.timeout(120), pytest.mark.slow]


@pytest.fixture(scope="module")
def trio():
    return build_mission(TRIO, path="trio")


def options(log, **kw) -> FlyOptions:
    return FlyOptions(log_dir=log, plots=False, predict=False, status=False, **kw)


def run(coro):
    with SimulatedTimeLoop() as loop:
        return loop.run_until_complete(coro)


def _the_rest_met_every_deadline(log, gone: int) -> None:
    s = summarize(log)
    tol = read_plan(log)["deadline_tolerance_m"]
    assert gone in s["flight"]["lost_uavs"]
    for st in s["stages"]:
        assert st["max_err_m"] is not None and st["max_err_m"] <= tol, st
    assert not s["min_pairwise_distance"]["below_safety_radius"]


def test_a_pack_too_short_for_the_mission_is_named_and_nothing_takes_off(trio, tmp_path):
    async def half_flat(runner, fleet):
        fleet.sim.autopilots[1].battery.used_mah = 4800.0  # 4 % of 5,000 mAh left

    with pytest.raises(FlightError, match=r"not enough battery for mission trio on 1 vehicle\(s\), not flying: "
                                          r".*/2: 200 mAh left \(4 % of 5000\), the mission needs \d+ mAh"):
        run(fly(trio, options(tmp_path), script=half_flat))


def test_an_autopilots_own_fence_breach_is_reported_and_the_rest_fly_on(trio, tmp_path):
    async def lower_its_ceiling(runner, fleet):
        await until(runner, "mission at 16 s", lambda: runner.phase == "mission" and runner.snapshot() is not None
                    and runner.snapshot().t_s >= 16.0)
        ap = fleet.sim.autopilots[1]
        assert ap.params["FENCE_ENABLE"] == 1 and ap.params["FENCE_ALT_MAX"] == 20  # as uploaded
        ap.params.set("FENCE_ALT_MAX", 12.0)  # 3 m under where it flies: breached at once

    runner, fleet = run(fly(trio, options(tmp_path), script=lower_its_ceiling))
    assert runner.phase == "done"
    # before take-off the fence went on all three and was verified; after landing it came off
    assert runner.geofence is not None and set(runner.geofence.verified) == {v.name for v in runner.vehicles}
    assert runner.geofence.saved == {}
    for ap in fleet.sim.autopilots:  # their own values back (FENCE_ALT_MAX too: 12 was not ours)
        assert (ap.params["FENCE_ENABLE"], ap.params["FENCE_ALT_MAX"], ap.params["BATT_FS_LOW_ACT"]) == (0, 100, 0)
        assert ap._missions[m2.MAV_MISSION_TYPE_FENCE] == []
    breach = [e for e in runner.events if e.kind == "fence_breach"]
    assert len(breach) == 1 and "altitude" in breach[0].fields["why"] and breach[0].fields["action"] == "rtl"
    uav = breach[0].fields["uav"]
    assert runner.vehicles[uav].sysid == 2
    left = next(e for e in runner.events if e.kind == "vehicle_mode_left" and e.fields["uav"] == uav)
    assert "RTL" in left.fields["detail"]
    _the_rest_met_every_deadline(tmp_path, uav)
    assert np.all(~fleet.armed())
