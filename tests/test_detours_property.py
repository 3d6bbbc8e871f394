"""Issue 20's proof: random missions with masts beside the route, on every autopilot's model.

Drawn from ``gcs_swarm.mission.sampling.random_mission`` (the issue's population: 3-5 groups,
7-10 m spacing, a leg and a turn, four stages of 18-30 s, 0-2 masts 10-35 m beside the route).
Every mission ``gcs-swarm check`` admits (its default: the closed loop on ArduCopter's model)
flies ``simulate`` with its verdict passed on the ideal, ArduCopter and PX4 plants: no deadline
missed, no pair closer than the safety radius, no uav closer to a mast than its safety distance.
Every mission it refuses names the field to change. The slow tier draws a few
(``GCS_SWARM_PROPERTY_EXAMPLES``, default 2: each is a check and three flights, ~20 s of CPU);
``benchmarks/random_missions.py`` flies 50 and prints the figures.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_swarm.errors import MissionError
from gcs_swarm.flight.predict import planned_for, predict_flight
from gcs_swarm.mission import build_mission
from gcs_swarm.mission.sampling import random_mission
from gcs_swarm.offline import simulate
from gcs_swarm.verdict import flight_verdict

PLANTS = ("ideal", "arducopter", "px4")


def _admitted_flies_on_every_plant(seed: int, masts: int) -> None:
    data = random_mission(np.random.default_rng(seed), masts, name=f"random-{seed}")
    try:
        m = build_mission(data, path="random.yaml")
    except MissionError as exc:
        assert exc.field and (exc.field.startswith(("stages[", "obstacles.items[", "fleet.", "route."))), exc
        assert str(exc).startswith(f"random.yaml: {exc.field}: "), exc
        return
    _, pred = predict_flight(m, "arducopter")
    if not pred.ok:
        assert all(r.field and r.message for r in pred.refusals)
        return
    for plant in PLANTS:
        flown = planned_for(m, plant) if plant != "ideal" else m
        with tempfile.TemporaryDirectory() as log:
            v = flight_verdict(simulate(flown, log, plant=plant))
        assert v.ok, (plant, seed, masts, v.line)


@pytest.mark.slow
@settings(max_examples=int(os.environ.get("GCS_SWARM_PROPERTY_EXAMPLES", "2")), deadline=None,
          suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 10_000), masts=st.integers(0, 2))
def test_every_admitted_random_mission_flies_on_every_autopilot(seed, masts):
    _admitted_flies_on_every_plant(seed, masts)
