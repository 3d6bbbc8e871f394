"""Batteries (issue 22): vehicle-sim's LiPo pack, the energy a mission needs, the refusal naming
the short vehicles, and the SYS_STATUS the ground station reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs_swarm.flight.energy import energy_shortfalls, mission_energy
from gcs_swarm.link import FleetLink
from gcs_swarm.live.field_safety import cells_of
from gcs_swarm.mission import load_mission
from vehicle_sim.battery import Battery, cell_voltage, thrust_ratio

SEVEN = Path(__file__).resolve().parents[1] / "missions" / "seven_real.yaml"


def test_a_full_3s_pack_reads_12_6_v_and_drains_by_thrust_to_the_1_5():
    b = Battery(cells=3, capacity_mah=5000, hover_current_a=12.0, idle_current_a=0.0, resistance_ohm=0.0)
    assert b.voltage_v == pytest.approx(12.6) and b.remaining_pct == 100
    for _ in range(600):  # 60 s hovering
        b.step(0.1, 1.0, armed=True)
    assert b.used_mah == pytest.approx(12.0 * 60 / 3.6)  # 200 mAh
    hover = b.used_mah
    for _ in range(600):  # 60 s at twice the weight's thrust: 2^1.5 the current
        b.step(0.1, 2.0, armed=True)
    assert b.used_mah - hover == pytest.approx(hover * 2 ** 1.5)
    assert b.voltage_v < 12.6 and b.remaining_pct == 100 - int(np.ceil(100 * b.used_mah / 5000))
    assert thrust_ratio(np.array([0.0, 0.0, 0.0])) == pytest.approx(1.0)  # hovering: thrust = weight


def test_a_forced_voltage_reads_as_sitl_sim_batt_voltage_does_and_sags_under_load():
    b = Battery(cells=3, resistance_ohm=0.03)
    b.force_voltage_at(10.0, 9.6)
    b.apply_due(9.9)
    assert b.forced_v is None
    b.apply_due(10.0)
    b.step(0.1, 1.0, armed=True)
    assert b.voltage_v == pytest.approx(9.6 - b.current_a * 0.03)
    assert b.remaining_pct == 99  # the charge used, as ArduPilot counts it, not the voltage
    assert cell_voltage(0.0) == 3.27 and cell_voltage(0.5) == 3.82
    with pytest.raises(ValueError, match="a pack voltage must be >= 0 V"):
        b.force_voltage_at(1.0, -1.0)


def test_the_cells_are_counted_from_the_pack_voltage():
    assert [cells_of(v) for v in (12.6, 11.1, 9.9, 16.8, 14.8, 25.2)] == [3, 3, 3, 4, 4, 6]
    assert cells_of(float("nan")) == 0


def test_the_mission_energy_covers_climb_form_up_stages_and_landing():
    m = load_mission(SEVEN)
    need = mission_energy(m, hover_current_a=12.0, to_start_m=np.zeros(m.layout.size))
    # 6 s climb, 10 s form-up, 66 s mission, 35 s landing at ~12 A: ~390 mAh each
    assert need.flight_mah.shape == (7,) and 350 < need.flight_mah.min() < 450
    assert need.landing_mah == pytest.approx(12.0 * (15 / 0.5 + 5) / 3.6)
    farther = mission_energy(m, hover_current_a=12.0, to_start_m=np.r_[np.zeros(6), 40.0])
    assert farther.flight_mah[6] > farther.flight_mah[0] == pytest.approx(need.flight_mah[0])


def test_a_short_pack_is_named_with_its_figures():
    m = load_mission(SEVEN)
    need = mission_energy(m, hover_current_a=12.0)
    names = [f"sys{i + 1}" for i in range(7)]
    ok = energy_shortfalls(need, names, [5000] * 7, [100] * 7, reserve=0.2)
    assert ok == []
    short = energy_shortfalls(need, names, [5000] * 7, [100, 100, 100, 25, 100, 100, 100], reserve=0.2)
    assert len(short) == 1 and short[0].startswith("sys4: 1250 mAh left (25 % of 5000), the mission needs ")
    assert "landing reserve" in short[0]


@pytest.mark.timeout(60)
async def test_vehicle_sim_reports_its_pack_in_sys_status_over_udp():
    from vehicle_sim.fleet import SimFleet

    async with SimFleet(count=1, speedup=5.0, ekf_delay_s=0.5, seed=2) as sim, \
            FleetLink.connect([f"udp://{e.host}:{e.port}" for e in sim.endpoints], expected=1,
                              command_timeout_s=0.2) as fleet:
        (v,) = await fleet.discover(timeout_s=10, settle_s=0.2)
        sim.set_battery_voltage(10.8, 0)
        sim.autopilots[0].battery.apply_due(sim.sim_time_s)
        await v.command(lambda t: v.session.set_message_interval(1, 10.0, t))  # SYS_STATUS
        for _ in range(100):
            if v.session.battery is not None:
                break
            await fleet.sleep(0.02)
        b = v.session.battery
        assert b is not None and b.voltage_v == pytest.approx(10.8, abs=0.01) and b.remaining_pct == 100
        assert await v.read_param("BATT_CAPACITY") == 5000


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_vehicle_sims_own_battery_failsafe_lands_it_as_the_autopilots_do(flavour):
    from vehicle_sim.fleet import SimFleet

    ap = SimFleet(count=1, autopilot=flavour, seed=1).autopilots[0]
    if flavour == "ardupilot":  # under BATT_LOW_VOLT for BATT_LOW_TIMER seconds, then BATT_FS_LOW_ACT 1: land
        for name, value in (("BATT_LOW_VOLT", 9.9), ("BATT_FS_LOW_ACT", 1), ("BATT_LOW_TIMER", 2)):
            ap.params.set(name, value)
        ap.params.set("SIM_BATT_VOLTAGE", 9.6)  # as SITL's knob
        ap._safety_poll(0.0, on_ground=False)
        assert ap.battery.forced_v == 9.6 and ap.mode.name != "LAND"
        assert not ap._battery_failsafe(1.9, on_ground=False)
        assert ap._battery_failsafe(2.1, on_ground=False) and ap.mode.name == "LAND"
    else:  # under BAT_LOW_THR remaining, COM_LOW_BAT_ACT 2: land at once
        ap.params.params[ap.params.index("COM_LOW_BAT_ACT")].value = 2  # (its wire value is bytewise)
        ap.battery.used_mah = 0.9 * ap.battery.capacity_mah
        assert ap._battery_failsafe(0.0, on_ground=False) and ap.mode.name == "LAND"
    assert not ap._battery_failsafe(5.0, on_ground=False)  # once
