"""The same mission, the same start, on real autopilots and on vehicle-sim's matching flavour.

Flies MISSION on K real SITL instances (ArduCopter SITL or PX4 SIH, see
``docs/real_autopilots.md`` for building them here), started ``--start`` (default: a line 15 m
apart), then on a vehicle-sim fleet of the matching flavour from the same start at the same
speed-up, and prints per-stage deadline errors (worst formation error), min separation and
saturation side by side. Writes ``real_autopilot-<kind>-<mission>-<start>.json`` in the results
directory (``benchmarks/_results.py``).

    .venv/bin/python benchmarks/real_autopilot.py --autopilot arducopter \\
        --binary /path/to/arducopter [--mission missions/seven_real.yaml] [--start line] [--speedup 4]
    .venv/bin/python benchmarks/real_autopilot.py --autopilot px4 --binary /path/to/bin/px4

The binary defaults to $GCS_SWARM_ARDUCOPTER / $GCS_SWARM_PX4. ``--setpoints accel`` flies the
acceleration-only scheme instead (for the comparison in benchmarks/README.md).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _results import results_dir

from gcs_swarm.live import FlyOptions
from gcs_swarm.live.demo import fly_demo, fly_sitl
from gcs_swarm.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
ENV = {"arducopter": "GCS_SWARM_ARDUCOPTER", "px4": "GCS_SWARM_PX4"}
SIM_FLAVOUR = {"arducopter": "ardupilot", "px4": "px4"}


def figures(summary: dict[str, Any]) -> dict[str, Any]:
    """What the comparison looks at, from a flight's summary.json."""
    mp = summary["min_pairwise_distance"]
    lim = summary["limits"]
    return {
        "deadline_formation_err_m": [round(s["max_formation_err_m"], 4) for s in summary["stages"]],
        "stages": [s["name"] for s in summary["stages"]],
        "min_separation_m": round(mp["distance_m"], 3),
        "min_separation_uavs": mp["uavs"],
        "safety_radius_m": mp["safety_radius_m"],
        "saturated_uav_ticks": lim["saturated_uav_ticks"],
        "lost_uavs": summary["flight"]["lost_uavs"],
    }


def options(log: Path, setpoints: str) -> FlyOptions:
    return FlyOptions(log_dir=log, plots=False, status=False, setpoints=setpoints,  # type: ignore[arg-type]
                      formup_timeout_s=240.0, arm_timeout_s=300.0, ready_timeout_s=300.0,
                      discover_timeout_s=90.0)


async def run(args: argparse.Namespace, logs: Path) -> dict[str, Any]:
    mission = load_mission(args.mission)
    out: dict[str, Any] = {"mission": mission.name, "uavs": mission.layout.size, "start": args.start,
                           "speedup": args.speedup, "autopilot": args.autopilot,
                           "setpoints": args.setpoints, "tolerance_m": round(0.05 * mission.spacing_m, 3)}
    t0 = time.perf_counter()
    real = await fly_sitl(mission, options(logs / "real", args.setpoints), kind=args.autopilot,
                          binary=args.binary, speedup=args.speedup, start=args.start)
    out["real"] = figures(real.summary) | {"wall_s": round(time.perf_counter() - t0, 1)}
    t1 = time.perf_counter()
    sim = await fly_demo(mission, options(logs / "sim", args.setpoints), autopilot=SIM_FLAVOUR[args.autopilot],
                         speedup=args.speedup, start=args.start, seed=1)
    out["vehicle_sim"] = figures(sim.summary) | {"wall_s": round(time.perf_counter() - t1, 1)}
    r, s = out["real"], out["vehicle_sim"]
    out["prediction"] = {
        "deadline_err_diff_m": [round(abs(a - b), 4) for a, b in
                                zip(r["deadline_formation_err_m"], s["deadline_formation_err_m"], strict=True)],
        "min_separation_rel_diff": round(abs(r["min_separation_m"] - s["min_separation_m"]) / r["min_separation_m"], 3),
    }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--autopilot", choices=sorted(ENV), default="arducopter")
    ap.add_argument("--binary", default=None, help="the SITL binary (default: $GCS_SWARM_ARDUCOPTER / $GCS_SWARM_PX4)")
    ap.add_argument("--mission", type=Path, default=ROOT / "missions" / "seven_real.yaml")
    ap.add_argument("--start", default="line", help="grid, line[:SPACING_M] or scatter[:SEED] (default line, 15 m)")
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--setpoints", choices=["velaccel", "accel"], default="velaccel")
    ap.add_argument("--keep-logs", type=Path, default=None, help="keep both flight logs here")
    args = ap.parse_args(argv)
    args.binary = args.binary or os.environ.get(ENV[args.autopilot])
    if not args.binary:
        print(f"real_autopilot: no binary: pass --binary or set ${ENV[args.autopilot]}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        logs = args.keep_logs or Path(tmp)
        res = asyncio.run(run(args, logs))
    res["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(),
                      "load_avg": os.getloadavg()}
    r, s = res["real"], res["vehicle_sim"]
    print(f"{res['mission']} ({res['uavs']} uavs) from {res['start']}, speed-up {res['speedup']:g}, "
          f"{res['setpoints']} setpoints; tolerance {res['tolerance_m']} m, safety radius {r['safety_radius_m']} m")
    print(f"{'':24s}{'real ' + res['autopilot']:>20s}{'vehicle-sim':>16s}")
    for name, a, b in zip(r["stages"], r["deadline_formation_err_m"], s["deadline_formation_err_m"], strict=True):
        print(f"  {('deadline ' + name):22s}{a:>18.3f} m{b:>14.3f} m")
    print(f"  {'min separation':22s}{r['min_separation_m']:>18.2f} m{s['min_separation_m']:>14.2f} m")
    print(f"  {'saturated uav-ticks':22s}{r['saturated_uav_ticks']:>20d}{s['saturated_uav_ticks']:>16d}")
    print(f"  {'lost uavs':22s}{r['lost_uavs']!s:>20s}{s['lost_uavs']!s:>16s}")
    out = results_dir()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"real_autopilot-{res['autopilot']}-{res['mission']}-{res['start'].replace(':', '_')}.json"
    path.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
