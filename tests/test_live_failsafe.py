"""GcsLossFailsafe against vehicle-sim over loopback UDP: set, read back, refused, restored."""

from __future__ import annotations

import pytest

from gcs_swarm.errors import FlightError
from gcs_swarm.link import AutopilotKind, FleetLink
from gcs_swarm.live.failsafe import GcsLossFailsafe, gcs_loss_params
from vehicle_sim.fleet import SimFleet

pytestmark = pytest.mark.timeout(60)


def test_the_parameters_per_autopilot_and_action():
    ap, px4 = AutopilotKind.ARDUPILOT, AutopilotKind.PX4
    assert gcs_loss_params(ap, "land", 5) == {"FS_GCS_TIMEOUT": 5.0, "FS_GCS_ENABLE": 5}
    assert gcs_loss_params(ap, "rtl", 2.5) == {"FS_GCS_TIMEOUT": 2.5, "FS_GCS_ENABLE": 1}
    # PX4 holds when the setpoints stop (COM_OBL_RC_ACT 5), instead of returning (see the next test)
    assert gcs_loss_params(px4, "land", 5) == {"COM_DL_LOSS_T": 5.0, "NAV_DLL_ACT": 3, "COM_OBL_RC_ACT": 5}
    assert gcs_loss_params(px4, "rtl", 30) == {"COM_DL_LOSS_T": 30.0, "NAV_DLL_ACT": 2, "COM_OBL_RC_ACT": 5}
    assert gcs_loss_params(px4, "off", 5) == {"NAV_DLL_ACT": 0}
    assert gcs_loss_params(ap, "keep", 5) == {}
    with pytest.raises(FlightError, match="px4's COM_DL_LOSS_T takes whole seconds 5-300 s"):
        gcs_loss_params(px4, "land", 2.5)
    with pytest.raises(FlightError, match="ardupilot's FS_GCS_TIMEOUT takes 2-120 s"):
        gcs_loss_params(ap, "land", 200)
    with pytest.raises(ValueError, match="one of land, rtl, off, keep"):
        gcs_loss_params(ap, "hover", 5)


async def _fleet(sim: SimFleet):
    return FleetLink.connect([f"udp://{e.host}:{e.port}" for e in sim.endpoints], expected=len(sim.endpoints),
                             command_timeout_s=0.2)


async def test_set_read_back_and_restored_once_disarmed():
    notes: list[str] = []
    async with SimFleet(count=2, speedup=5.0, ekf_delay_s=1.0, seed=4) as sim, await _fleet(sim) as fleet:
        vehicles = await fleet.discover(timeout_s=10, settle_s=0.2)
        fs = GcsLossFailsafe("rtl", 4.0, message=notes.append)
        await fs.apply(vehicles, [AutopilotKind.ARDUPILOT] * 2)
        assert [(ap.params["FS_GCS_ENABLE"], ap.params["FS_GCS_TIMEOUT"]) for ap in sim.autopilots] == [(1, 4.0)] * 2
        assert fs.saved == {v.name: {"FS_GCS_TIMEOUT": 5.0, "FS_GCS_ENABLE": 0.0} for v in vehicles}
        assert "GCS-loss failsafe set on 2 vehicle(s) (rtl after 4 s" in notes[-1]
        assert await fs.restore(vehicles) == {}
        assert [(ap.params["FS_GCS_ENABLE"], ap.params["FS_GCS_TIMEOUT"]) for ap in sim.autopilots] == [(0, 5.0)] * 2
        assert fs.saved == {} and "restored on 2 vehicle(s)" in notes[-1]


async def test_a_vehicle_that_does_not_take_it_stops_the_flight_naming_it_and_the_others_are_restored():
    async with SimFleet(count=2, speedup=5.0, ekf_delay_s=1.0, seed=4) as sim, await _fleet(sim) as fleet:
        vehicles = await fleet.discover(timeout_s=10, settle_s=0.2)
        stubborn = sim.autopilots[1].params
        stubborn.params[stubborn.index("FS_GCS_ENABLE")].max = 0  # this vehicle keeps it off
        fs = GcsLossFailsafe("land", 5.0, message=lambda _: None)
        with pytest.raises(FlightError) as err:
            await fs.apply(vehicles, [AutopilotKind.ARDUPILOT] * 2)
        assert str(err.value) == (f"GCS-loss failsafe not taken by 1 vehicle(s), not flying: vehicle {vehicles[1].name}: "
                                  "PARAM_SET FS_GCS_ENABLE = 5 -> REJECTED (the vehicle kept 0) (after 2 attempt(s))")
        assert sim.autopilots[0].params["FS_GCS_ENABLE"] == 0  # the one that took it, restored


async def test_armed_vehicles_keep_the_failsafe_and_the_operator_is_told():
    notes: list[str] = []
    async with SimFleet(count=1, speedup=5.0, ekf_delay_s=1.0, seed=4) as sim, await _fleet(sim) as fleet:
        (v,) = await fleet.discover(timeout_s=10, settle_s=0.2)
        fs = GcsLossFailsafe("land", 5.0, message=notes.append)
        await fs.apply([v], [AutopilotKind.ARDUPILOT])
        await fleet.request_telemetry(rate_hz=5)
        await fleet.wait_ready(timeout_s=10)
        await v.set_mode("GUIDED")
        await v.arm()
        assert await fs.restore([v]) == {}
        assert sim.autopilots[0].params["FS_GCS_ENABLE"] == 5
        assert f"1 vehicle(s) still armed keep the GCS-loss failsafe (land after 5 s without a ground station): {v.name}" in notes[-1]
