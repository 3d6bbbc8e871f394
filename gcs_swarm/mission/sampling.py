"""Random missions with masts beside the route: the population issue 20 measured the check on.

:func:`random_mission` draws one mission as plain data (the YAML's fields), seeded: 3-5 groups of
a co-leader and 1-3 followers, 7-10 m between neighbours, a 2 m safety radius, 3 m/s^2 and 8 m/s;
the leader at 3 m/s on a leg of 120-200 m and a turn of 45 or 70 degrees on a 60-120 m radius;
four stages (form, a reshape squeezing the formation across, restore, turn) of 18-30 s each; and
``obstacles`` vertical cylinders of radius 2-5 m standing 10-35 m beside the first 30-110 m of
the route. The property tests (``tests/test_detours_property.py``) and the benchmark
(``benchmarks/random_missions.py``) both draw from it, so their figures describe the same
population.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["random_mission"]


def random_mission(rng: np.random.Generator, obstacles: int, *, name: str = "random") -> dict[str, Any]:
    """One mission as plain data (see the module docstring); ``obstacles`` masts (0-2 in the
    issue's population)."""
    groups = int(rng.integers(3, 6))
    followers = int(rng.integers(1, 4))
    spacing = round(float(rng.uniform(7.0, 10.0)), 2)
    heading = round(float(rng.uniform(-180.0, 180.0)), 1)
    leg = round(float(rng.uniform(120.0, 200.0)), 1)
    turn = {"radius_m": round(float(rng.uniform(60.0, 120.0)), 1), "angle_deg": float(rng.choice([-70, -45, 45, 70]))}
    stages: list[dict[str, Any]] = []
    t = 0.0
    for kind in ("form", "reshape", "restore", "turn"):
        d = round(float(rng.uniform(18.0, 30.0)), 1)
        st: dict[str, Any] = {"name": kind, "kind": kind, "t_start_s": round(t, 1), "duration_s": d}
        if kind == "reshape":
            st["stretch"] = [round(float(rng.uniform(1.1, 1.4)), 2), round(float(rng.uniform(0.6, 0.9)), 2)]
            st["group_scale"] = round(float(rng.uniform(0.8, 1.0)), 2)
        stages.append(st)
        t = round(t + d, 1)
    fwd = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
    right = np.array([-fwd[1], fwd[0]])
    items = []
    for _ in range(obstacles):
        along = float(rng.uniform(30.0, 110.0))
        across = float(rng.uniform(10.0, 35.0)) * float(rng.choice([-1.0, 1.0]))
        ne = (along * fwd + across * right).round(2).tolist()
        items.append({"type": "cylinder", "center_ne_m": ne, "radius_m": round(float(rng.uniform(2.0, 5.0)), 2),
                      "height_m": 60.0})
    return {
        "name": name, "altitude_m": 20.0, "duration_s": round(t + 2.0, 1),
        "fleet": {"groups": groups, "followers_per_group": followers, "spacing_m": spacing, "safety_radius_m": 2.0,
                  "limits": {"max_accel_mps2": 3.0, "max_speed_mps": 8.0, "accel_lag_s": 0.15}},
        "route": {"heading_deg": heading, "speed_mps": 3.0, "accel_mps2": 0.5,
                  "segments": [{"leg_m": leg}, {"turn": turn}]},
        "obstacles": {"safety_distance_m": 3.0, "items": items},
        "stages": stages,
        "control": {"rate_hz": 20.0, "nominal_omega_rad_s": 0.08},
    }
