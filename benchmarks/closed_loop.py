"""The whole live loop over loopback UDP: ground station in this process, `vehicle-sim` in another.

For each configuration a `vehicle-sim` child process (real time, speed-up 1) is spawned at the
mission's launch grid and the ground station (:class:`gcs_swarm.live.MissionRunner`) flies a
short synthetic mission at the control rate. Measured over the mission phase only:

* achieved setpoint rate per vehicle [Hz, vehicle time] (min and median over vehicles);
* telemetry-to-setpoint latency: per vehicle and tick, from the arrival of the LOCAL_POSITION_NED
  the tick used to the moment its setpoint left (p50, p99) -- bounded below by the telemetry
  interval's phase, since telemetry and ticks are not aligned;
* tick time: from the fleet snapshot to the last setpoint sent (p50, p99);
* ground-station CPU: this process's CPU time / wall time (the simulator's CPU is not counted).

Goal: 1,000 UAVs at 20 Hz sustained on one core with p99 latency under 10 ms.

    .venv/bin/python benchmarks/closed_loop.py            # 43 @ 50 Hz and 1000 @ 20 Hz
    .venv/bin/python benchmarks/closed_loop.py --only 43  # one configuration

Prints the figures and writes ``benchmarks/results/closed_loop.json``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs_swarm.live import FlyOptions, MissionRunner, SimProcess, launch_homes, write_homes_file
from gcs_swarm.mission import build_mission

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {43: (6, 6, 50.0), 1000: (37, 26, 20.0)}


def mission(groups: int, followers: int, rate_hz: float, seconds: float):
    return build_mission({
        "name": f"bench_{groups}x{followers}", "altitude_m": 20, "duration_s": max(seconds, 300.0),
        "fleet": {"groups": groups, "followers_per_group": followers, "spacing_m": 8, "safety_radius_m": 2,
                  "limits": {"max_accel_mps2": 4, "max_speed_mps": 15}},
        "route": {"speed_mps": 3},
        "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": max(seconds, 300.0)}],
        "control": {"rate_hz": rate_hz},
    }, path=f"<bench {groups}x{followers}>")


async def run_one(n: int, seconds: float) -> dict:
    g, f, rate = CONFIGS[n]
    m = mission(g, f, rate, seconds)
    mark: dict[str, float] = {}

    def on_tick(r: MissionRunner) -> None:
        if r.phase == "mission" and "cpu0" not in mark:
            mark.update(cpu0=time.process_time(), wall0=time.perf_counter(), ticks0=r.stats.ticks,
                        lat0=len(r.stats.rx_to_send_ms), fleet0=r.stats.fleet_s)
            mark["sp0"] = r.stats.setpoints.copy()  # type: ignore[assignment]
        elif r.phase == "mission" and "stopped" not in mark:
            mark.update(cpu1=time.process_time(), wall1=time.perf_counter(), ticks1=r.stats.ticks,
                        fleet1=r.stats.fleet_s)
            if mark["fleet1"] - mark["fleet0"] >= seconds:
                mark["stopped"] = 1.0
                r.abort("hold")

    with tempfile.TemporaryDirectory() as d:
        homes = write_homes_file(Path(d) / "homes.json", launch_homes(m))
        t0 = time.perf_counter()
        async with SimProcess(n, homes, speedup=1.0, seed=1, ready_timeout_s=120) as sim:
            opts = FlyOptions(rate_hz=rate, log_dir=Path(d) / "log", on_exit="hold", plots=False,
                              status=False, stale_s=1.0, discover_timeout_s=60, ready_timeout_s=120,
                              formup_timeout_s=180)
            runner = MissionRunner(m, sim.endpoints, opts, on_tick=on_tick)
            await runner.run()
            sim_stats = ""
        sim_stats = sim.last_stats
        total_wall = time.perf_counter() - t0
    s = runner.stats
    fleet_s = mark["fleet1"] - mark["fleet0"]
    sp = (s.setpoints - mark["sp0"]) / fleet_s  # type: ignore[operator]
    lat = np.concatenate(s.rx_to_send_ms[int(mark["lat0"]):int(mark["ticks1"])])
    lat = lat[np.isfinite(lat)]
    tick = np.asarray(s.tick_ms[int(mark["ticks0"]):int(mark["ticks1"])])
    cpu = (mark["cpu1"] - mark["cpu0"]) / (mark["wall1"] - mark["wall0"])
    summ = runner.summary or {}
    return {
        "uavs": n, "rate_hz": rate, "mission_s": fleet_s,
        "setpoint_rate_hz": {"min": float(sp.min()), "median": float(np.median(sp))},
        "rx_to_send_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))},
        "tick_ms": {"p50": float(np.percentile(tick, 50)), "p99": float(np.percentile(tick, 99))},
        "skipped_ticks": s.skipped_ticks, "gcs_cpu_share": cpu,
        "min_separation_m": summ.get("min_pairwise_distance", {}).get("distance_m"),
        "simulator": sim_stats, "total_wall_s": total_wall,
        "goal": "1000 UAVs at 20 Hz on one core (cpu share < 1), p99 latency < 10 ms" if n == 1000 else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", type=int, choices=sorted(CONFIGS), default=None)
    ap.add_argument("--seconds", type=float, default=20.0, help="mission length [s] (real time)")
    a = ap.parse_args()
    results = []
    for n in [a.only] if a.only else sorted(CONFIGS):
        r = asyncio.run(run_one(n, a.seconds))
        results.append(r)
        print(f"{n:5d} UAVs @ {r['rate_hz']:g} Hz: setpoints {r['setpoint_rate_hz']['median']:.1f} Hz/vehicle "
              f"(min {r['setpoint_rate_hz']['min']:.1f}), telemetry->setpoint p50 "
              f"{r['rx_to_send_ms']['p50']:.1f} ms p99 {r['rx_to_send_ms']['p99']:.1f} ms, tick p50 "
              f"{r['tick_ms']['p50']:.2f} ms p99 {r['tick_ms']['p99']:.2f} ms, GCS CPU "
              f"{100 * r['gcs_cpu_share']:.0f} % of a core, skipped ticks {r['skipped_ticks']}", flush=True)
        print(f"      {r['simulator']}", flush=True)
    out = ROOT / "benchmarks" / "results" / "closed_loop.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "closed_loop", "python": platform.python_version(),
                               "machine": platform.machine(), "results": results}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    sys.exit(main())
