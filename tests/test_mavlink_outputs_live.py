"""A real MAVProxy watches a demo flight on vehicle-sim through ``--out``, and cannot fly it.

One short flight of three vehicles (shared by every assert here): MAVProxy 1.8 runs headless
(no console, no map; commands typed on its stdin as an operator would) with its master on the
ground station's output, ``udp:127.0.0.1:PORT`` (MAVProxy listens: ``udpin``, as
QGroundControl listens on 14550). Its telemetry log is what it saw; typed in flight, its
``param fetch`` is answered by the ground station, its ``arm throttle``, ``mode LAND`` and
``disarm force`` are refused by the read-only output and change nothing:
the flight goes on in its flying mode and lands at its end.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hostspeed import affordable_speedup
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as m2
from test_mavlink_outputs import free_port

from gcs_swarm.live import FlyOptions
from gcs_swarm.live.demo import fly_demo
from gcs_swarm.mission import build_mission

pytestmark = [pytest.mark.slow, pytest.mark.flight, pytest.mark.xdist_group("mavproxy_out"),
              pytest.mark.timeout(240)]

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))

#: three multirotors, a short form-up and one stage: what the observer watches, not the formation
SHORT = {
    "name": "watched", "altitude_m": 10, "duration_s": 12,
    "fleet": {"groups": 2, "followers_per_group": 0, "spacing_m": 6, "safety_radius_m": 2,
              "limits": {"max_accel_mps2": 3.5, "max_speed_mps": 8, "accel_lag_s": 0.15}},
    "route": {"heading_deg": 0, "speed_mps": 2, "accel_mps2": 0.5},
    "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": 12}],
    "control": {"rate_hz": 20, "nominal_omega_rad_s": 0.08},
}
MAVPROXY_SYSID = 255  # MAVProxy's default --source-system
COMMANDS = b"param fetch\narm throttle\nmode LAND\ndisarm force\n"


@pytest.fixture(scope="module")
def watched(tmp_path_factory):
    """Fly SHORT with a MAVProxy on a read-only output; (runner, summary live, MAVProxy's tlog
    messages, its console lines)."""
    if MAVPROXY is None:
        pytest.skip("MAVProxy is not installed (scripts/test installs it: pip install --no-deps MAVProxy)")
    tmp = tmp_path_factory.mktemp("mavproxy_out")
    port = free_port()
    state = tmp / "mavproxy"
    console_file = tmp / "mavproxy-console.txt"  # a file, not a pipe: nothing to drain, no EOF to wait for
    with console_file.open("wb") as console_out:
        proc = subprocess.Popen(  # the process this test started; ended below by its handle
            [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={state}", "--aircraft=observer",
             "--default-modules=arm,mode,param,wp,cmdlong"],
            stdin=subprocess.PIPE, stdout=console_out, stderr=subprocess.STDOUT, cwd=tmp)
    told = io.StringIO()  # what the operator of the swarm reads

    def detected() -> int:
        return console_file.read_text(errors="replace").count("Detected vehicle")

    async def fly():
        typed = asyncio.Event()

        runners: list = []

        async def operator():  # once the fleet is up, MAVProxy's operator tries to fly vehicle 1
            while detected() < 3 or not runners \
                    or runners[0].phase not in ("formup", "mission"):
                await asyncio.sleep(0.05)
            for _ in range(2):
                proc.stdin.write(COMMANDS)
                proc.stdin.flush()
                await asyncio.sleep(1.0)
            typed.set()

        typist = asyncio.create_task(operator())
        opts = FlyOptions(log_dir=tmp / "log", plots=False, stale_s=1.2, formup_timeout_s=120.0,
                          outputs=(f"udp:127.0.0.1:{port}",))
        try:
            runner = await fly_demo(build_mission(SHORT, path="watched"), opts, speedup=affordable_speedup(6.0), seed=4,
                                    status_stream=told, runner_hook=runners.append)
        finally:
            typist.cancel()
            with contextlib.suppress(Exception):
                proc.stdin.write(b"exit\n")
                proc.stdin.flush()
            try:
                await asyncio.to_thread(proc.wait, 10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return runner, typed.is_set()

    runner, typed = asyncio.run(fly())
    tlog = next(state.rglob("flight.tlog"))
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    msgs = []
    kinds = ["HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_ACK", "PARAM_VALUE", "PARAM_REQUEST_LIST"]
    while (msg := log.recv_match(type=kinds)) is not None:
        msgs.append(msg)
    live = json.loads((tmp / "log" / "summary.json").read_text())["live"]
    console = console_file.read_text(errors="replace").splitlines()
    return runner, live, msgs, console, typed, told.getvalue()


def test_mavproxy_on_an_out_port_sees_every_vehicle(watched):
    runner, _, msgs, console, _, _ = watched
    fleet = sorted(v.sysid for v in runner.vehicles)
    for kind in ("HEARTBEAT", "GLOBAL_POSITION_INT"):
        seen = {m.get_srcSystem() for m in msgs if m.get_type() == kind} - {MAVPROXY_SYSID}  # its own, logged too
        assert sorted(seen) == fleet, kind
    moving = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 5000]
    assert {m.get_srcSystem() for m in moving} == set(fleet)  # it watched them fly (> 5 m up)
    assert sum("Detected vehicle" in ln for ln in console) == len(fleet)


def test_its_arm_and_mode_commands_are_refused_and_change_nothing(watched):
    runner, live, msgs, _, typed, told = watched
    assert typed, "the operator's commands were never typed"
    (out,) = live["outputs"]
    assert out["refused"].get("COMMAND_LONG:MAV_CMD_COMPONENT_ARM_DISARM", 0) >= 4  # arm, disarm, twice
    assert sum(n for k, n in out["refused"].items() if "MODE" in k) >= 2  # mode LAND, twice
    assert out["routed"] == 0
    denied = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.result == m2.MAV_RESULT_DENIED]
    assert {m.command for m in denied} >= {m2.MAV_CMD_COMPONENT_ARM_DISARM}
    # nothing changed: no vehicle left its flying mode, the flight ran to its end and landed
    assert runner.phase == "done"
    assert not [e for e in runner.events if e.kind in ("mode_left", "vehicle_mode_left", "vehicle_lost")]
    assert runner.landing is not None and runner.landing.ok, runner.landing
    # and the swarm's operator was told, once per kind, as it happened
    assert told.count("refused COMMAND_LONG:MAV_CMD_COMPONENT_ARM_DISARM from system 255 (a read-only output") == 1


def test_its_parameter_fetch_is_answered_from_the_ground_station(watched):
    runner, live, msgs, _, _, _ = watched
    (out,) = live["outputs"]
    assert out["answered"] >= 1 and out["kept_local"] >= 1  # its HEARTBEAT, REQUEST_DATA_STREAM stayed here
    assert out["routed"] == 0  # none of it reached a vehicle
    fetches = [m for m in msgs if m.get_type() == "PARAM_REQUEST_LIST" and m.get_srcSystem() == MAVPROXY_SYSID]
    assert fetches, "MAVProxy never asked for the parameters"
    by_sysid = {v.sysid: v for v in runner.vehicles}

    def answered(ask) -> bool:
        target = by_sysid[ask.target_system]
        answers = {m.param_id for m in msgs if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == target.sysid
                   and ask._timestamp <= m._timestamp <= ask._timestamp + 1.0}
        # the parameters the ground station had read of it (the GCS-loss failsafe's), from its cache
        return answers == set(target.session.params.values) and "FS_GCS_ENABLE" in answers

    # the fetch typed in flight, where the vehicles send no PARAM_VALUE of their own (one at
    # MAVProxy's start, before the ground station had read any, finds the cache empty)
    assert answered(fetches[-1]), [(f.target_system, f._timestamp) for f in fetches]
