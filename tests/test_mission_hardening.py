"""Issue 12, as a new user tried it: hostile or mistaken mission files get a clear, named error.

One test per row of the issue's table (the loader's rows and the feasibility messages' rows).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml

from gcs_swarm.errors import InfeasibleStageError, MissionError
from gcs_swarm.mission import build_mission, load_mission
from gcs_swarm.mission.schema import MAX_UAVS
from gcs_swarm.mission.yamlload import MAX_DEPTH, MAX_FILE_BYTES, short_repr

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
DEMO_TEXT = (MISSIONS / "quick_demo.yaml").read_text()


def _write(tmp_path: Path, text: str, name: str = "m.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _demo() -> dict:
    return yaml.safe_load(DEMO_TEXT)


def _bomb_line(anchor: str, prev: str) -> str:
    item = f"*{prev}" if prev else '"lol"'
    return f"{anchor}: &{anchor} [{', '.join([item] * 9)}]\n"


BOMB = "".join(_bomb_line(a, b) for a, b in zip("abcdefghi", ["", *"abcdefgh"], strict=True)) + "name: *i\n"


def test_a_billion_laughs_inside_name_is_refused_at_once(tmp_path):
    start = time.perf_counter()
    with pytest.raises(MissionError, match=r"m\.yaml: refused at line \d+, column \d+: aliases expand to more than"):
        load_mission(_write(tmp_path, BOMB))
    assert time.perf_counter() - start < 2.0


def test_deep_nesting_is_refused_without_a_recursion_error(tmp_path):
    text = "name: " + "[" * 20_000 + "]" * 20_000 + "\n"
    with pytest.raises(MissionError, match=f"nested deeper than {MAX_DEPTH} levels") as info:
        load_mission(_write(tmp_path, text))
    assert info.value.__cause__ is None and len(str(info.value)) < 200


def test_a_key_given_twice_is_refused_naming_both_lines(tmp_path):
    text = DEMO_TEXT.replace("altitude_m: 20\n", "altitude_m: 20\naltitude_m: 200\n")
    with pytest.raises(MissionError, match=r"line 12, .*key 'altitude_m' given twice \(first at line 11\)"):
        load_mission(_write(tmp_path, text))


@pytest.mark.parametrize("word", ["yes", "on", "true", "1:30", '"3"'])
def test_a_yaml_11_boolean_or_sexagesimal_is_not_taken_for_a_number(tmp_path, word):
    text = DEMO_TEXT.replace("  speed_mps: 3\n", f"  speed_mps: {word}\n")
    with pytest.raises(MissionError) as info:
        load_mission(_write(tmp_path, text))
    assert info.value.field == "route.speed_mps"
    assert "valid number" in str(info.value)
    if word == "yes":
        assert "got 'yes' (a YAML 1.1 boolean word is a string here, not a number)" in str(info.value)


def test_plain_words_stay_strings_and_core_numbers_still_parse(tmp_path):
    text = DEMO_TEXT.replace("name: quick_demo", "name: yes").replace("altitude_m: 20", "altitude_m: 2.0e1")
    m = load_mission(_write(tmp_path, text))
    assert m.name == "yes" and m.altitude_m == 20.0


def test_a_typo_is_shown_with_did_you_mean_and_every_error_is_listed():
    data = _demo()
    data["fleet"]["grups"] = data["fleet"].pop("groups")
    data["route"]["speed_mps"] = -1
    with pytest.raises(MissionError) as info:
        build_mission(data, path="typo.yaml")
    err = info.value
    msg = str(err)
    assert err.field == "fleet.grups"
    assert msg.startswith("typo.yaml: fleet.grups: unknown field; did you mean `groups`?")
    assert "(3 problems; all of them:)" in msg
    assert "- fleet.groups: required field missing" in msg and "- route.speed_mps: " in msg
    assert [f for f, _, _ in err.errors] == ["fleet.grups", "fleet.groups", "route.speed_mps"]


def test_a_huge_fleet_is_refused_before_anything_is_built():
    data = _demo()
    data["fleet"].update(groups=1000, followers_per_group=299)  # 300,001 uavs
    start = time.perf_counter()
    with pytest.raises(MissionError, match=f"300,001 uavs, more than the {MAX_UAVS:,}") as info:
        build_mission(data, path="big.yaml")
    assert info.value.field == "fleet"
    assert time.perf_counter() - start < 1.0


def test_a_huge_file_is_refused_by_its_size(tmp_path):
    p = _write(tmp_path, DEMO_TEXT + "#" * MAX_FILE_BYTES)
    with pytest.raises(MissionError, match="bytes, more than the"):
        load_mission(p)


def test_error_values_are_shortened():
    data = _demo()
    data["name"] = [list(range(1000))] * 1000
    with pytest.raises(MissionError) as info:
        build_mission(data, path="long.yaml")
    assert len(str(info.value)) < 300
    assert len(short_repr("x" * 10_000)) <= 80


def test_a_leader_too_fast_names_the_value_and_the_limit():
    data = _demo()
    data["route"]["speed_mps"] = 10
    with pytest.raises(MissionError, match=r"10 >= 7\.2 = max_speed_mps 8 x speed_margin 0\.9") as info:
        build_mission(data, path="fast.yaml")
    assert info.value.field == "route.speed_mps" and info.value.value == 10


def test_a_stage_too_fast_names_the_value_and_the_limit():
    data = _demo()
    data["stages"][0]["duration_s"] = 4
    with pytest.raises(InfeasibleStageError,
                       match=r"needs \d+\.\d\d m/s\^2 > 2\.80 = accel_margin 0\.8 x max_accel_mps2 3\.5"):
        build_mission(data, path="fast.yaml")


def test_a_path_into_an_obstacle_is_bent_around_it_not_refused():
    """A mast on the route: the planner opens the formation around it (tests/test_detours.py);
    the refusal is kept for what cannot be flown (an obstacle reached too soon, a gate too
    narrow), naming the obstacle."""
    data = _demo()
    data["obstacles"]["items"] = [{"type": "cylinder", "center_ne_m": [60, 0], "radius_m": 3, "height_m": 40}]
    m = build_mission(data, path="mast.yaml")
    assert [d.obstacles for d in m.detours.detours] == [(0,)]
    assert m.feasibility is not None and min(min(p.clearance_m) for p in m.feasibility.stages) >= 3.0
    data["obstacles"]["items"] = [{"type": "cylinder", "center_ne_m": [22, 0], "radius_m": 2, "height_m": 40},
                                  {"type": "cylinder", "center_ne_m": [0, -24], "radius_m": 2, "height_m": 40}]
    with pytest.raises(InfeasibleStageError) as info:
        build_mission(data, path="near.yaml")
    assert "obstacle 1" in str(info.value) and info.value.field == "obstacles.items[1]"


def test_a_near_miss_is_a_warning_and_the_mission_still_flies():
    data = _demo()
    # the route's speed within 20 % of the stage's speed room makes the stage's peak speed a near miss
    data["route"]["speed_mps"] = 5.0
    data["route"]["segments"] = [{"leg_m": 400}]
    m = build_mission(data, path="near.yaml")
    assert any("within 20% of the 7.20 allowed" in w for w in m.warnings), m.warnings


def test_core_schema_scalars_and_merge_keys():
    from gcs_swarm.mission.yamlload import read_mission_yaml

    data = read_mission_yaml("d: &d {a: 1, b: 2}\nx: {<<: *d, b: 3}\nn: [0x1F, 0o17, 017, 1_000, off, ~]\n",
                             path="t.yaml")
    assert data == {"d": {"a": 1, "b": 2}, "x": {"a": 1, "b": 3}, "n": [31, 15, 17, "1_000", "off", None]}
