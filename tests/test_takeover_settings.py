"""A resumed flight keeps the safety settings of the flight it takes over (issue 25).

The operator's story: ``gcs-swarm fly --gcs-loss-timeout 30`` crashed; ``gcs-swarm fly
--resume LOG`` (no safety flags) set FS_GCS_TIMEOUT back to 5, the default. The takeover record
now carries the crashed flight's GCS-loss action and timeout, landing timeout and on-exit; the
takeover flies with them, unless a flag given on its own command line says otherwise, and says
which it restored. The record is written as a flight writes it; no vehicle is needed to read
it back (the flights themselves are in ``test_live_takeover.py``).
"""

from __future__ import annotations

import io
import json

import pytest
from memfleet import TRIO

from gcs_swarm.cli import build_parser
from gcs_swarm.cli.flying import _fly_options
from gcs_swarm.live import FlyOptions, MissionRunner
from gcs_swarm.live.takeover import (
    TAKEOVER_JSON,
    TakeoverError,
    TakeoverRecord,
    TakeoverVehicle,
    mission_digest,
    read_takeover,
    write_takeover,
)
from gcs_swarm.mission import build_mission

CRASHED = {"gcs_loss": "rtl", "gcs_loss_timeout_s": 30.0, "land_timeout_s": 240.0, "on_exit": "hold"}


@pytest.fixture
def trio():
    return build_mission(TRIO, path="trio")


@pytest.fixture
def crashed_log(trio, tmp_path):
    """The takeover record a flight flown with CRASHED's settings left behind."""
    log = tmp_path / "flight"
    log.mkdir()
    vehicles = tuple(TakeoverVehicle(uav=i, sysid=i + 1, compid=1, link=f"udp://127.0.0.1:{14560 + i}",
                                     autopilot="ardupilot", hardware_id=f"{i + 1:016x}", origin=(47.0, 8.0, 400.0),
                                     failsafe_before={"FS_GCS_ENABLE": 0.0}, ground_z_m=0.0) for i in range(3))
    write_takeover(log, TakeoverRecord(
        mission_name=trio.name, mission_sha256=mission_digest(trio), loop_latency_s=trio.loop_latency_s,
        common_origin=(47.0, 8.0, 400.0), offset_ned_m=(0.0, 0.0, 0.0), vehicles=vehicles, perm=(0, 1, 2),
        flight_log=".", signing="off", safety=dict(CRASHED)))
    return log


def resumed(trio, log, *flags: str) -> tuple[MissionRunner, str]:
    """``gcs-swarm fly trio --connect ... --resume LOG --then home FLAGS`` up to its runner
    (nothing is connected yet), and what it said."""
    args = build_parser().parse_args(["fly", "trio.yaml", "--connect", "udp://127.0.0.1:14560-14562",
                                      "--resume", str(log), "--then", "home", *flags])
    options = _fly_options(args, resume_from=args.resume, then=args.then)
    out = io.StringIO()
    return MissionRunner(trio, [], options, status_stream=out), out.getvalue()


def test_a_takeover_without_safety_flags_flies_with_the_crashed_flights_settings_and_says_so(trio, crashed_log):
    runner, said = resumed(trio, crashed_log)
    got = {k: getattr(runner.options, k) for k in CRASHED}
    assert got == CRASHED, f"the takeover flies with {got}, the crashed flight flew with {CRASHED}"
    assert (runner.failsafe.action, runner.failsafe.timeout_s) == ("rtl", 30.0)  # FS_GCS_TIMEOUT 30, not 5
    assert "the crashed flight's safety settings: GCS-loss action (--gcs-loss) rtl, GCS-loss timeout " \
           "(--gcs-loss-timeout) 30 s, landing timeout (--land-timeout) 240 s, on exit (--on-exit) hold" in said, said


def test_a_flag_given_to_the_takeover_wins_over_the_log_and_is_named(trio, crashed_log):
    runner, said = resumed(trio, crashed_log, "--gcs-loss-timeout", "10")
    assert runner.options.gcs_loss_timeout_s == 10.0 and runner.failsafe.timeout_s == 10.0
    assert runner.options.gcs_loss == "rtl" and runner.options.on_exit == "hold"  # the rest from the log
    assert "given here instead: GCS-loss timeout (--gcs-loss-timeout) 10 s" in said, said


def test_a_first_flight_records_its_safety_settings_and_defaults_still_apply(trio, tmp_path):
    args = build_parser().parse_args(["fly", "trio.yaml", "--connect", "udp://127.0.0.1:14560-14562",
                                      "--gcs-loss-timeout", "30"])
    options = _fly_options(args)
    defaults = FlyOptions()
    assert options.gcs_loss_timeout_s == 30.0
    assert (options.gcs_loss, options.land_timeout_s, options.on_exit) == \
        (defaults.gcs_loss, defaults.land_timeout_s, defaults.on_exit)
    assert options.resume_overrides == {"gcs_loss_timeout_s"}


def test_a_damaged_safety_setting_names_its_field(crashed_log):
    data = json.loads((crashed_log / TAKEOVER_JSON).read_text())
    data["safety"]["gcs_loss_timeout_s"] = "thirty"
    (crashed_log / TAKEOVER_JSON).write_text(json.dumps(data))
    with pytest.raises(TakeoverError, match=r"field safety\.gcs_loss_timeout_s = 'thirty' is not a positive number"):
        read_takeover(crashed_log)


def test_a_record_written_before_safety_settings_were_kept_still_resumes(trio, crashed_log):
    data = json.loads((crashed_log / TAKEOVER_JSON).read_text())
    del data["safety"]
    (crashed_log / TAKEOVER_JSON).write_text(json.dumps(data))
    runner, said = resumed(trio, crashed_log)
    assert runner.options.gcs_loss_timeout_s == FlyOptions().gcs_loss_timeout_s and "safety settings" not in said
