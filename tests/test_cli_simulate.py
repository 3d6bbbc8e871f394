"""``gcs-swarm simulate`` end to end on the shipped quick demo mission, and its errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs_swarm.cli import main
from gcs_swarm.flightlog import summarize

ROOT = Path(__file__).resolve().parents[1]
QUICK_DEMO = ROOT / "missions" / "quick_demo.yaml"


@pytest.mark.slow
def test_simulate_quick_demo_end_to_end(tmp_path, capsys):
    log = tmp_path / "log"
    assert main(["simulate", str(QUICK_DEMO), "--log", str(log), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert err == ""  # --quiet: no progress bar
    for name in ("flight.csv", "plan.json", "summary.json"):
        assert (log / name).stat().st_size > 0
    summary = json.loads((log / "summary.json").read_text())
    assert summary == summarize(log)
    assert summary["mission"] == "quick_demo"
    assert "mission quick_demo:" in out and "x real time" in out
    for stage in summary["stages"]:
        assert f"  {stage['name']} " in out
        assert stage["t_used"] is not None
    # The demo flies safely within the limits.
    assert summary["min_pairwise_distance"]["below_safety_radius"] is False
    assert summary["limits"]["accel_limit_exceeded"] is False
    assert summary["limits"]["speed_limit_exceeded"] is False

    assert main(["plot", str(log)]) == 0
    assert (log / "trajectories.png").stat().st_size > 10_000
    assert (log / "errors.png").stat().st_size > 10_000


def test_simulate_shows_progress_on_stderr_and_takes_a_rate(tmp_path, capsys):
    assert main(["simulate", str(QUICK_DEMO), "--log", str(tmp_path), "--rate", "10"]) == 0
    out, err = capsys.readouterr()
    assert "tick" in err and "100%" in err
    assert "at 10 Hz" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["flight"]["t_end"] - summary["flight"]["t_start"] > 30


def test_simulate_a_bad_mission_names_the_file_and_field(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(QUICK_DEMO.read_text().replace("spacing_m: 6", "spacing_m: nope"))
    assert main(["simulate", str(bad), "--log", str(tmp_path / "log"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("gcs-swarm simulate: error: ") and "bad.yaml" in err and "spacing_m" in err
    assert not (tmp_path / "log").exists()


@pytest.mark.parametrize("rate", ["0", "-3", "fast", "inf"])
def test_simulate_rejects_a_bad_rate(tmp_path, capsys, rate):
    with pytest.raises(SystemExit) as info:
        main(["simulate", str(QUICK_DEMO), "--log", str(tmp_path), "--rate", rate])
    assert info.value.code == 2
    assert "--rate" in capsys.readouterr().err


@pytest.mark.slow
def test_the_installed_console_script_runs(tmp_path):
    """The real entry point in a fresh interpreter (what a user types)."""
    exe = Path(sys.executable).with_name("gcs-swarm")
    proc = subprocess.run([str(exe), "simulate", str(QUICK_DEMO), "--log", str(tmp_path),
                           "--quiet", "--no-time-scaling"], capture_output=True, text=True,
                          timeout=120, check=False)
    # without the prescribed-time clocks the nominal law misses its deadlines: the flight ends,
    # and its verdict says so with the documented exit status
    assert proc.returncode == 3, proc.stderr
    assert "verdict: FAIL - stage '" in proc.stdout and "missed its deadline" in proc.stdout
    assert "time scaling off" in proc.stdout
    assert (tmp_path / "summary.json").exists()
