"""``gcs-swarm summarize``: a flight whose ground station never finished (killed mid-flight)
leaves flight.csv and plan.json but no summary.json; the operator rebuilds it."""

from __future__ import annotations

import json
from pathlib import Path

from gcs_swarm.cli import main
from gcs_swarm.flightlog import summarize

ROOT = Path(__file__).resolve().parents[1]
QUICK_DEMO = ROOT / "missions" / "quick_demo.yaml"


def _killed_mid_flight(log: Path) -> None:
    """The log of a ground station killed 30 s into quick_demo, in the middle of a write."""
    assert main(["simulate", str(QUICK_DEMO), "--log", str(log), "--quiet", "--rate", "10"]) == 0
    (log / "summary.json").unlink()
    csv = (log / "flight.csv").read_bytes()
    lines = csv.split(b"\n")
    t_col = lines[0].split(b",").index(b"t")
    keep = [ln for ln in lines[1:] if ln and float(ln.split(b",")[t_col]) <= 30.0]
    cut = b"\n".join([lines[0], *keep]) + b"\n" + lines[len(keep) + 1][:17]  # half a line
    (log / "flight.csv").write_bytes(cut)


def test_a_killed_flights_summary_is_rebuilt_from_its_log(tmp_path, capsys):
    log = tmp_path / "log"
    _killed_mid_flight(log)
    capsys.readouterr()
    assert main(["summarize", str(log)]) == 0
    out, err = capsys.readouterr()
    assert "incomplete" in err and "gcs-swarm summarize: note:" in err  # the cut line, named
    on_disk = json.loads((log / "summary.json").read_text())
    assert on_disk["rebuilt"]["from"] == ["flight.csv", "plan.json"]
    assert on_disk["flight"]["t_end"] <= 30.0
    names = [st["name"] for st in on_disk["stages"]]
    assert names == ["form", "squeeze", "restore", "turn"]
    # the stage flown before the kill has its deadline error; squeeze (deadline 32 s, the log
    # ends at 30 s) and the later ones were not reached: no error at a deadline that never came
    assert on_disk["stages"][0]["max_formation_err_m"] < 0.3
    assert [st["t_used"] for st in on_disk["stages"][1:]] == [None, None, None]
    assert str(log / "summary.json") in out


def test_an_existing_summary_is_kept_unless_forced(tmp_path, capsys):
    log = tmp_path / "log"
    assert main(["simulate", str(QUICK_DEMO), "--log", str(log), "--quiet", "--rate", "10"]) == 0
    before = (log / "summary.json").read_text()
    assert main(["summarize", str(log)]) == 2
    assert "exists" in capsys.readouterr().err and (log / "summary.json").read_text() == before
    assert main(["summarize", str(log), "--force"]) == 0
    assert json.loads((log / "summary.json").read_text())["stages"] == json.loads(before)["stages"]
    assert summarize(log)["stages"] == json.loads(before)["stages"]


def test_a_directory_without_a_log_is_named(tmp_path, capsys):
    assert main(["summarize", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("gcs-swarm summarize: error: ") and "plan.json" in err
