"""The ``vehicle-sim`` command as a subprocess, and the homes it reads."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from vehicle_sim import SimConfigError, grid_homes, load_homes

BIN = os.path.join(os.path.dirname(sys.executable), "vehicle-sim")


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([BIN, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


async def test_cli_prints_its_endpoints_answers_and_stops_cleanly_on_sigterm(mav_client, tmp_path):
    homes = tmp_path / "homes.csv"
    homes.write_text("# lat,lon,alt\n47.0,8.0,400\n\n47.001,8.0,410\n47.002,8.0,420\n")
    proc = _start("--count", "3", "--base-port", "0", "--sysid-base", "254", "--autopilot", "px4",
                  "--speedup", "10", "--homes-file", str(homes), "--status-interval", "0.3",
                  "--loss", "2=1.0")
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready["event"] == "ready" and ready["autopilot"] == "px4"
        assert [e["sysid"] for e in ready["endpoints"]] == [254, 255, 1]
        e = ready["endpoints"][1]
        gcs = mav_client((e["host"], e["port"]))
        gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 0))
        gp = await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT", 5.0)
        assert gp.get_srcSystem() == 255 and gp.alt == pytest.approx(410000, abs=50)
        ack = await gcs.command(255, 31999)
        assert ack.result == mav.MAV_RESULT_UNSUPPORTED
        gcs.send_raw(b"garbage that is not mavlink")
        await asyncio.sleep(0.8)
        lost = mav_client((ready["endpoints"][2]["host"], ready["endpoints"][2]["port"]))
        lost.send(lost.mav.heartbeat_encode(6, 8, 0, 0, 0))
        await asyncio.sleep(0.5)
        assert not lost.poll()  # --loss 2=1.0
    finally:
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0
    assert "vehicle-sim: t=" in err and "garbage_bytes" in err and "Traceback" not in err


@pytest.mark.parametrize("content, message", [
    ("47.0,8.0,400\n47.0,oops,400\n", r"homes.csv:2: expected three numbers lat,lon,alt, got '47.0,oops,400'"),
    ("47.0,8.0,400\n95.0,8.0,400\n", r"homes.csv:2: lat: lat must be within -90.0..90.0, got 95.0"),
    ("47.0,8.0\n", r"homes.csv:1: expected lat,lon,alt"),
    ("47.0,8.0,400\n", r"homes.csv: count: has 1 homes but 2 vehicles were asked for"),
])
def test_a_bad_homes_file_names_file_line_and_value(tmp_path, content, message):
    f = tmp_path / "homes.csv"
    f.write_text(content)
    with pytest.raises(SimConfigError, match=message):
        load_homes(f, 2)
    proc = subprocess.run([BIN, "--count", "2", "--homes-file", str(f)], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 2 and "homes.csv" in proc.stderr and "Traceback" not in proc.stderr


def test_json_homes_and_the_grid(tmp_path):
    f = tmp_path / "homes.json"
    f.write_text(json.dumps([[47.0, 8.0, 400], {"lat": 47.1, "lon": 8.1, "alt": 500}]))
    np.testing.assert_allclose(load_homes(f, 2), [[47.0, 8.0, 400], [47.1, 8.1, 500]])
    f.write_text(json.dumps([[47.0, 8.0]]))
    with pytest.raises(SimConfigError, match=r"homes\[0\]"):
        load_homes(f, 1)
    g = grid_homes(4, (47.0, 8.0, 400.0), 10.0)
    assert g.shape == (4, 3) and g[1, 1] > g[0, 1] and g[2, 0] > g[0, 0]


def test_help_says_each_default_once_and_never_default_none():
    """Issue 25: ``vehicle-sim --help`` printed "(default: the flavour's fitted airframe)
    (default: None)": a default its help already says, then argparse's again."""
    import re

    from vehicle_sim.cli import build_parser

    parser = build_parser()
    text = " ".join(parser.format_help().split())  # lines joined: a default may wrap
    assert "default: None" not in text and "default: False" not in text and "default: []" not in text
    for action in parser._actions:
        help_text = " ".join(parser._get_formatter()._expand_help(action).split()) if action.help else ""
        assert len(re.findall(r"\bdefault\b", help_text)) <= 1, f"{action.option_strings}: {help_text}"
    assert "--autopilot {ardupilot,px4} the autopilot each vehicle behaves as (ArduCopter or PX4) " \
           "(default: ardupilot)" in text
