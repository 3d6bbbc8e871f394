"""Speed of the offline closed-loop flight (``gcs-swarm simulate``) on the paper's missions.

Goal (issue 3, raised by issue 20): the 430 s, 43-uav paper obstacle mission at 20 Hz >= 100x
faster than real time (< 4.3 s of wall time), the flight kernel, the plant, flight.csv and
summary.json included, and in the first run the compiled loops' first call in the process
(numba loading them from its cache, ~0.5 s) too. Prints the figures per mission and writes ``offline_simulate.json`` in the
results directory (``benchmarks/_results.py``). Each mission is flown once (the machine is
shared); pass ``--repeat N`` for the best of N.

    .venv/bin/python benchmarks/offline_simulate.py [--repeat N] [MISSION.yaml ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

from _results import results_dir

from gcs_swarm.offline import simulate

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = [ROOT / "missions" / "paper_obstacle.yaml", ROOT / "missions" / "paper_turn.yaml"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("missions", nargs="*", type=Path)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)
    missions = args.missions or [p for p in DEFAULT if p.exists()]
    results = []
    for path in missions:
        best: dict | None = None
        for _ in range(max(1, args.repeat)):
            with tempfile.TemporaryDirectory() as log:
                stats: dict = {}
                simulate(path, log, stats=stats)
                stats["flight_csv_mb"] = os.path.getsize(Path(log) / "flight.csv") / 1e6
            if best is None or stats["wall_s"] < best["wall_s"]:
                best = stats
        assert best is not None
        best.pop("log_dir", None)
        best["mission_file"] = str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)
        per_tick = 1e6 / best["ticks"]
        print(f"{best['mission']}: {best['uavs']} uavs, {best['ticks']} ticks at {best['rate_hz']:g} Hz, "
              f"{best['mission_s']:.0f} s of mission in {best['wall_s']:.2f} s = {best['speedup']:.0f}x real time")
        print(f"  per tick: controller {best['controller_s'] * per_tick:.0f} us, dynamics "
              f"{best['dynamics_s'] * per_tick:.0f} us, recorder {best['record_s'] * per_tick:.0f} us; "
              f"summary {best['summary_s']:.2f} s; flight.csv {best['flight_csv_mb']:.1f} MB")
        results.append(best)
    out = results_dir() / "offline_simulate.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "benchmark": "offline_simulate",
        "goal": "paper missions at 20 Hz >= 100x real time (430 s obstacle mission < 4.3 s)",
        "python": sys.version.split()[0], "machine": platform.machine(), "cpus": os.cpu_count(),
        "repeat": args.repeat, "results": results,
    }, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
