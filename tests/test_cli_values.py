"""No value typed on a command line ends in a traceback: 0, negative, NaN, inf and huge values of
every numeric option of ``gcs-swarm`` and ``vehicle-sim`` are refused with exit status 2 and a
message naming the option and the value, or taken when they mean something (``--drag 0``)."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import pytest

from gcs_swarm.cli import build_parser as build_gcs_parser
from gcs_swarm.cli import main as gcs_main
from gcs_swarm.cli.flying import _fly_options
from vehicle_sim.cli import _fleet_from_args, build_parser
from vehicle_sim.cli import main as sim_main

QUICK_DEMO = Path(__file__).resolve().parents[1] / "missions" / "quick_demo.yaml"
FLY = ["fly", str(QUICK_DEMO), "--connect", "udp://127.0.0.1:14540-14549", "--quiet"]
BAD = ["0", "-1", "nan", "inf", "-inf", "1e308", "lots"]


def _run(main, argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code
    return int(code or 0), err.getvalue()


# every numeric option, and the values of BAD it takes because they mean something
GCS_OPTIONS = {
    "--rate": (), "--stale": (), "--land-timeout": (), "--formup-timeout": (), "--discovery-timeout": (),
    "--gcs-loss-timeout": (), "--substeps": (), "--px4-drag": ("0",),
}


@pytest.mark.parametrize("flag", sorted(GCS_OPTIONS))
@pytest.mark.parametrize("value", BAD)
def test_gcs_swarm_fly_refuses_every_nonsense_number_naming_the_option(flag, value):
    if value in GCS_OPTIONS[flag]:  # meaningful: the flight's options are made from it
        _fly_options(build_gcs_parser().parse_args([*FLY, f"{flag}={value}"]))
        return
    code, err = _run(gcs_main, [*FLY, f"{flag}={value}"])
    assert code == 2, err
    assert flag in err and "Traceback" not in err, err


@pytest.mark.parametrize("argv", [["--speedup", "0"], ["--speedup", "nan"], ["--speedup", "1e308"],
                                  ["--speedup", "1e-300"], ["--seed", "-1"], ["--start", "line:inf"],
                                  ["--start", "line:nan"], ["--start", "scatter:-1"]])
def test_gcs_swarm_demo_refuses_what_vehicle_sim_could_not_run(argv):
    code, err = _run(gcs_main, ["demo", str(QUICK_DEMO), "--quiet", *argv])
    assert code == 2 and argv[0] in err and "Traceback" not in err, err


SIM_OPTIONS = {
    "--count": (), "--base-port": ("0",), "--sysid-base": (), "--spacing": ("0",), "--speedup": (),
    "--physics-rate": (), "--ekf-delay": ("0",), "--boot-time": ("0",), "--max-accel": (), "--max-speed": (),
    "--accel-lag": ("0",), "--drag": ("0",), "--gust": ("0",), "--pos-noise": ("0",), "--vel-noise": ("0",),
    "--turbulence": ("0",),
    "--seed": ("0",), "--status-interval": ("0",), "--loss": ("0",), "--latency": ("0",),
}


@pytest.mark.parametrize("flag", sorted(SIM_OPTIONS))
@pytest.mark.parametrize("value", BAD)
def test_vehicle_sim_refuses_every_nonsense_number_naming_the_option(flag, value):
    if value in SIM_OPTIONS[flag]:
        # meaningful: the fleet is built from it (nothing bound yet) without an error
        _fleet_from_args(build_parser().parse_args([flag, value]))
        return
    code, err = _run(sim_main, [flag, value])
    assert code == 2, err
    assert flag in err and "Traceback" not in err, err


@pytest.mark.parametrize("argv", [["--silent", "0@nan"], ["--silent", "0@-1"], ["--silent", "-1@5"],
                                  ["--silent", "0@5:0"], ["--loss", "3=nan"], ["--latency", "1e308"],
                                  ["--wind-accel", "nan,0,0"], ["--wind-accel", "1e308,0,0"], ["--wind", "nan"],
                                  ["--wind", "5@x"], ["--wind", "200"], ["--turbulence", "-1"], ["--vel-bias", "inf"],
                                  ["--vel-bias", "0.2:0"], ["--count", "3", "--silent", "7@5"]])
def test_vehicle_sim_refuses_nonsense_faults_and_disturbances(argv):
    code, err = _run(sim_main, argv)
    assert code == 2 and argv[-2] in err and "Traceback" not in err, err


def test_the_vehicle_sim_console_script_names_a_bad_speedup_without_a_traceback():
    out = subprocess.run([sys.executable, "-m", "vehicle_sim.cli", "--speedup", "nan"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "argument --speedup: must be a number within [0.01, 1000], got 'nan'" in out.stderr
    assert "Traceback" not in out.stderr


def test_fly_takes_the_three_fence_modes_and_names_a_fourth():
    for mode in ("require", "try", "off"):
        assert _fly_options(build_gcs_parser().parse_args([*FLY, "--fence", mode])).fence == mode
    assert _fly_options(build_gcs_parser().parse_args(FLY)).fence == "require"
    code, err = _run(gcs_main, [*FLY, "--fence", "maybe"])
    assert code == 2 and "--fence" in err and "maybe" in err, err
