"""Issue 20: when the vehicles cannot follow, the flight slows, holds or stops; it never flies on.

The governor's rules on literal inputs (pure), and the kernel acting on them. The stories of a
flight it stops are in tests/test_live_memory.py (a mission whose prediction refused it, flown
anyway) and in the README (the paper's obstacle mission at speed-up 10 on a starved host).
"""

from __future__ import annotations

import math

import pytest

from gcs_swarm.flight.governor import (
    CLEAR_S,
    HOLD_LIMIT_S,
    MAX_HOLDS,
    STRAIN_S,
    FlightGovernor,
)


def gov() -> FlightGovernor:
    return FlightGovernor(safety_radius_m=2.0, safety_distance_m=3.0)


def calm(g: FlightGovernor, t: float) -> object:
    return g.update(t, min_separation_m=6.0, min_clearance_m=math.inf, not_following=0, telemetry_lag_s=0.01)


def test_a_healthy_flight_is_left_alone():
    g = gov()
    assert all(calm(g, t) is None for t in range(100))


def test_vehicles_that_cannot_follow_slow_the_pace_then_hold_then_it_comes_back():
    g = gov()
    strained = dict(min_separation_m=6.0, min_clearance_m=math.inf, not_following=2, telemetry_lag_s=0.01)
    a = g.update(0.0, **strained)
    assert a is not None and a.kind == "pace" and a.rate == 0.5 and "2 vehicle(s) cannot follow" in a.reason
    assert g.update(1.0, **strained) is None
    a = g.update(STRAIN_S + 0.1, **strained)
    assert a is not None and a.kind == "pace" and a.rate == 0.25
    a = g.update(2 * STRAIN_S + 0.2, **strained)
    assert a is not None and a.kind == "hold" and g.holding
    t = 2 * STRAIN_S + 0.3
    assert calm(g, t) is None
    a = calm(g, t + CLEAR_S)
    assert a is not None and a.kind == "resume" and a.rate == 0.25  # at the slowed pace
    assert calm(g, t + CLEAR_S + 1) is None  # not at once back to full pace
    a = calm(g, t + 2 * CLEAR_S + 0.1)
    assert a is not None and a.kind == "pace" and a.rate == 1.0


def test_two_vehicles_too_close_hold_at_once_and_a_hold_that_does_not_clear_stops():
    g = gov()
    close = dict(min_separation_m=2.3, min_clearance_m=math.inf, not_following=0, telemetry_lag_s=0.01)
    a = g.update(0.0, **close)
    assert a is not None and a.kind == "hold" and "2.30 m apart, within 1.2 x the safety radius 2 m" in a.reason
    assert g.update(HOLD_LIMIT_S - 1, **close) is None
    a = g.update(HOLD_LIMIT_S + 0.1, **close)
    assert a is not None and a.kind == "stop" and a.reason.startswith("held for 20 s and still two vehicles")


def test_a_vehicle_inside_an_obstacles_safety_distance_holds():
    a = gov().update(0.0, min_separation_m=6.0, min_clearance_m=2.5, not_following=0, telemetry_lag_s=0.0)
    assert a is not None and a.kind == "hold" and "inside the safety distance 3 m" in a.reason


def test_a_late_telemetry_slows_the_pace_and_repeated_holds_stop_the_flight():
    g = gov()
    late = dict(min_separation_m=6.0, min_clearance_m=math.inf, not_following=0, telemetry_lag_s=0.8)
    a = g.update(0.0, **late)
    assert a is not None and a.kind == "pace" and "0.80 s late in vehicle time" in a.reason
    t = 0.0
    kinds = []
    for _ in range(200):
        t += 0.5
        act = g.update(t, **late) if t % 16 < 10 else calm(g, t)
        if act is not None:
            kinds.append(act.kind)
            if act.kind == "stop":
                break
    assert kinds.count("hold") == MAX_HOLDS and kinds[-1] == "stop"


def test_the_kernel_holds_the_mission_clock_and_de_rates_the_gains():
    """The kernel applies the governor: a hold pauses the mission clock (not the operator's
    pause: an operator's own pause is left to the operator), a slower pace de-rates the
    formation's bandwidth."""
    from pathlib import Path

    import numpy as np

    from gcs_swarm.flight import ControlPolicy, FlightKernel
    from gcs_swarm.flight.governor import GovernorAction
    from gcs_swarm.mission import load_mission

    m = load_mission(Path(__file__).resolve().parents[1] / "missions" / "quick_demo.yaml")
    n = m.layout.size
    k = FlightKernel(ControlPolicy(m), names=[f"v{i}" for i in range(n)], flying_modes=["GUIDED"] * n,
                     px4=np.zeros(n, bool), offset_ned_m=np.zeros(3), rate_hz=20.0, stale_s=1.0)
    k.control.start_mission(0.0)
    k.governor.pace = 1
    k.governor.update = lambda *a, **kw: GovernorAction("pace", 0.5, "test")  # type: ignore[method-assign]
    events = k._govern(1.0, 6.0, math.inf, 1, 0.0)
    assert events[0].kind == "slowed"
    assert k.control.ctrl.bandwidth_limit_rad_s == pytest.approx(0.7 * m.control_plan().gains.omega_max_rad_s)
    assert k.control.clock.rate(3.5) == (0.5, 0.0)
    k.governor.update = lambda *a, **kw: GovernorAction("hold", 0.0, "test")  # type: ignore[method-assign]
    assert k._govern(4.0, 2.1, math.inf, 0, 0.0)[0].kind == "held" and k.control.clock.paused
    k.governor.update = lambda *a, **kw: GovernorAction("resume", 0.5, "test")  # type: ignore[method-assign]
    assert k._govern(5.0, 6.0, math.inf, 0, 0.0)[0].kind == "hold_released" and not k.control.clock.paused
    k.control.pause(6.0)  # the operator's own pause is theirs to resume
    k.governor.update = lambda *a, **kw: GovernorAction("resume", 0.5, "test")  # type: ignore[method-assign]
    assert k._govern(7.0, 6.0, math.inf, 0, 0.0) == [] and k.control.clock.paused
