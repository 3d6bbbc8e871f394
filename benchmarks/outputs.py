"""Cost of the MAVLink outputs (``--out``) on the ground station's receive path, per datagram.

Every datagram the fleet sends is cut into frames, remembered and handed to each output
(:meth:`gcs_swarm.link.outputs.MavlinkOutputs.vehicle_data`), inside the link's receive
callback: its cost is added to every datagram's. Measured here on one LOCAL_POSITION_NED +
GLOBAL_POSITION_INT datagram (what a vehicle sends when both are due) of ``--vehicles``
vehicles, for one output that takes everything (``--forward``'s case), one with a sysid filter
and a rate limit (``udp:...,sysids=1-500,rate=4``) and three outputs; the sends go to a
loopback port nobody reads (the kernel's cost of ``sendto`` included).

Best of several repeats (the machine is shared). Prints the figures and writes
``outputs.json`` (:mod:`benchmarks._results`).

    .venv/bin/python benchmarks/outputs.py [--vehicles 1000] [--rounds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import time

from _results import write_results
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link import MavlinkOutputs


def _datagrams(n: int) -> list[bytes]:
    out = []
    for i in range(n):
        m = mav.MAVLink(None, srcSystem=i % 255 + 1, srcComponent=1)
        out.append(m.local_position_ned_encode(1000, 1.0, 2.0, -10.0, 0.1, 0.2, 0.0).pack(m)
                   + m.global_position_int_encode(1000, -353632610, 1491652300, 594000, 10000, 10, 20, 0, 0).pack(m))
    return out


async def _measure(specs: list[str], datagrams: list[bytes], rounds: int, repeats: int) -> float:
    """Best CPU time per datagram [us] of ``vehicle_data`` over ``rounds`` rounds of the fleet."""
    clock = [0.0]
    outputs = MavlinkOutputs(specs, clock=lambda: clock[0], vehicles=list, route=lambda s, f: 0)
    await outputs.open()
    best = float("inf")
    try:
        for _ in range(repeats):
            t0 = time.process_time()
            for _ in range(rounds):
                clock[0] += 0.05  # 20 Hz
                for d in datagrams:
                    outputs.vehicle_data(d)
            best = min(best, (time.process_time() - t0) / (rounds * len(datagrams)) * 1e6)
    finally:
        await outputs.close()
    return best


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a port that exists, never read
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    datagrams = _datagrams(args.vehicles)
    cases = {"one output, everything": [f"udp:127.0.0.1:{port}"],
             "one output, sysids=1-100 rate=4": [f"udp:127.0.0.1:{port},sysids=1-100,rate=4"],
             "three outputs, everything": [f"udp:127.0.0.1:{port}"] * 3}
    figures = {}
    for name, specs in cases.items():
        us = await _measure(specs, datagrams, args.rounds, args.repeats)
        figures[name] = round(us, 2)
        print(f"{name:36s} {us:7.2f} us CPU per datagram "
              f"({us * args.vehicles * 20 / 1e4:.1f} % of a core at {args.vehicles} vehicles x 20 Hz)")
    sink.close()
    print("wrote", write_results("outputs", {"vehicles": args.vehicles, "us_per_datagram": figures}))


if __name__ == "__main__":
    asyncio.run(main())
