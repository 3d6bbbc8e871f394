"""The separation once a tick (issue 21): the kernel's one kd-tree gives the governor, the
status line, the snapshot (MQTT) and the web view's closest pair; nobody builds another."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import gcs_swarm.flight.kernel as kernel_mod
import gcs_swarm.web.server as server_mod
from gcs_swarm.control.obstacles import ObstacleSet
from gcs_swarm.flight.fly import InMemoryFlight
from gcs_swarm.flight.kernel import separation_and_clearance
from gcs_swarm.flight.plants import make_plant
from gcs_swarm.live import LiveSnapshot
from gcs_swarm.live.events import EventBus
from gcs_swarm.mission import load_mission
from gcs_swarm.web import LiveView, WebConfig, worst_pair

DEMO = Path(__file__).resolve().parents[1] / "missions" / "quick_demo.yaml"


def test_the_kernel_computes_the_separation_once_a_tick_and_shares_the_pair(monkeypatch):
    mission = load_mission(DEMO)
    calls: list[int] = []
    real = kernel_mod.separation_and_clearance

    def spy(pos, flying, obstacles):
        calls.append(1)
        return real(pos, flying, obstacles)

    monkeypatch.setattr(kernel_mod, "separation_and_clearance", spy)
    flight = InMemoryFlight(mission, make_plant("ideal", mission.start_ned_m, mission.limits))
    cmds = []
    flight.run(lambda tick: cmds.append(tick.cmd), ticks=40)
    assert len(calls) == len(cmds) == 40, f"{len(calls)} searches in {len(cmds)} ticks"
    for c in cmds:
        found = worst_pair(c.pos_ned_m, c.flying)
        assert found is not None and c.closest_pair == (found[1], found[2])
        assert math.isclose(c.min_separation_m, found[0])


def test_the_pair_is_the_closest_flying_pair_or_not_known():
    pos = np.array([[0.0, 0, 0], [10, 0, 0], [13, 0, 0], [30, 0, 0], [31, 0, 0]])
    obstacles = ObstacleSet.from_json([])
    flying = np.ones(5, bool)
    sep, clear, pair = separation_and_clearance(pos, flying, obstacles)
    assert (sep, clear, pair) == (1.0, math.inf, (3, 4))
    flying[4] = False  # uav 3's nearest is landed: the distance counts it, the flying pair is not known
    sep, _, pair = separation_and_clearance(pos, flying, obstacles)
    assert sep == 1.0 and pair is True
    flying[:] = [True, False, False, False, False]
    assert separation_and_clearance(pos, flying, obstacles)[2] is None  # fewer than two flying


def test_the_web_view_names_the_kernels_pair_without_searching(monkeypatch):
    n = 4
    pos = np.array([[0.0, 0, -20], [50, 0, -20], [0, 50, -20], [50, 3, -20]])
    searched: list[int] = []
    real = server_mod.worst_pair
    monkeypatch.setattr(server_mod, "worst_pair", lambda p, a: searched.append(1) or real(p, a))

    def snap(pair):
        return LiveSnapshot(phase="mission", t_s=1.0, stage=0, stage_name="form", stage_progress=0.1,
                            stage_count=1, paused=False, pos_ned_m=pos, vel_ned_mps=np.zeros((n, 3)),
                            flying=np.ones(n, bool), conditions={"flying": n}, group_err_m=[0.1],
                            min_separation_m=3.0, max_age_s=0.05, fleet_state=None, closest_pair=pair)

    class Runner:
        mission = load_mission(DEMO)
        vehicles = ()
        phase = "mission"
        bus = EventBus()

    class Page:
        def offer(self, text: str) -> None:
            pass

    view = LiveView(WebConfig(port=0))
    view.clients.add(Page())  # type: ignore[arg-type]  # someone is watching: frames are made
    view._check_scene = lambda runner: None  # type: ignore[method-assign]
    view._service(Runner(), snap((1, 3)))  # type: ignore[arg-type]
    assert view._pair == (1, 3) and searched == []
    view._pair_s = view._last_frame_s = -math.inf
    view._service(Runner(), snap(True))  # type: ignore[arg-type]
    assert view._pair == (1, 3) and searched == [1], "not known: the view looks itself"


@pytest.mark.parametrize("n", [1, 2, 3, 10, 43, 96])
def test_the_compiled_search_of_a_small_fleet_is_the_kd_tree_search(n):
    """Up to SMALL_FLEET_MAX vehicles the kernel's separation is a compiled loop over every
    pair; the kd-tree twin (any size) must give the same distance, pair and clearance, with
    vehicles not flying, never seen (NaN), and obstacles beside, above and around them."""
    rng = np.random.default_rng(n)
    obstacles = ObstacleSet.from_json([
        {"type": "cylinder", "center_ned_m": [5.0, 5.0, 0.0], "radius_m": 4.0, "top_down_m": -12.0},
        {"type": "cylinder", "center_ned_m": [-20.0, 0.0, 0.0], "radius_m": 3.0, "top_down_m": None},
        {"type": "sphere", "center_ned_m": [0.0, -15.0, -10.0], "radius_m": 2.0}], safety_distance_m=1.0)
    for trial in range(25):
        pos = rng.uniform(-30, 30, (n, 3)) * [1.0, 1.0, 0.6] - [0.0, 0.0, 10.0]
        if n > 2 and trial % 3 == 0:
            pos[rng.choice(n, size=n // 3, replace=False)] = np.nan  # never seen
        if n > 1 and trial % 5 == 0:
            pos[-1] = pos[0]  # two in one place
        flying = rng.random(n) < 0.7
        for obs in (obstacles, ObstacleSet.from_json([])):
            small = separation_and_clearance(pos, flying, obs)
            tree = kernel_mod.separation_and_clearance_kdtree(pos, flying, obs)
            assert small[0] == pytest.approx(tree[0], rel=1e-12, abs=1e-12)
            assert small[1] == pytest.approx(tree[1], rel=1e-12, abs=1e-12)
            if not (n > 1 and trial % 5 == 0):  # a tie chooses either pair
                assert small[2] == tree[2], (trial, small, tree)
