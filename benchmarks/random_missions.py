"""Issue 20's population: random missions with 0-2 masts beside the route, admitted and flown.

For a seeded set of missions (``gcs_swarm.mission.sampling.random_mission``: 3-5 groups of 1 + 1-3,
7-10 m spacing, a leg and a turn, form / reshape / restore / turn stages of 18-30 s, 0-2 masts of
radius 2-5 m placed 10-35 m beside the first 30-110 m of the route), this loads each mission (the
loader's linear check with its detours), predicts it as ``gcs-swarm check`` does (closed loop on
the ArduCopter model, the default), and flies every admitted one on every plant as
``gcs-swarm simulate --autopilot P`` does, judging the flight's own verdict. It prints, per plant,
how many were admitted and how many of those passed, every failure with its verdict line, and
writes the figures as JSON (``benchmarks/_results.py``: outside the repository by default).

    .venv/bin/python benchmarks/random_missions.py [--count 50] [--seed 20] [--plants ideal,arducopter,px4]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time

import numpy as np
from _results import write_results

from gcs_swarm.errors import MissionError
from gcs_swarm.flight.predict import planned_for, predict_flight
from gcs_swarm.mission import build_mission
from gcs_swarm.mission.sampling import random_mission
from gcs_swarm.offline import simulate
from gcs_swarm.verdict import flight_verdict


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--seed", type=int, default=20)
    ap.add_argument("--plants", default="ideal,arducopter,px4")
    ap.add_argument("--check", default="arducopter", help="the autopilot check predicts on (default arducopter)")
    args = ap.parse_args(argv)
    plants = [p.strip() for p in args.plants.split(",") if p.strip()]
    rng = np.random.default_rng(args.seed)
    rows = []
    t0 = time.perf_counter()
    for i in range(args.count):
        n_ob = int(rng.integers(0, 3))
        data = random_mission(rng, n_ob, name=f"random-{args.seed}-{i}")
        row: dict = {"index": i, "obstacles": n_ob, "uavs": 1 + data["fleet"]["groups"] * (1 + data["fleet"]["followers_per_group"])}
        try:
            m = build_mission(data, path=f"random-{i}.yaml")
        except MissionError as exc:
            row.update(loaded=False, admitted=False, reason=str(exc).split("\n")[0])
            rows.append(row)
            print(f"{i:3d} {n_ob} obst: refused by the loader: {row['reason'][:160]}", flush=True)
            continue
        _, pred = predict_flight(m, args.check)
        row.update(loaded=True, detours=len(m.detours), admitted=pred.ok,
                   reason=None if pred.ok else pred.refusals[0].message)
        flights = {}
        if pred.ok:
            for plant in plants:
                flown = planned_for(m, plant) if plant != "ideal" else m
                with tempfile.TemporaryDirectory() as log:
                    s = simulate(flown, log, plant=plant)
                v = flight_verdict(s)
                flights[plant] = {
                    "passed": v.ok, "verdict": v.line,
                    "worst_deadline_err_m": max((st["max_err_m"] or 0.0) for st in s["stages"]),
                    "min_separation_m": s["min_pairwise_distance"]["distance_m"],
                    "min_obstacle_clearance_m": (s["min_obstacle_clearance"] or {}).get("clearance_m"),
                }
        row["flights"] = flights
        rows.append(row)
        figs = " ".join(f"{p}:{'PASS' if f['passed'] else 'FAIL'}({f['worst_deadline_err_m']:.2f} m)"
                        for p, f in flights.items())
        print(f"{i:3d} {n_ob} obst, {len(m.detours)} detour(s): "
              f"{'admitted ' + figs if pred.ok else 'refused: ' + str(row['reason'])[:140]}", flush=True)
    wall = time.perf_counter() - t0
    admitted = [r for r in rows if r["admitted"]]
    summary = {"missions": len(rows), "admitted": len(admitted), "admitted_frac": len(admitted) / max(1, len(rows)),
               "by_obstacles": {k: {"missions": sum(r["obstacles"] == k for r in rows),
                                    "admitted": sum(r["obstacles"] == k and r["admitted"] for r in rows)}
                                for k in (0, 1, 2)},
               "plants": {p: {"flown": sum(p in r.get("flights", {}) for r in admitted),
                              "passed": sum(r.get("flights", {}).get(p, {}).get("passed", False) for r in admitted)}
                          for p in plants},
               "wall_s": round(wall, 1)}
    print(f"admitted {summary['admitted']}/{summary['missions']} ({100 * summary['admitted_frac']:.0f} %); by masts: "
          + ", ".join(f"{k}: {v['admitted']}/{v['missions']}" for k, v in summary["by_obstacles"].items()))
    for p, f in summary["plants"].items():
        print(f"  {p}: {f['passed']}/{f['flown']} admitted missions passed their verdict")
    for r in admitted:
        for p, f in r["flights"].items():
            if not f["passed"]:
                print(f"  FAILED {p} mission {r['index']}: {f['verdict']}")
    out = write_results("random_missions", {"seed": args.seed, "count": args.count, "check": args.check,
                                            "summary": summary, "missions": rows})
    print(f"wrote {out} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
