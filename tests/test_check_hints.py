"""check's refusals name the fix that works for that stage and figure (issue 25).

A new user getting their own mission with a mast near the route admitted took about 20 edits:
a restore stage's clearance hint said "move the route" where restoring later was the fix, a
refusal of too-close slots ("slots of uavs 1 and 2 are 0.72 m apart") named no field, and a
2-group fleet's default co-leader pattern (a line across the route) was only found by reading
formation.py for ``coleader_pattern``.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from memfleet import TRIO

from gcs_swarm.errors import MissionError
from gcs_swarm.mission import build_mission, load_mission
from gcs_swarm.mission.judgement import _clearance_fix

ROOT = Path(__file__).resolve().parents[1]


def refusal(spec: dict) -> str:
    with pytest.raises(MissionError) as err:
        build_mission(spec, path="mine.yaml")
    return str(err.value)


def test_a_squeeze_that_brings_two_groups_too_close_names_the_stretch_and_the_coleader_pattern():
    mine = copy.deepcopy(TRIO)  # 2 groups: the default co-leader pattern is a line across the route
    mine["stages"][1]["stretch"] = [1.0, 0.2]
    text = refusal(mine)
    assert "slots of uavs 0 and 1 are 1.20 m apart, not more than safety_radius_m 2" in text, text
    assert "stages[1].stretch (1, 0.2: less squeeze)" in text, text
    assert "fleet.group_spacing_m" in text and "fleet.coleader_pattern" in text, text


def test_followers_squeezed_onto_each_other_name_the_group_scale_and_the_follower_fields():
    mine = copy.deepcopy(TRIO) | {"fleet": TRIO["fleet"] | {"followers_per_group": 2}}
    mine["stages"][1] = mine["stages"][1] | {"stretch": [1.0, 1.0], "group_scale": 0.2}
    text = refusal(mine)
    assert "spread the followers of their group: raise stages[1].group_scale (0.2) or fleet.spacing_m or " \
           "fleet.follower_pattern" in text, text
    assert "coleader_pattern" not in text, text


def test_a_restore_beside_an_obstacle_is_told_to_start_later_and_other_stages_to_pass_wider():
    demo = load_mission(ROOT / "missions" / "quick_demo.yaml")
    kinds = {st.kind: st.index for st in demo.stages}
    restore = _clearance_fix(demo, kinds["restore"], 0)
    assert restore.startswith(f"start the restore later (stages[{kinds['restore']}].t_start_s 32), once the "
                              "formation has passed it"), restore
    squeeze = _clearance_fix(demo, kinds["reshape"], 0)
    assert "later" not in squeeze and "obstacles.detour_margin_m" in squeeze and "route.segments" in squeeze, squeeze


def test_check_json_gives_each_refusal_its_kind_field_and_value_and_no_float_noise(tmp_path, capsys):
    import json
    import re

    from gcs_swarm.cli import main

    text = (ROOT / "missions" / "quick_demo.yaml").read_text(encoding="utf-8")
    mine = tmp_path / "mine.yaml"  # the squeeze made twice as fast: more acceleration than allowed
    mine.write_text(text.replace("duration_s: 12\n", "duration_s: 6\n"), encoding="utf-8")
    main(["check", str(mine), "--json", "--linear"])
    out = capsys.readouterr().out
    report = json.loads(out)
    assert not report["admitted"]
    first = report["refusals"][0]
    assert (first["kind"], first["stage"], first["field"], first["value"]) == ("accel", 1, "stages[1].duration_s", 6.0), first
    noise = re.findall(r"\d+\.\d{4,}", out)
    assert not noise, f"numbers with float noise in check --json: {noise[:5]}"
    assert all(isinstance(ob["center_ne_m"], list) and isinstance(ob["radius_m"], float)
               for ob in report["obstacles"]), report["obstacles"]


def test_the_documented_default_frequency_cap_is_the_one_a_mission_gets():
    """Issue 25: omega_max_rad_s's default was documented as 0.5 / (lag + dt), without the loop
    delay's 0.15 s: quick_demo's cap is 1.43 rad/s, not the 2.5 the text gave."""
    import gcs_swarm.mission as mission_pkg
    from gcs_swarm.control.timescale import LOOP_LATENCY_S
    from gcs_swarm.mission.feasibility import omega_max_of
    from gcs_swarm.mission.schema import ControlSpec

    demo = load_mission(ROOT / "missions" / "quick_demo.yaml")
    lag, dt = demo.limits.accel_lag_s, 1.0 / demo.spec.control.rate_hz
    assert omega_max_of(demo) == pytest.approx(0.5 / (lag + dt + LOOP_LATENCY_S))
    title = ControlSpec.model_fields["omega_max_rad_s"].title or ""
    for text in (title, mission_pkg.__doc__ or ""):
        assert f"{LOOP_LATENCY_S:g} s" in text, text
