"""bring_down (gcs_swarm.live.landing) against vehicle-sim over loopback UDP: land, RTL and hold
retried until HEARTBEAT confirms them, through heavy loss; a silent vehicle is named."""

from __future__ import annotations

import asyncio
import math

import pytest

from gcs_swarm.link import FleetLink
from gcs_swarm.live.landing import LandingReport, bring_down
from vehicle_sim.fleet import SimFleet

pytestmark = pytest.mark.timeout(120)
SPEEDUP = 5.0


async def _airborne(sim: SimFleet, fleet: FleetLink, alt_m: float = 5.0):
    vehicles = await fleet.discover(timeout_s=10, settle_s=0.2)
    await fleet.request_telemetry(rate_hz=10)
    await fleet.wait_ready(timeout_s=20)
    await fleet.for_each(lambda v: v.set_mode("GUIDED"))
    await fleet.for_each(lambda v: v.arm())
    await fleet.for_each(lambda v: v.takeoff(alt_m))
    await sim.wait_until(sim.sim_time_s + alt_m / 2.5 + 3.0, timeout_s=30)
    assert all(-sim.truth()["pos_ned_m"][:, 2] > alt_m - 0.5)
    return vehicles


async def _down(fleet: FleetLink, vehicles, action: str, timeout_s: float, **kw) -> LandingReport:
    def now() -> float:
        t = fleet.vehicle_time_s(0)
        assert math.isfinite(t)
        return t

    async def sleep(s: float) -> None:
        await asyncio.sleep(s / SPEEDUP)

    return await bring_down(vehicles, action, hold_modes=["BRAKE"] * len(vehicles), deadline_s=now() + timeout_s,
                            now=now, sleep=sleep, **kw)


def _connect(sim: SimFleet) -> FleetLink:
    return FleetLink.connect([f"udp://{e.host}:{e.port}" for e in sim.endpoints], expected=len(sim.endpoints),
                             command_timeout_s=0.2, command_attempts=2)


@pytest.mark.parametrize("action", ["land", pytest.param("rtl", marks=pytest.mark.slow)])  # RTL: climb, return, land
@pytest.mark.slow
async def test_through_60_percent_loss_every_vehicle_is_confirmed_down(action):
    async with SimFleet(count=3, speedup=SPEEDUP, ekf_delay_s=1.0, seed=7) as sim, _connect(sim) as fleet:
        vehicles = await _airborne(sim, fleet)
        sim.set_loss(0.6)  # a round trip gets through one time in six
        report = await _down(fleet, vehicles, action, 150.0)
        assert report.ok, report.line
        assert report.line == f"{action}: 3/3 vehicles confirmed {'landed' if action == 'land' else 'returned'} and disarmed"
        assert not sim.truth()["armed"].any()
        # (how many tries it took is left open: one of a try's two sends gets through ~2 times in 3,
        # so a single try lands all three about one time in four)
        assert all(t >= 1 for t in report.tries.values())


@pytest.mark.slow
async def test_hold_is_confirmed_by_the_hold_mode():
    async with SimFleet(count=2, speedup=SPEEDUP, ekf_delay_s=1.0, seed=8) as sim, _connect(sim) as fleet:
        vehicles = await _airborne(sim, fleet)
        sim.set_loss(0.4)
        report = await _down(fleet, vehicles, "hold", 60.0)
        assert report.ok and report.line == "hold: 2/2 vehicles confirmed holding"
        assert [sim.vehicle(i).mode for i in range(2)] == ["BRAKE", "BRAKE"] and sim.truth()["armed"].all()


@pytest.mark.slow
async def test_a_vehicle_that_never_answers_is_named_with_what_it_last_said():
    async with SimFleet(count=2, speedup=SPEEDUP, ekf_delay_s=1.0, seed=9) as sim, _connect(sim) as fleet:
        vehicles = await _airborne(sim, fleet)
        sim.silence(1)
        report = await _down(fleet, vehicles, "land", 20.0)
        assert report.confirmed == [vehicles[0].name]
        why = report.not_confirmed[vehicles[1].name]
        assert why.startswith("armed in GUIDED after ") and "last: MAV_CMD_NAV_LAND -> TIMEOUT" in why
        assert report.line.startswith(f"land: 1/2 vehicle(s) NOT confirmed landed and disarmed: {vehicles[1].name} (")
        assert report.as_dict()["not_confirmed"] == {vehicles[1].name: why}
