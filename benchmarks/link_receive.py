"""Cost of receiving telemetry on the ground station, per datagram (issue 4's hot path).

* ``FleetPump._on_data`` (a link's receive callback; no event loop: each datagram taken at once) of one LOCAL_POSITION_NED
  datagram from a fleet vehicle's known peer:
  the fast path (:meth:`gcs_swarm.link.codec.PeerCodec.frames`, the frames decoded by their
  layouts, its position queued for the batch) vs the
  general path (PeerCodec + Demux + VehicleSession), and a LOCAL_POSITION_NED +
  GLOBAL_POSITION_INT datagram (what a vehicle sends when both are due);
* real UDP: ``--vehicles`` UdpLinks on 127.0.0.1 in one event loop, a sender socket pushing one
  LOCAL_POSITION_NED to each of them per round; CPU and wall time per datagram received
  through the event loop (selector, recvfrom, receiver callback), the fleet's parsing not
  included.

Best of several repeats (the machine is shared). Prints the figures and writes
``link_receive.json`` in the results directory (``benchmarks/_results.py``).

    .venv/bin/python benchmarks/link_receive.py [--vehicles 1000] [--rounds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import socket
import time
from pathlib import Path

from _results import results_dir
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link import FleetLink, UdpLink

ROOT = Path(__file__).resolve().parents[1]


def _pack(m: mav.MAVLink, msg: mav.MAVLink_message) -> bytes:
    data = msg.pack(m)
    m.seq = (m.seq + 1) % 256
    return data


def _fleet(link: UdpLink, m: mav.MAVLink, peer: tuple[str, int], *, hot_path: bool) -> FleetLink:
    fleet = FleetLink([link])
    fleet.protocol.set_hot_path(hot_path)  # before any byte: nothing to carry over
    fleet.pump._on_data(link, _pack(m, m.heartbeat_encode(2, 3, 0, 0, 4)), peer)
    fleet._set_vehicles(list(fleet.demux.sessions))
    fleet.pump._on_data(link, _pack(m, m.gps_global_origin_encode(-353632610, 1491652300, 584000, 0)), peer)
    return fleet


def bench_on_data(number: int = 20000, repeat: int = 5) -> dict:
    link = UdpLink("127.0.0.1", 9)  # never opened: what the fleet would send is counted as dropped
    m = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    peer = ("127.0.0.1", 14555)
    fleet = _fleet(link, m, peer, hot_path=True)
    frames = [_pack(m, m.local_position_ned_encode(1000 + 50 * k, 1.0 + k, 2.0, -3.0, 0.1, 0.2, 0.3))
              for k in range(256)]
    gpi = _pack(m, m.global_position_int_encode(1000, 1, 2, 3, 4, 5, 6, 7, 8))

    def run(datagrams: list[bytes]) -> float:
        on_data = fleet.pump._on_data  # what each link's receive callback runs
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            for k in range(number):
                on_data(link, datagrams[k & 255], peer)
            best = min(best, time.perf_counter() - t0)
        return best / number * 1e6

    out = {"fast_us": run(frames), "fast_with_global_us": run([f + gpi for f in frames])}
    fleet = _fleet(link, m, peer, hot_path=False)  # the general path only
    out["general_us"] = run(frames)
    out["general_with_global_us"] = run([f + gpi for f in frames])
    return out


async def bench_udp(n: int, rounds: int) -> dict:
    links = [UdpLink("127.0.0.1", 9, name=f"udp://sink/{i}") for i in range(n)]
    got = [0]

    def receiver(data: bytes, peer: object) -> None:
        got[0] += 1

    for ln in links:
        await ln.open()
        ln.set_receiver(receiver)
    ports = [ln.local_address for ln in links]
    m = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    frame = _pack(m, m.local_position_ned_encode(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
    best_cpu = best_wall = float("inf")
    lost = 0
    try:
        for _ in range(rounds):
            got[0] = 0
            for p in ports:  # like a fleet's physics step: every vehicle's datagram at once
                tx.sendto(frame, p)
            c0, w0 = time.process_time(), time.perf_counter()
            deadline = w0 + 2.0
            while got[0] < n and time.perf_counter() < deadline:
                await asyncio.sleep(0)
            c1, w1 = time.process_time(), time.perf_counter()
            lost += n - got[0]
            best_cpu = min(best_cpu, (c1 - c0) / n * 1e6)
            best_wall = min(best_wall, (w1 - w0) / n * 1e6)
    finally:
        tx.close()
        for ln in links:
            await ln.close()
    return {"vehicles": n, "rounds": rounds, "cpu_us_per_datagram": best_cpu,
            "wall_us_per_datagram": best_wall, "lost": lost}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=20)
    a = ap.parse_args(argv)
    parse = bench_on_data()
    udp = asyncio.run(bench_udp(a.vehicles, a.rounds))
    print(f"FleetPump._on_data per LOCAL_POSITION_NED datagram: fast path {parse['fast_us']:.2f} us, "
          f"general path {parse['general_us']:.2f} us; with GLOBAL_POSITION_INT behind it: "
          f"{parse['fast_with_global_us']:.2f} / {parse['general_with_global_us']:.2f} us")
    print(f"UDP receive, {udp['vehicles']} sockets in one loop: {udp['cpu_us_per_datagram']:.2f} us CPU "
          f"({udp['wall_us_per_datagram']:.2f} us wall) per datagram, lost {udp['lost']}")
    out = results_dir() / "link_receive.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "link_receive", "python": platform.python_version(),
                               "machine": platform.machine(), "on_data": parse, "udp": udp}, indent=2) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
