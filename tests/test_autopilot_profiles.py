"""One profile per autopilot (issue 21): each profile's values as documented, and read by all.

The values are the measured facts of README.md and docs/real_autopilots.md; the mode names
must be modes the link can command on that autopilot.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest

from gcs_swarm.autopilots import ARDUCOPTER, PROFILES, PX4, AutopilotKind, profile_for
from gcs_swarm.control.timescale import LOOP_LATENCY_S
from gcs_swarm.errors import ModeError
from gcs_swarm.flight.plants import PLANTS
from gcs_swarm.link import modes
from gcs_swarm.live.landing import confirming_modes


def test_arducopter_flies_in_guided_brakes_to_hold_and_takes_off_by_command():
    p = profile_for(AutopilotKind.ARDUPILOT)
    assert p is ARDUCOPTER and p.name == "ArduCopter" and p.plant == "arducopter"
    assert (p.flying_mode, p.hold_mode, p.land_mode) == ("GUIDED", "BRAKE", "LAND")
    assert p.rtl_modes == ("RTL", "SMART_RTL", "LAND")
    assert (p.takeoff, p.mode_entry_stream_s, p.takeoff_alt_amsl, p.command_unset) == ("command", 0.0, False, 0.0)
    assert not p.param_int_bytewise
    assert p.loop_latency_s == LOOP_LATENCY_S == 0.15  # the general allowance is ArduCopter's
    assert (p.drag_feedforward_per_s, p.consistent_velocity, p.setpoint_timeout_s) == (0.0, False, 3.0)  # GUID_TIMEOUT
    g = p.gcs_loss
    assert (g.action_param, g.land, g.rtl, g.off) == ("FS_GCS_ENABLE", 5, 1, 0)
    assert (g.timeout_param, g.timeout_min_s, g.timeout_max_s, g.timeout_whole_s) == ("FS_GCS_TIMEOUT", 2.0, 120.0, False)
    assert g.also_set == ()


def test_px4_streams_before_offboard_holds_in_hold_and_takes_off_on_the_stream():
    p = profile_for("px4")
    assert p is PX4 and p.name == "PX4" and p.plant == "px4"
    assert (p.flying_mode, p.hold_mode, p.land_mode) == ("OFFBOARD", "HOLD", "LAND")
    assert p.rtl_modes == ("RTL", "LAND")
    # OFFBOARD only after > 1 s of setpoints at > 2 Hz: 1.5 s streamed first
    assert p.takeoff == "stream" and p.mode_entry_stream_s == 1.5 and p.mode_entry_stream_s > 1.0
    assert p.takeoff_alt_amsl and math.isnan(p.command_unset)  # MAV_CMD_NAV_TAKEOFF altitude AMSL
    assert p.param_int_bytewise
    assert (p.loop_latency_s, p.drag_feedforward_per_s, p.consistent_velocity) == (0.2, 0.78, True)
    assert p.setpoint_timeout_s == 1.0  # COM_OF_LOSS_T
    g = p.gcs_loss
    assert (g.action_param, g.land, g.rtl, g.off) == ("NAV_DLL_ACT", 3, 2, 0)
    assert (g.timeout_param, g.timeout_min_s, g.timeout_max_s, g.timeout_whole_s) == ("COM_DL_LOSS_T", 5.0, 300.0, True)
    assert g.also_set == (("COM_OBL_RC_ACT", 5.0),)  # Hold, not Return, when the setpoints stop


@pytest.mark.parametrize("kind", list(PROFILES))
def test_every_mode_of_a_profile_is_one_the_link_can_command(kind):
    p = PROFILES[kind]
    assert p.kind is kind and p.plant in PLANTS
    for name in (p.flying_mode, p.hold_mode, p.land_mode, *p.rtl_modes):
        spec = modes.encode_mode(kind, name)
        assert spec.name == name, f"{p.name}: {name} encodes as {spec.name}"
        assert modes.decode_mode(kind, spec.custom_mode) == name, f"{p.name}: {name} does not decode back"


def test_a_generic_autopilot_has_no_profile_and_the_error_names_those_there_are():
    with pytest.raises(ModeError, match=r"no autopilot profile for .*generic.*flies ArduCopter, PX4"):
        profile_for(AutopilotKind.GENERIC)
    with pytest.raises(ModeError, match="'betaflight'"):
        profile_for("betaflight")
    assert set(PROFILES) == {AutopilotKind.ARDUPILOT, AutopilotKind.PX4}


def test_the_kind_stays_importable_where_it_was():
    from gcs_swarm.link import AutopilotKind as from_link

    assert from_link is modes.AutopilotKind is AutopilotKind


def test_a_profile_is_frozen():
    with pytest.raises(AttributeError):
        PX4.flying_mode = "POSCTL"  # type: ignore[misc]


@pytest.mark.parametrize("kind", list(PROFILES))
@pytest.mark.parametrize("action", ["land", "rtl", "hold"])
def test_a_landing_is_confirmed_by_modes_the_autopilot_has(kind, action):
    """bring_down confirms by the HEARTBEAT's custom_mode of each of these: one the autopilot
    does not have made an RTL of a PX4 fleet raise ModeError (SMART_RTL is ArduCopter's)."""
    p = PROFILES[kind]
    got = confirming_modes(kind, action, p.hold_mode)
    assert got == {"land": (p.land_mode,), "rtl": p.rtl_modes, "hold": (p.hold_mode,)}[action]
    for name in got:
        modes.encode_mode(kind, name)  # raises ModeError for a mode it does not have
    assert confirming_modes(None, "rtl", "BRAKE") == ARDUCOPTER.rtl_modes  # no HEARTBEAT yet


PKG = Path(__file__).resolve().parents[1] / "gcs_swarm"


def _modules_outside_the_profiles():
    for path in sorted(PKG.rglob("*.py")):
        if path.relative_to(PKG).parts[0] != "autopilots":
            yield path, ast.parse(path.read_text(encoding="utf-8"))


def test_no_module_outside_the_profiles_names_a_mode_or_failsafe_parameter_of_its_own():
    """A string that is one of the profiles' modes or GCS-loss parameters ("OFFBOARD",
    "FS_GCS_ENABLE", ...) outside gcs_swarm/autopilots/ is a table of its own again (prose in
    docstrings and messages may name them). vehicle_sim plays the autopilots and is not read."""
    names = set()
    for p in PROFILES.values():
        g = p.gcs_loss
        names |= {p.flying_mode, p.hold_mode, p.land_mode, *p.rtl_modes,
                  g.action_param, g.timeout_param, *(name for name, _ in g.also_set)}
    found = [f"{path.relative_to(PKG.parent)}:{node.lineno} {node.value!r}"
             for path, tree in _modules_outside_the_profiles() for node in ast.walk(tree)
             if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names]
    assert not found, "read these from gcs_swarm.autopilots.profile_for(kind): " + "; ".join(found)


def test_only_the_mode_encoding_branches_on_the_autopilot_kind():
    """``AutopilotKind.PX4`` / ``.ARDUPILOT`` are named only where HEARTBEAT's autopilot and
    custom_mode are decoded (link/modes.py); everything else asks the profile."""
    allowed = {PKG / "link" / "modes.py"}
    found = [f"{path.relative_to(PKG.parent)}:{node.lineno} AutopilotKind.{node.attr}"
             for path, tree in _modules_outside_the_profiles() if path not in allowed for node in ast.walk(tree)
             if isinstance(node, ast.Attribute) and node.attr in ("PX4", "ARDUPILOT")
             and isinstance(node.value, ast.Name) and node.value.id == "AutopilotKind"]
    assert not found, "read these from gcs_swarm.autopilots.profile_for(kind): " + "; ".join(found)
