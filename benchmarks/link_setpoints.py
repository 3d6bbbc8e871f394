"""Cost of the link layer's hot paths for a 1,000-vehicle fleet at 20 Hz (issue 4).

* ``encode+pack`` of one SET_POSITION_TARGET_LOCAL_NED: pymavlink's encoder vs the NumPy
  batch (:class:`gcs_swarm.link.AccelSetpointBatch`), per setpoint;
* ``FleetLink.send_accel_setpoints`` end to end (common->local frame, clocks, batch encode,
  one UDP datagram per vehicle to 127.0.0.1), per fleet tick and as a share of one core at 20 Hz;
* parsing telemetry (LOCAL_POSITION_NED through ``PeerCodec`` + ``VehicleSession``), per message.

Prints the figures and writes ``link_setpoints.json`` in the results directory (``benchmarks/_results.py``). Traffic goes only to
a sink socket on 127.0.0.1; the run takes a few seconds.

    .venv/bin/python benchmarks/link_setpoints.py [--vehicles 1000]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import socket
import time
from pathlib import Path

import numpy as np
from _results import results_dir

from gcs_swarm.link import FleetLink, UdpLink, VehicleSession
from gcs_swarm.link.codec import make_codec
from gcs_swarm.wire import AccelSetpointBatch, FrameEncoder, encode_accel_setpoint

ROOT = Path(__file__).resolve().parents[1]


def best_of(fn, repeat: int, number: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def bench_encode(n: int) -> dict:
    rng = np.random.default_rng(0)
    accel = rng.normal(size=(n, 3))
    tms = rng.integers(0, 2**32, n)
    seq = rng.integers(0, 256, n)
    ids = np.arange(n) % 255 + 1
    encoder = FrameEncoder(255, 190)

    def pymavlink_all() -> None:
        for i in range(n):
            encode_accel_setpoint(encoder, int(ids[i]), 1, int(tms[i]), accel[i])

    batch = AccelSetpointBatch(ids, np.ones(n, dtype=int))
    t_ref = best_of(pymavlink_all, 3, 1) / n
    t_fast = best_of(lambda: batch.encode_buffer(accel, tms, seq), 5, 10) / n
    return {"pymavlink_us_per_setpoint": t_ref * 1e6, "batch_us_per_setpoint": t_fast * 1e6,
            "speedup": t_ref / t_fast}


async def bench_send(n: int) -> dict:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    port = sink.getsockname()[1]
    links = [UdpLink("127.0.0.1", port, name=f"udp://127.0.0.1:{port}#{i}") for i in range(n)]
    fleet = FleetLink(links, expected=n, heartbeat_period_s=3600.0, timesync_period_s=3600.0)
    # vehicles as if discovered: one session per link (no simulator: only the GCS side is timed)
    async with fleet:
        for i, link in enumerate(links):
            fleet.demux.add_session(link.name, VehicleSession(sysid=i % 255 + 1, name=f"{link.name}/{i % 255 + 1}"))
        fleet._set_vehicles(list(fleet.demux.sessions))
        for v in fleet.vehicles:
            v.session.clock.add_sample(100.0, fleet.now())
        accel = np.random.default_rng(1).normal(size=(n, 3))
        ticks = 40
        t0 = time.perf_counter()
        for _ in range(ticks):
            fleet.send_accel_setpoints(accel)
            await asyncio.sleep(0)
        per_tick = (time.perf_counter() - t0) / ticks
    sink.close()
    return {"send_ms_per_tick": per_tick * 1e3, "core_share_at_20hz": per_tick * 20.0}


def bench_parse(count: int) -> dict:
    tx = make_codec(1, 1)
    frames = []
    for k in range(count):
        frames.append(tx.local_position_ned_encode(k, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(tx))
        tx.seq = (tx.seq + 1) % 256
    session = VehicleSession(sysid=1)
    t0 = time.perf_counter()
    for k, f in enumerate(frames):
        session.receive_data(f, 0.001 * k)
    per = (time.perf_counter() - t0) / count
    return {"parse_us_per_message": per * 1e6}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", type=int, default=1000)
    args = ap.parse_args(argv)
    n = args.vehicles
    enc = bench_encode(n)
    send = asyncio.run(bench_send(n))
    parse = bench_parse(20000)
    try:
        import fastcrc  # noqa: F401  (pymavlink's CRC is much faster with it)
        has_fastcrc = True
    except ImportError:
        has_fastcrc = False
    result = {"vehicles": n, **enc, **send, **parse,
              "telemetry_core_share_20hz": parse["parse_us_per_message"] * 1e-6 * n * 20,
              "pymavlink_uses_fastcrc": has_fastcrc, "python": platform.python_version()}
    print(f"encode+pack, per setpoint: pymavlink {enc['pymavlink_us_per_setpoint']:.2f} us, "
          f"batch {enc['batch_us_per_setpoint']:.2f} us ({enc['speedup']:.1f}x)")
    print(f"send_accel_setpoints, {n} vehicles over UDP: {send['send_ms_per_tick']:.2f} ms a tick "
          f"= {100 * send['core_share_at_20hz']:.1f} % of a core at 20 Hz")
    print(f"telemetry parse: {parse['parse_us_per_message']:.2f} us a LOCAL_POSITION_NED "
          f"= {100 * result['telemetry_core_share_20hz']:.1f} % of a core for {n} vehicles at 20 Hz")
    out = results_dir() / "link_setpoints.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
