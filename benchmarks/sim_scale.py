"""How many simulated vehicles one process hosts at 10 Hz telemetry and 100 Hz physics.

Starts ``vehicle-sim --count N --speedup 1`` as a subprocess for each N, asks every vehicle
(MAV_CMD_SET_MESSAGE_INTERVAL) for LOCAL_POSITION_NED, GLOBAL_POSITION_INT and ATTITUDE at
10 Hz from one client socket, counts what arrives over a window (frames are counted from their
MAVLink 2 headers, so the client stays cheap), and reads the simulator's CPU time from /proc.
A size "keeps up" when >= 97 % of the expected messages arrive and the process is below 95 %
of one core. Also times the pieces: framing (pymavlink vs the simulator's fast path) and one
vectorised physics step.

    .venv/bin/python benchmarks/sim_scale.py [--sizes 250,500,1000,1500,2000] [--window 4]

Prints a table and writes benchmarks/results/sim_scale.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from vehicle_sim import FleetState
from vehicle_sim.codec import LinkEncoder

STREAMS = (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
           mav.MAVLINK_MSG_ID_ATTITUDE)
RATE_HZ = 10.0
TICKS = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / TICKS


def _count_frames(data: bytes, counts: dict[int, int]) -> None:
    i, n = 0, len(data)
    while i + 12 <= n and data[i] == 0xFD:
        ln = data[i + 1]
        mid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        counts[mid] = counts.get(mid, 0) + 1
        i += ln + 12 + (13 if data[i + 2] & 1 else 0)


def run_size(n: int, window_s: float, warmup_s: float) -> dict:
    bin_ = os.path.join(os.path.dirname(sys.executable), "vehicle-sim")
    proc = subprocess.Popen([bin_, "--count", str(n), "--base-port", "0", "--speedup", "1",
                             "--physics-rate", "100", "--status-interval", "1", "--seed", "1",
                             "--ekf-delay", "0", "--boot-time", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = json.loads(proc.stdout.readline())
        eps = ready["endpoints"]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.05)
        gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        for e in eps:
            for mid in STREAMS:
                msg = gcs.command_long_encode(e["sysid"], 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                              mid, 1e6 / RATE_HZ, 0, 0, 0, 0, 0)
                sock.sendto(msg.pack(gcs), (e["host"], e["port"]))
                gcs.seq = (gcs.seq + 1) % 256
        counts: dict[int, int] = {}
        t_end_warm = time.monotonic() + warmup_s
        while time.monotonic() < t_end_warm:
            with contextlib.suppress(TimeoutError):
                sock.recv(65535)
        cpu0, t0 = _cpu_s(proc.pid), time.monotonic()
        dgrams = 0
        while time.monotonic() - t0 < window_s:
            try:
                data = sock.recv(65535)
            except TimeoutError:
                continue
            dgrams += 1
            _count_frames(data, counts)
        wall = time.monotonic() - t0
        cpu = _cpu_s(proc.pid) - cpu0
        sock.close()
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    behind = 0.0
    for line in err.splitlines():
        if "behind=" in line:
            behind = float(line.rsplit("behind=", 1)[1].rstrip("s"))
    got = sum(counts.get(m, 0) for m in STREAMS) / wall
    expected = n * len(STREAMS) * RATE_HZ
    cpu_frac = cpu / wall
    return {
        "vehicles": n,
        "telemetry_msgs_per_s": round(got),
        "expected_msgs_per_s": round(expected),
        "delivered_fraction": round(got / expected, 4),
        "datagrams_per_s": round(dgrams / wall),
        "cpu_fraction_of_one_core": round(cpu_frac, 3),
        "cpu_us_per_vehicle_per_s": round(cpu_frac / n * 1e6, 1),
        "behind_s_total": behind,
        "keeps_up": bool(got / expected >= 0.97 and cpu_frac < 0.95),
    }


def micro() -> dict:
    vals = (123456, -353632610, 1491652300, 584123, 10500, -12, 0, 35, 27000)
    enc = LinkEncoder(1, 1)
    ref = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    k = 20000
    t = time.perf_counter()
    for _ in range(k):
        ref.global_position_int_encode(*vals).pack(ref)
    t_py = (time.perf_counter() - t) / k
    t = time.perf_counter()
    for _ in range(k):
        enc.pack(mav.MAVLink_global_position_int_message, vals)
    t_fast = (time.perf_counter() - t) / k
    st = FleetState(np.tile([[-35.36, 149.16, 584.0]], (1000, 1)))
    st.armed[:] = True
    t = time.perf_counter()
    for _ in range(200):
        st.step(0.01)
    t_step = (time.perf_counter() - t) / 200
    t = time.perf_counter()
    for k2 in range(50):
        st.snapshot(float(k2))
    t_snap = (time.perf_counter() - t) / 50
    return {"pymavlink_encode_pack_us": round(t_py * 1e6, 2), "fast_pack_us": round(t_fast * 1e6, 2),
            "physics_step_1000_vehicles_us": round(t_step * 1e6, 1),
            "telemetry_snapshot_1000_vehicles_us": round(t_snap * 1e6, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="250,500,1000,1500,2000")
    ap.add_argument("--window", type=float, default=4.0, help="measuring window [s]")
    ap.add_argument("--warmup", type=float, default=2.0, help="warm-up after the requests [s]")
    a = ap.parse_args()
    m = micro()
    print(f"framing: pymavlink {m['pymavlink_encode_pack_us']:.2f} us/msg, fast path "
          f"{m['fast_pack_us']:.2f} us/msg; physics step (1000 veh) "
          f"{m['physics_step_1000_vehicles_us']:.0f} us; telemetry snapshot (1000 veh) "
          f"{m['telemetry_snapshot_1000_vehicles_us']:.0f} us")
    rows = []
    print(f"{'vehicles':>8} {'msgs/s':>8} {'expected':>8} {'deliv':>6} {'cpu':>6} {'us/veh/s':>9} keeps_up")
    for n in (int(s) for s in a.sizes.split(",")):
        r = run_size(n, a.window, a.warmup)
        rows.append(r)
        print(f"{r['vehicles']:>8} {r['telemetry_msgs_per_s']:>8} {r['expected_msgs_per_s']:>8} "
              f"{r['delivered_fraction']:>6.3f} {r['cpu_fraction_of_one_core']:>6.2f} "
              f"{r['cpu_us_per_vehicle_per_s']:>9} {r['keeps_up']}", flush=True)
    ok = [r["vehicles"] for r in rows if r["keeps_up"]]
    out = {"telemetry_rate_hz": RATE_HZ, "streams": ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE"],
           "physics_rate_hz": 100.0, "speedup": 1.0, "micro": m, "sizes": rows,
           "max_vehicles_keeping_up": max(ok) if ok else 0, "cpu_count": os.cpu_count()}
    path = Path(__file__).parent / "results" / "sim_scale.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"max vehicles keeping up: {out['max_vehicles_keeping_up']}; wrote {path}")


if __name__ == "__main__":
    main()
