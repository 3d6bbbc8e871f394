"""The ground station's link layer flying a big simulated fleet, as a separate process (issue 4).

Starts ``vehicle-sim --count N --speedup 1 --base-port 0`` (a subprocess: its CPU is not ours),
then, in this process, ``FleetLink`` over one UDP endpoint per vehicle: discover N vehicles,
request LOCAL_POSITION_NED + GLOBAL_POSITION_INT at ``--rate`` Hz, wait for every origin and
position, then send acceleration setpoints to the whole fleet at 20 Hz (zero acceleration: the
vehicles are disarmed on the ground) while reading ``fleet.state()`` each tick. Reports the
time to discover and to be ready, the telemetry age, and this process's CPU share in the
steady window. Traffic stays on 127.0.0.1; the run takes ~20 s. Writes
``link_fleet.json`` in the results directory (``benchmarks/_results.py``).

    .venv/bin/python benchmarks/link_fleet.py [--vehicles 1000] [--rate 10] [--window 8]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _results import results_dir

from gcs_swarm.link import FleetLink

ROOT = Path(__file__).resolve().parents[1]


async def run(n: int, rate_hz: float, window_s: float) -> dict:
    sim = subprocess.Popen([str(Path(sys.executable).parent / "vehicle-sim"), "--count", str(n),
                            "--base-port", "0", "--ekf-delay", "2", "--seed", "1"],
                           stdout=subprocess.PIPE, text=True)
    try:
        assert sim.stdout is not None
        ready = json.loads(sim.stdout.readline())
        eps = [f"udp://{e['host']}:{e['port']}" for e in ready["endpoints"]]
        t0 = time.monotonic()
        async with FleetLink.connect(eps, expected=n) as fleet:
            await fleet.discover(timeout_s=60, settle_s=0.5)
            t_disc = time.monotonic() - t0
            await fleet.request_telemetry(rate_hz=rate_hz)
            await fleet.wait_ready(timeout_s=60)
            t_ready = time.monotonic() - t0
            zero = np.zeros((n, 3))
            ages = []
            cpu0, wall0 = time.process_time(), time.monotonic()
            ticks = 0
            while time.monotonic() - wall0 < window_s:
                fleet.send_accel_setpoints(zero)
                st = fleet.state()
                ages.append(np.nanmax(st.age_s))
                ticks += 1
                await asyncio.sleep(max(0.0, wall0 + ticks * 0.05 - time.monotonic()))
            cpu = (time.process_time() - cpu0) / (time.monotonic() - wall0)
            stats = [c.stats for c in fleet.demux.codecs().values()]
            msgs = sum(s.messages for s in stats)
            lost = sum(s.lost for s in stats)
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=30)
    return {"vehicles": n, "telemetry_hz": rate_hz, "discover_s": t_disc, "ready_s": t_ready,
            "gcs_core_share": cpu, "setpoint_ticks_per_s": ticks / window_s,
            "max_age_s_p50": float(np.median(ages)), "max_age_s_max": float(np.max(ages)),
            "messages": msgs, "lost_by_seq": lost, "loss_ratio": lost / max(1, msgs + lost),
            "load_avg": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--window", type=float, default=8.0)
    args = ap.parse_args(argv)
    r = asyncio.run(run(args.vehicles, args.rate, args.window))
    print(f"{r['vehicles']} vehicles: discovered in {r['discover_s']:.1f} s, ready in {r['ready_s']:.1f} s; "
          f"GCS {100 * r['gcs_core_share']:.0f} % of a core at {r['telemetry_hz']:g} Hz telemetry + 20 Hz setpoints "
          f"({r['setpoint_ticks_per_s']:.1f} ticks/s); worst telemetry age median {r['max_age_s_p50']:.3f} s, "
          f"max {r['max_age_s_max']:.3f} s; loss {100 * r['loss_ratio']:.2f} % (load {r['load_avg']:.1f})")
    out = results_dir() / "link_fleet.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=2) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
