"""The real-autopilot tier: missions flown on real ArduCopter SITL and PX4 SIH instances.

Opt-in: a fresh machine has no autopilot binary (``docs/real_autopilots.md`` says how to build
them here). Set ``GCS_SWARM_ARDUCOPTER=/path/to/arducopter`` and/or
``GCS_SWARM_PX4=/path/to/build/px4_sitl_default/bin/px4``; without them every test here is
skipped, saying why. Each flight starts K instances on this machine (traffic on 127.0.0.1 only),
flies the mission with the ground station over one shared UDP port, lands and stops them.

What a real fleet must do, as the product promises: every stage's worst formation error at
its deadline within 5 % of the spacing, and no two vehicles closer than the safety radius.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from gcs_swarm.flightlog import summarize
from gcs_swarm.live import FlyOptions
from gcs_swarm.live.demo import fly_sitl
from gcs_swarm.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
SEVEN = ROOT / "missions" / "seven_real.yaml"
DEMO = ROOT / "missions" / "quick_demo.yaml"
MAST = ROOT / "missions" / "thirteen_mast.yaml"
#: SITL's wind for the mast mission (issue 20): 5 m/s from the west, toward the mast, turbulence 2
MAST_WIND = {"SIM_WIND_SPD": 5.0, "SIM_WIND_DIR": 270.0, "SIM_WIND_TURB": 2.0}
SPEEDUP = {"arducopter": 4.0, "px4": 1.0}  # PX4 SIH: ~0.13 core per instance at 1x, ~0.5 at 5x; its
# offboard-loss timeout (1 s) shrinks by the speed factor, and a busy host then trips it


def _binary(kind: str) -> str:
    var = {"arducopter": "GCS_SWARM_ARDUCOPTER", "px4": "GCS_SWARM_PX4"}[kind]
    path = os.environ.get(var)
    if not path:
        pytest.skip(f"${var} is not set: the real-autopilot tier needs the {kind} SITL binary "
                    "(docs/real_autopilots.md)")
    if not (Path(path).is_file() and os.access(path, os.X_OK)):
        pytest.fail(f"${var}={path} is not an executable file")
    return path


def _options(log: Path) -> FlyOptions:
    return FlyOptions(log_dir=log, plots=False, status=False, formup_timeout_s=240.0,
                      arm_timeout_s=300.0, ready_timeout_s=300.0, discover_timeout_s=90.0)


def _assert_flown_within_tolerance(log: Path, mission_path: Path) -> dict:
    m = load_mission(mission_path)
    s = summarize(log)
    tol = 0.05 * m.spacing_m
    errs = {st["name"]: round(st["max_formation_err_m"], 3) for st in s["stages"]}
    assert all(e <= tol for e in errs.values()), (errs, tol)
    mp = s["min_pairwise_distance"]
    assert mp["distance_m"] >= m.safety_radius_m, mp
    assert s["flight"]["lost_uavs"] == []
    return s


@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.parametrize("kind", ["arducopter", "px4"])
async def test_seven_real_vehicles_from_a_line_15_m_apart(kind, tmp_path):
    """The issue's start: 7 instances in a line 15 m apart; the ground station assigns them to
    the launch grid, forms up there inside the collision guard, flies the four stages, lands."""
    binary = _binary(kind)
    runner = await fly_sitl(SEVEN, _options(tmp_path / "log"), kind=kind, binary=binary,
                            speedup=SPEEDUP[kind], start="line:15")
    assert runner.phase == "done"
    _assert_flown_within_tolerance(tmp_path / "log", SEVEN)


@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.parametrize("start", ["grid", "line:15"])
@pytest.mark.parametrize("kind", ["arducopter", "px4"])
async def test_ten_real_vehicles_fly_the_quick_demo(kind, start, tmp_path):
    binary = _binary(kind)
    # ten PX4 SIH instances do not fit two cores at speed 1 (they stream at ~5 Hz): half speed
    speedup = min(SPEEDUP[kind], 0.5) if kind == "px4" and (os.cpu_count() or 1) <= 4 else SPEEDUP[kind]
    runner = await fly_sitl(DEMO, _options(tmp_path / "log"), kind=kind, binary=binary,
                            speedup=speedup, start=start)
    assert runner.phase == "done"
    _assert_flown_within_tolerance(tmp_path / "log", DEMO)


@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.parametrize("kind", ["arducopter", "px4"])
def test_a_ground_station_killed_mid_mission_is_replaced_and_the_real_fleet_finishes_the_mission(kind, tmp_path):
    """`gcs-swarm fly` (a real process) flies seven_real on 7 real instances in a line and is
    SIGKILLed in the second stage: ArduCopter brakes and hovers after GUID_TIMEOUT, PX4 holds
    after COM_OF_LOSS_T (COM_OBL_RC_ACT 5, set with the failsafe). `gcs-swarm fly --resume LOG`,
    started 5 s (vehicle time) later, recognises each by its AUTOPILOT_VERSION, takes it back into
    GUIDED / OFFBOARD, flies the swarm back onto where the log ended and finishes the mission:
    every deadline after the takeover within 5 % of the spacing, no pair under the radius."""
    import json
    import signal
    import subprocess
    import sys
    import time

    from childproc import Lines

    from gcs_swarm.live.demo import DEMO_HOME, start_homes
    from vehicle_sim.sitl import PX4_GCS_PORT, SitlFleet

    binary = _binary(kind)
    m = load_mission(SEVEN)
    speed = SPEEDUP[kind]
    port = PX4_GCS_PORT if kind == "px4" else 14650
    log = tmp_path / "log"
    common = ["--connect", f"udpin://127.0.0.1:{port}", "--no-plots", "--gcs-loss-timeout", "30",
              "--formup-timeout", "240", "--discovery-timeout", "90"]
    cli = [sys.executable, "-m", "gcs_swarm.cli", "fly", str(SEVEN)]
    with SitlFleet(kind, binary, start_homes(m, "line:15", DEMO_HOME), port=port, speedup=speed) as sitl:
        first = subprocess.Popen([*cli, "--log", str(log), *common], stdin=subprocess.DEVNULL,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            Lines(first.stderr).wait_for("stage_start stage=1", 900)
            time.sleep(3.0 / speed)
        finally:
            first.send_signal(signal.SIGKILL)
            first.wait(timeout=10)
        time.sleep(5.0 / speed)
        second = subprocess.run([*cli, "--resume", str(log), *common], stdin=subprocess.DEVNULL,
                                capture_output=True, text=True, timeout=1200)
        tail = sitl.log_tail(0)
    assert second.returncode == 0, (second.stdout + second.stderr[-4000:], tail)
    assert "taken_over vehicles=7" in second.stderr
    resumed = log / "resume-1"
    summary = json.loads((resumed / "summary.json").read_text())
    assert summary["live"]["resumed_from"]["stage"] == m.stages[1].name
    tol = 0.05 * m.spacing_m
    errs = {st["name"]: st.get("max_formation_err_m") for st in summary["stages"]}
    assert errs[m.stages[0].name] is None and all(errs[s.name] <= tol for s in m.stages[1:]), (errs, tol)
    assert summary["min_pairwise_distance"]["distance_m"] >= m.safety_radius_m, summary["min_pairwise_distance"]
    print(f"{kind}: takeover {next(ln for ln in second.stderr.splitlines() if 'taken_over' in ln)}; "
          f"deadlines {errs}; min separation {summary['min_pairwise_distance']['distance_m']:.2f} m")


@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.timeout(1200)  # 13 PX4 SIH at half speed: ~8 min from boot to landed
@pytest.mark.parametrize("kind", ["arducopter", "px4"])
async def test_thirteen_real_vehicles_pass_the_mast_as_check_predicted(kind, tmp_path):
    """Issue 20's mission: 13 SITL instances in a line 15 m apart fly thirteen_mast (a reshape
    beside a 4 m mast, then a turn); ArduCopter in SITL's 5 m/s wind from the west with
    turbulence 2, PX4 SIH in calm air (SitlFleet sets no PX4 wind). The detour opens the
    formation around the mast; every deadline within 5 % of the spacing, no pair under the
    safety radius, nobody inside the mast's safety distance, and each stage's miss within 0.2 m
    of what `gcs-swarm check --autopilot KIND` (with `--wind 5@270 --turbulence 2` for
    ArduCopter) predicted."""
    from gcs_swarm.dynamics import Disturbance
    from gcs_swarm.flight.predict import predict_flight

    binary = _binary(kind)
    m = load_mission(MAST)
    air = Disturbance(wind_speed_mps=MAST_WIND["SIM_WIND_SPD"], wind_from_deg=MAST_WIND["SIM_WIND_DIR"],
                      turbulence_mps=MAST_WIND["SIM_WIND_TURB"], seed=1) if kind == "arducopter" else None
    _, predicted = predict_flight(m, kind, disturbance=air)
    assert predicted.ok, [p.message for p in predicted.refusals]
    runner = await fly_sitl(MAST, _options(tmp_path / "log"), kind=kind, binary=binary,
                            speedup=2.0 if kind == "arducopter" else 0.5, start="line:15",
                            params=MAST_WIND if kind == "arducopter" else None)
    assert runner.phase == "done"
    s = _assert_flown_within_tolerance(tmp_path / "log", MAST)
    clear = s["min_obstacle_clearance"]
    assert clear is not None and not clear["below_safety_distance"], clear
    flown = {st["name"]: st["max_formation_err_m"] for st in s["stages"]}
    expected = {st.name: st.residual_m for st in predicted.stages}
    print(f"thirteen_mast on 13 {kind} SITL: flown {flown}, predicted "
          f"{ {k: round(v, 3) for k, v in expected.items()} }, min separation "
          f"{s['min_pairwise_distance']['distance_m']:.2f} m, mast clearance {clear['clearance_m']:.2f} m")
    assert all(abs(flown[k] - expected[k]) <= 0.2 for k in expected), (flown, expected)


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
@pytest.mark.flight
async def test_arducopter_takes_our_signing_key_and_both_sides_agree_on_signatures():
    """MAVLink 2 signing against the real ArduPilot (GCS_Signing.cpp): SETUP_SIGNING over serial0
    (ArduPilot's channel 0, the link it trusts: it accepts unsigned frames there), confirmed by
    ArduCopter's HEARTBEATs verifying with our key; then over serial1 (a channel that takes only
    signed frames) ArduCopter obeys our signed command and ignores an unsigned one, and every
    frame it sends verifies here; the same unsigned command over serial0 is obeyed (so it was
    a command ArduCopter would take). Finally the key is revoked (all-zero key) over serial0.

    The mode is tested once the vehicle has booted (its position stream runs): a mode set
    while it boots is reset to STABILIZE at "ArduPilot Ready", which the first run of this
    test, 6 s after boot, took for an unsigned command obeyed."""
    import asyncio

    from pymavlink.dialects.v20 import ardupilotmega as m2

    from gcs_swarm.link import FleetLink
    from gcs_swarm.link.provision import provision
    from gcs_swarm.link.signing import LinkSigning
    from gcs_swarm.wire.keyfile import KeyEntry, KeyRing
    from vehicle_sim.sitl import SitlFleet, line_homes

    binary = _binary("arducopter")
    trusted, signed_only = _free_udp_port(), _free_udp_port()
    ring = KeyRing(KeyEntry.new())
    with SitlFleet("arducopter", binary, line_homes(1), port=trusted, speedup=1.0,
                   extra_args=["--serial1", f"udpclient:127.0.0.1:{signed_only}"]) as sitl:
        async with FleetLink.connect([f"udpin://127.0.0.1:{trusted}"], expected=[1],
                                     signing=LinkSigning(KeyRing(), "prefer")) as fleet:
            vehicles = await fleet.discover(timeout_s=90, settle_s=0.0)
            (result,) = await provision(fleet, vehicles, ring, current_keys=KeyRing(), timeout_s=30)
            assert result.confirmed, (result.line, sitl.log_tail(0))
        try:
            async with FleetLink.connect([f"udpin://127.0.0.1:{signed_only}"], expected=[1],
                                         signing=LinkSigning(ring, "require")) as fleet:
                (v,) = await fleet.discover(timeout_s=30, settle_s=0.0)
                await fleet.request_telemetry(rate_hz=5)  # signed SET_MESSAGE_INTERVAL
                await fleet.wait_ready(timeout_s=120)  # booted: its EKF streams a position
                await v.set_mode("ALT_HOLD")  # signed COMMAND_LONG: acknowledged and taken
                assert v.heartbeat.mode == "ALT_HOLD"
                codec = m2.MAVLink(None, srcSystem=255, srcComponent=190)
                unsigned = codec.command_long_encode(1, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, 0, 0, 0, 0, 0, 0)
                for _ in range(5):
                    v.link.send(unsigned.pack(codec), fleet.demux.peer_of[v.key])
                    await asyncio.sleep(0.5)
                assert v.heartbeat.mode == "ALT_HOLD", "ArduCopter obeyed an unsigned command on serial1"
                assert fleet.signing.verified[1] > 5 and fleet.signing.rejected_total(1) == 0
            async with FleetLink.connect([f"udpin://127.0.0.1:{trusted}"], expected=[1],
                                         signing=LinkSigning(KeyRing(), "prefer")) as fleet:
                (v,) = await fleet.discover(timeout_s=30, settle_s=0.0)
                for _ in range(5):  # channel 0 takes unsigned frames: STABILIZE (custom mode 0)
                    v.link.send(unsigned.pack(codec), fleet.demux.peer_of[v.key])
                    await asyncio.sleep(0.5)
                assert v.heartbeat.mode == "STABILIZE", v.heartbeat.mode
        finally:
            async with FleetLink.connect([f"udpin://127.0.0.1:{trusted}"], expected=[1],
                                         signing=LinkSigning(KeyRing(), "prefer")) as fleet:
                vehicles = await fleet.discover(timeout_s=30, settle_s=0.0)
                (result,) = await provision(fleet, vehicles, KeyRing(), current_keys=ring, timeout_s=30)
                assert result.confirmed, result.line


#: Three multirotors for issue 22's real-autopilot story (tests/memfleet.py's trio)
TRIO = {"name": "trio", "altitude_m": 15, "duration_s": 30,
        "fleet": {"groups": 2, "followers_per_group": 0, "spacing_m": 6, "safety_radius_m": 2,
                  "limits": {"max_accel_mps2": 3.5, "max_speed_mps": 8, "accel_lag_s": 0.15}},
        "route": {"heading_deg": 0, "speed_mps": 2, "accel_mps2": 0.5},
        "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": 30}],
        "control": {"rate_hz": 20, "nominal_omega_rad_s": 0.08}}


@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.timeout(900)
async def test_real_arducopters_readiness_names_one_without_gps_and_a_fleet_wide_hold_then_land_is_confirmed(tmp_path):
    """Issue 22 on real ArduCopter SITL. One instance booted with SIM_GPS1_ENABLE 0: the
    readiness board names it (no position estimate, its own "PreArm: ..." lines). Then three
    instances: take-off waits for all three to be ready, and in the mission a fleet-wide hold
    (BRAKE), then land, are each confirmed on every vehicle (HEARTBEAT), and all disarm."""
    import asyncio
    import io
    import json
    import time

    from gcs_swarm.link import FleetLink
    from gcs_swarm.live import MissionRunner
    from gcs_swarm.live.demo import DEMO_HOME, start_homes
    from gcs_swarm.live.readying import await_ready, read_board, request_readiness
    from gcs_swarm.live.startup import request_telemetry
    from vehicle_sim.sitl import SitlFleet

    binary = _binary("arducopter")
    path = tmp_path / "trio.yaml"
    path.write_text(json.dumps(TRIO))
    m = load_mission(path)
    speed = SPEEDUP["arducopter"]
    homes = start_homes(m, "grid", DEMO_HOME)
    port = _free_udp_port()
    with SitlFleet("arducopter", binary, homes[:1], port=port, speedup=speed, params={"SIM_GPS1_ENABLE": 0}):
        async with FleetLink.connect([f"udpin://127.0.0.1:{port}"], expected=1) as fleet:
            vehicles = await fleet.discover(timeout_s=90.0)
            await request_telemetry(fleet, 10.0, message=lambda s: None)
            await request_readiness(vehicles, message=lambda s: None)
            await await_ready(fleet, vehicles, timeout_s=60.0 / speed, message=lambda s: None)
            await asyncio.sleep(35.0 / speed)  # its PreArm line comes every 30 s
            no_gps = read_board(fleet, vehicles).vehicles[0]
    assert not no_gps.ready and no_gps.reasons[0].startswith("no position estimate"), no_gps
    print(f"without GPS: {'; '.join(no_gps.reasons)}; PreArm lines {list(no_gps.prearm_lines)}")

    status = io.StringIO()
    options = FlyOptions(log_dir=tmp_path / "log", plots=False, formup_timeout_s=240.0, arm_timeout_s=300.0,
                         ready_timeout_s=300.0, discover_timeout_s=90.0, readiness_timeout_s=300.0,
                         land_timeout_s=240.0)
    with SitlFleet("arducopter", binary, homes, port=14650, speedup=speed):
        runner = MissionRunner(m, ["udpin://127.0.0.1:14650"], options, status_stream=status,
                               fleet_kwargs={"command_timeout_s": max(0.3, 1.5 / speed), "command_attempts": 8})
        started = time.monotonic()
        marks: dict[str, float] = {}

        async def operator() -> None:
            while not (runner.phase == "mission" and (s := runner.snapshot()) is not None and s.t_s >= 3.0):
                assert runner.phase not in ("done", "failed"), runner.phase
                await asyncio.sleep(0.05)
            marks["hold"] = time.monotonic()
            runner.fleet_action("hold")
            while not any(e.kind == "fleet_action_result" for e in runner.events):
                await asyncio.sleep(0.05)
            marks["held"] = time.monotonic()
            runner.fleet_action("land")

        side = asyncio.create_task(operator())
        try:
            await runner.run()
        finally:
            side.cancel()
        ended = time.monotonic()
    ready = [e for e in runner.events if e.kind == "readiness"]
    assert ready and ready[-1].fields["ready"], [str(e) for e in ready]
    results = [e for e in runner.events if e.kind == "fleet_action_result"]
    assert [e.fields["action"] for e in results] == ["hold", "land"], status.getvalue()[-3000:]
    for e in results:
        assert e.fields["ok"] and e.fields["confirmed"] == 3, e
    assert runner.phase == "done" and runner.landing is not None and runner.landing.ok
    print(f"3 ArduCopter SITL at {speed:g}x: ready after {[str(e) for e in ready][-1]}; hold confirmed "
          f"{marks['held'] - marks['hold']:.1f} s after it was given; land confirmed (disarmed) "
          f"{ended - marks['held']:.1f} s after; whole flight {ended - started:.1f} s wall")
@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.timeout(900)
async def test_seven_real_arducopters_keep_their_fence_and_one_leaves_on_a_low_battery(tmp_path):
    """Issue 22: 7 ArduCopter SITL instances fly seven_real with the mission's fence enabled on
    every one (FENCE_ENABLE 1, the ceiling at the altitude plus the margin), read back before
    take-off; 20 s into the mission one instance's simulated 3S pack is set to 9.6 V (3.2 V a
    cell, SIM_BATT_VOLTAGE). It leaves the formation and lands disarmed; the others meet every
    deadline within 5 % of the spacing and keep the safety radius."""
    import asyncio

    from gcs_swarm.live import MissionRunner
    from gcs_swarm.live.demo import start_homes
    from vehicle_sim.sitl import SitlFleet

    binary = _binary("arducopter")
    m = load_mission(SEVEN)
    # at half the tier's speed-up: 7 instances and the ground station on 2 shared cores kept up
    # with 5 setpoints a second of 20 at 4x while other work ran
    port, speedup = 14650, SPEEDUP["arducopter"] / 2
    log = tmp_path / "log"
    with SitlFleet("arducopter", binary, start_homes(m, "line:15", (-35.363262, 149.165237, 584.0)),
                   port=port, speedup=speedup) as sitl:
        runner = MissionRunner(m, [f"udpin://127.0.0.1:{port}"], _options(log),
                               fleet_kwargs={"command_timeout_s": max(0.3, 1.5 / speedup), "command_attempts": 8})
        runner.sitl = sitl  # type: ignore[attr-defined]
        drained: list[str] = []

        async def drop_one_pack() -> None:
            while runner.phase != "mission":
                await asyncio.sleep(0.2)
            await asyncio.sleep(20.0 / speedup)
            v = runner.vehicles[3]
            await v.set_param("SIM_BATT_VOLTAGE", 9.6)
            drained.append(v.name)

        dropper = asyncio.ensure_future(drop_one_pack())
        try:
            await runner.run()
        finally:
            dropper.cancel()
    assert runner.phase == "done" and drained
    assert runner.geofence is not None and len(runner.geofence.verified) == 7
    for got in runner.geofence.verified.values():
        assert got["FENCE_ENABLE"] == 1 and got["FENCE_ALT_MAX"] <= m.altitude_m + m.spec.geofence.margin_m + 1.0
    low = [e for e in runner.events if e.kind == "battery_low"]
    landed = [e for e in runner.events if e.kind == "battery_landed"]
    assert [e.fields["vehicle"] for e in low] == drained and [e.fields["vehicle"] for e in landed] == drained
    s = summarize(log)
    tol = 0.05 * m.spacing_m
    errs = {st["name"]: round(st["max_formation_err_m"], 3) for st in s["stages"] if st["max_formation_err_m"] is not None}
    live = runner.summary["live"] if runner.summary else {}
    print(f"seven_real on 7 ArduCopter SITL, one pack at 9.6 V: battery_low at t = {low[0].t_s:.1f} s "
          f"({low[0].fields['voltage_v']} V), landed at t = {landed[0].t_s:.1f} s; deadline errors {errs} "
          f"(worst uavs {[st.get('worst_formation_uav') for st in s['stages']]}); min separation "
          f"{s['min_pairwise_distance']['distance_m']:.2f} m; telemetry lag max "
          f"{live.get('telemetry_lag_s', {}).get('max', float('nan')):.2f} s, {live.get('skipped_ticks')} ticks skipped; "
          f"load {os.getloadavg()[0]:.1f}")
    assert all(e <= tol for e in errs.values()), (errs, tol)
    assert not s["min_pairwise_distance"]["below_safety_radius"]


@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.timeout(300)
@pytest.mark.parametrize("kind", ["arducopter", "px4"])
async def test_a_real_autopilot_takes_the_fence_reads_it_back_and_gets_its_own_back(kind):
    """Issue 22's fence on one real instance of each autopilot, on the ground: the zones through
    the mission protocol (MAV_MISSION_TYPE_FENCE) as lat/lon from its origin, read back as sent,
    the parameters (ArduCopter FENCE_*, PX4 GF_*) written and read back; then its own back."""
    import numpy as np

    from gcs_swarm.fence import Fence, Zone
    from gcs_swarm.link import FleetLink
    from gcs_swarm.link.codec import mavlink2
    from gcs_swarm.live.geofence import GeofenceUpload
    from vehicle_sim.sitl import PX4_GCS_PORT, SitlFleet, line_homes

    binary = _binary(kind)
    fence = Fence(Zone.polygon([[-30, -30], [150, -30], [150, 40], [-30, 40]]), (Zone.circle([80, 32], 7.0),),
                  ceiling_m=20.0, floor_m=None, margin_m=5.0, action="rtl", source="mission")
    port = PX4_GCS_PORT if kind == "px4" else 14650
    with SitlFleet(kind, binary, line_homes(1), port=port, speedup=1.0):  # type: ignore[arg-type]
        async with FleetLink.connect([f"udpin://127.0.0.1:{port}"], expected=1, command_timeout_s=1.0,
                                     command_attempts=8) as fleet:
            (v,) = await fleet.discover(timeout_s=90)
            await fleet.request_telemetry(rate_hz=5.0)
            await fleet.wait_ready(timeout_s=120)  # its origin, which the fence is placed from
            params = ["FENCE_ENABLE", "FENCE_ALT_MAX", "FENCE_ACTION"] if kind == "arducopter" else [
                "GF_MAX_VER_DIST", "GF_ACTION"]
            before = [await v.read_param(p) for p in params]
            said: list[str] = []
            up = GeofenceUpload(fence, message=said.append)
            await up.apply([v], [v.session.autopilot], mission_to_local_ne_m=np.zeros((1, 2)), ground_down_m=np.zeros(1))
            assert "verified on 1 vehicle(s)" in said[-1]
            got = up.verified[v.name]
            assert got["items"] == 5 and (got.get("FENCE_ENABLE", 1) == 1)
            assert len(await v.download_mission(mavlink2.MAV_MISSION_TYPE_FENCE)) == 5
            print(f"{kind}: {said[-1]}")
            await up.restore([v])
            assert [await v.read_param(p) for p in params] == before
