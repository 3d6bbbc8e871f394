"""Benchmark: one SwarmController.step for 43, 1,000 and 10,000 UAVs, and an offline paper flight.

Run: ``.venv/bin/python benchmarks/controller_step.py [--quick]``. Prints the figures and writes
``controller_step.json`` in the results directory (``benchmarks/_results.py``). Bigger layouts keep the hierarchy (more groups and
followers): 1,000 = 1 + 37 x (1 + 26), 10,000 = 1 + 99 x (1 + 100). Each step is timed in the
formed formation (every UAV near its slot, a little noise) mid-stage, single thread.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
from _results import results_dir

from gcs_swarm.control import SwarmController
from gcs_swarm.mission import build_mission, load_mission
from vehicle_sim.dynamics import PointMassModel

ROOT = Path(__file__).resolve().parents[1]
LAYOUTS = {43: (6, 6), 1000: (37, 26), 10000: (99, 100)}


def synthetic_mission(groups: int, followers: int):
    return build_mission({
        "name": f"bench_{groups}x{followers}",
        "altitude_m": 40,
        "fleet": {"groups": groups, "followers_per_group": followers, "spacing_m": 8, "safety_radius_m": 2,
                  "limits": {"max_accel_mps2": 4, "max_speed_mps": 15}},
        "route": {"speed_mps": 5},
        "obstacles": {"items": [{"type": "cylinder", "center_ne_m": [5000, 0], "radius_m": 30}]},
        "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": 300}],
    }, path=f"<bench {groups}x{followers}>")


def time_step(n: int, reps: int) -> dict:
    g, f = LAYOUTS[n]
    t0 = time.perf_counter()
    m = load_mission(ROOT / "missions" / "paper_obstacle.yaml") if n == 43 else synthetic_mission(g, f)
    load_s = time.perf_counter() - t0
    ctrl = SwarmController(m)
    pos0, vel0 = ctrl.initial_state()
    ctrl.step(0.0, pos0, vel0)  # enter the first stage
    t_mid = 0.5 * m.stages[0].duration_s
    lead = np.array(m.route.state(t_mid)[0])
    rng = np.random.default_rng(0)
    pos = lead + m.stage_slots_ned_m(0) + rng.normal(0, 0.3, (m.layout.size, 3))
    vel = np.array(m.route.state(t_mid)[1]) + rng.normal(0, 0.1, (m.layout.size, 3))
    for _ in range(3):
        ctrl.step(t_mid, pos, vel)
    samples = []
    for _ in range(reps):
        a = time.perf_counter()
        ctrl.step(t_mid, pos, vel)
        samples.append(time.perf_counter() - a)
    s = np.array(samples) * 1e3
    return {"uavs": m.layout.size, "groups": g, "followers_per_group": f, "reps": reps,
            "median_ms": float(np.median(s)), "p10_ms": float(np.percentile(s, 10)),
            "p90_ms": float(np.percentile(s, 90)), "mission_load_s": load_s}


def offline_flight(name: str) -> dict:
    m = load_mission(ROOT / "missions" / name)
    ctrl = SwarmController(m)
    pos, _ = ctrl.initial_state()
    model = PointMassModel.at_rest(pos, m.limits)
    dt = 1.0 / m.control_rate_hz
    steps = round(m.duration_s / dt)
    t_ctrl = 0.0
    t0 = time.perf_counter()
    for k in range(steps):
        a = time.perf_counter()
        out = ctrl.step(k * dt, model.pos_ned_m, model.vel_ned_mps)
        t_ctrl += time.perf_counter() - a
        model.step(out.accel_ned_mps2, dt)
    wall = time.perf_counter() - t0
    return {"mission": name, "mission_s": m.duration_s, "rate_hz": m.control_rate_hz, "wall_s": wall,
            "realtime_factor": m.duration_s / wall, "controller_ms_per_step": t_ctrl / steps * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    reps = {43: 2000, 1000: 300, 10000: 40}
    if args.quick:
        reps = {k: max(10, v // 10) for k, v in reps.items()}
    goals = {43: 0.1, 1000: 1.0, 10000: 10.0}
    rows = []
    for n in (43, 1000, 10000):
        r = time_step(n, reps[n])
        r["goal_ms"] = goals[n]
        rows.append(r)
        print(f"step {r['uavs']:6d} uavs: median {r['median_ms']:8.3f} ms (p10 {r['p10_ms']:.3f}, p90 {r['p90_ms']:.3f}; "
              f"goal {goals[n]} ms)  [mission load {r['mission_load_s']:.1f} s]")
    n_ratio = np.log(rows[2]["median_ms"] / rows[1]["median_ms"]) / np.log(rows[2]["uavs"] / rows[1]["uavs"])
    print(f"growth exponent 1,000 -> 10,000 UAVs: {n_ratio:.2f} (1.0 = linear; N log N ~ 1.1)")
    flight = offline_flight("paper_obstacle.yaml")
    print(f"offline flight {flight['mission']}: {flight['mission_s']:.0f} s at {flight['rate_hz']:.0f} Hz in "
          f"{flight['wall_s']:.2f} s wall = {flight['realtime_factor']:.0f}x real time "
          f"(controller {flight['controller_ms_per_step']:.3f} ms/step; goal >= 50x)")
    out = {"benchmark": "controller_step", "python": platform.python_version(), "machine": platform.machine(),
           "steps": rows, "growth_exponent_1k_10k": float(n_ratio), "offline_flight": flight}
    dest = results_dir() / "controller_step.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {dest.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
