"""Link shards (issue 24): what a shard costs per vehicle, what the controller pays at 10,000.

Two measurements.

**Live, over real Zenoh and UDP on loopback** (``--shards 1,2,4 --vehicles 250``): K shard
processes (``gcs-swarm shard``, each one shared ``udpin`` port), a telemetry generator process
(one socket per shard; M datagrams of a LOCAL_POSITION_NED's size per shard every 50 ms: far
cheaper than the shard it feeds, it parses nothing) and, in this process, the controller's
:class:`~gcs_swarm.shard.ShardHub` over them. The controller answers every datagram with a
setpoint-sized datagram to the same vehicle the moment its batch is dispatched, so the
generator measures what a vehicle sees: **telemetry out -> setpoint back** [ms], p50 / p99,
through shard, Zenoh, controller, Zenoh, shard (the controller's own step not included: it is
the second measurement). CPU of every shard process per vehicle [% of a core per vehicle at
20 Hz, and us per datagram both ways] and of the controller's receive + merge + send.

**The controller at 10,000 vehicles, on synthetic batches** (``--controller 10000``): 40
shards' batches of 250 vehicles each (LOCAL_POSITION_NED datagrams, as a shard sends them),
through the controller as it flies: the hub's decode + merge, the fleet's parse into the
telemetry table (:class:`~gcs_swarm.link.FleetLink` on 40 :class:`RemoteLink` s, the real
sessions), the snapshot, the swarm controller's step on the 10,000-uav formation, the setpoints
encoded and one setpoint batch per shard; per tick, p50 / p99 [ms]. No sockets: the transport
is an in-memory one (the figures are the controller's CPU, which the live run shows is what
the controller side costs).

    .venv/bin/python benchmarks/sharded_loop.py                       # both, default sizes
    .venv/bin/python benchmarks/sharded_loop.py --shards 1,2 --vehicles 250 --seconds 10
    .venv/bin/python benchmarks/sharded_loop.py --controller 10000 --only controller

Prints the figures and writes ``sharded_loop.json`` (:mod:`_results`).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from _results import write_results

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from gcs_swarm.shard import LocalShards, RemotePeer, ShardHub  # noqa: E402
from gcs_swarm.shard.batch import TELEMETRY, encode_batch  # noqa: E402

RATE_HZ = 20.0
_WARM = 15  # ticks before the controller measurement counts
_TICKS = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """CPU time [s] of process ``pid`` so far (user + system)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICKS


# ----------------------------------------------------------------------------- the generator
_GEN = r'''
import selectors, socket, struct, sys, time
ports = [int(p) for p in sys.argv[1].split(",")]
m, seconds, rate = int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
socks = []
sel = selectors.DefaultSelector()
for k, port in enumerate(ports):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind(("127.0.0.1", 0)); s.connect(("127.0.0.1", port)); s.setblocking(False)
    socks.append(s); sel.register(s, selectors.EVENT_READ)
pad = bytes(52 - 16)
rtts = []
sent = 0
t0 = time.perf_counter(); nxt = t0; end = t0 + seconds
while True:
    now = time.perf_counter()
    if now >= nxt:
        if now >= end:
            break
        for k, s in enumerate(socks):
            for i in range(m):
                s.send(struct.pack("<Id", k * m + i, time.perf_counter()) + pad[4:] + b"\0\0\0\0")
                sent += 1
        nxt += 1.0 / rate
    for key, _ in sel.select(max(0.0, nxt - time.perf_counter())):
        s = key.fileobj
        while True:
            try:
                d = s.recv(256)
            except BlockingIOError:
                break
            rtts.append(time.perf_counter() - struct.unpack_from("<d", d, 4)[0])
time.sleep(0.3)
for s in socks:
    while True:
        try:
            d = s.recv(256)
        except BlockingIOError:
            break
        rtts.append(time.perf_counter() - struct.unpack_from("<d", d, 4)[0])
import json
print(json.dumps({"sent": sent, "rtt_ms": [round(x * 1e3, 4) for x in rtts]}))
'''


async def live(k: int, m: int, seconds: float) -> dict[str, Any]:
    """K shards x M vehicles over Zenoh and UDP (see the module); the figures."""
    ports = []
    for _ in range(k):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    async with LocalShards([f"udpin://127.0.0.1:{p}" for p in ports], shards=k) as local:
        hub = local.hub
        assert hub is not None
        answered = [0]
        for link in local.links:
            def echo(data: bytes, peer: object, link: Any = link) -> None:
                link.send(data[:12] + bytes(39), peer)  # a setpoint's size, back to its vehicle
                answered[0] += 1
            link.set_receiver(echo)
        pids = [p.pid for p in local.procs]
        cpu0 = [_cpu_s(p) for p in pids]
        me0 = time.process_time()
        w0 = time.perf_counter()
        gen = await asyncio.create_subprocess_exec(
            sys.executable, "-c", _GEN, ",".join(map(str, ports)), str(m), str(seconds), str(RATE_HZ),
            stdout=asyncio.subprocess.PIPE)
        gen_cpu: list[float] = []

        async def watch_gen() -> None:
            while gen.returncode is None:
                try:
                    gen_cpu.append(_cpu_s(gen.pid))
                except OSError:
                    return
                await asyncio.sleep(0.2)
        watcher = asyncio.create_task(watch_gen())
        out, _ = await gen.communicate()
        await watcher
        wall = time.perf_counter() - w0
        cpu = [_cpu_s(p) - c for p, c in zip(pids, cpu0, strict=True)]
        me = time.process_time() - me0
    import json
    res = json.loads(out)
    rtt = np.array(res["rtt_ms"])
    n = k * m
    per_shard = np.array(cpu) / wall  # cores
    return {
        "shards": k, "vehicles_per_shard": m, "vehicles": n, "rate_hz": RATE_HZ, "seconds": round(wall, 2),
        "sent": res["sent"], "answered": len(rtt), "lost_fraction": round(1 - len(rtt) / max(1, res["sent"]), 4),
        "rtt_ms": {"p50": round(float(np.percentile(rtt, 50)), 3), "p99": round(float(np.percentile(rtt, 99)), 3)}
        if rtt.size else None,
        "shard_cpu_core": [round(float(c), 4) for c in per_shard],
        "shard_cpu_pct_per_vehicle": round(float(per_shard.mean()) * 100 / m, 5),
        "shard_us_per_datagram_both_ways": round(float(per_shard.mean()) * 1e6 / (m * RATE_HZ * 2), 2),
        "controller_cpu_core": round(me / wall, 4),
        "controller_us_per_datagram_both_ways": round(me / wall * 1e6 / (n * RATE_HZ * 2), 2),
        "controller_merge_ms_p99": round(float(np.percentile(hub.merge_s, 99)) * 1e3, 3) if hub.merge_s else None,
        "generator_cpu_core": round(gen_cpu[-1] / wall, 4) if gen_cpu else None,
    }


# ----------------------------------------------------------------------------- the controller at N
class _MemoryTransport:
    """An in-memory :class:`~gcs_swarm.shard.ShardTransport` (the controller's CPU only)."""

    def __init__(self) -> None:
        self.published: list[tuple[str, bytes]] = []

    def publish(self, key: str, payload: bytes) -> None:
        self.published.append((key, payload))

    def subscribe(self, key: str, callback: Callable[[str, bytes], object]) -> None:
        pass

    def declare_alive(self, key: str) -> None:
        pass

    def watch_alive(self, pattern: str, callback: Callable[[str, bool], object]) -> None:
        pass

    def close(self) -> None:
        pass


class _Later:
    """An event loop's ``call_soon`` run by hand: one pass is :meth:`run`."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, tuple[Any, ...]]] = []

    def call_soon(self, f: Any, *args: Any) -> None:
        self.calls.append((f, args))

    def run(self) -> None:
        while self.calls:
            calls, self.calls = self.calls, []
            for f, args in calls:
                f(*args)


def controller(n: int, per_shard: int = 250, ticks: int = 60) -> dict[str, Any]:
    """The controller's tick at ``n`` vehicles on synthetic batches (see the module)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from gcs_swarm.control import SwarmController
    from gcs_swarm.link import FleetLink

    k = -(-n // per_shard)
    transport = _MemoryTransport()
    hub = ShardHub(transport, fleet="bench", shards=k)
    later = _Later()
    hub._loop = later  # type: ignore[assignment]
    for sid in range(k):
        count = min(per_shard, n - sid * per_shard)
        hub._hello("", (b'{"shard": %d, "links": [{"name": "udpin://10.0.%d.1:14550", "datagrams": true}]}'
                        % (sid, sid)))
    links = [hub.links[s][0] for s in range(k)]
    fleet = FleetLink(links)
    fleet.pump._loop = later  # type: ignore[assignment]
    for link in links:
        link.set_receiver(fleet.pump._receiver(link))
    mavs: list[list[Any]] = []
    for sid, link in enumerate(links):
        count = min(per_shard, n - sid * per_shard)
        row = []
        for i in range(count):
            m = mav.MAVLink(None, srcSystem=i + 1, srcComponent=1)
            peer = RemotePeer(f"10.0.{sid}.{i}:14555", i)
            link._peers[i] = peer
            fleet.pump._on_data(link, m.heartbeat_encode(2, 3, 0, 0, 4).pack(m), peer)
            fleet.pump._on_data(link, m.gps_global_origin_encode(-353632610, 1491652300, 584000, 0).pack(m), peer)
            row.append(m)
        mavs.append(row)
    later.run()
    fleet._set_vehicles(list(fleet.demux.sessions))
    assert len(fleet.vehicles) == n, len(fleet.vehicles)
    from controller_step import LAYOUTS, synthetic_mission

    mission = synthetic_mission(*LAYOUTS[n])
    ctrl = SwarmController(mission)
    pos0, vel0 = ctrl.initial_state()
    ctrl.step(0.0, pos0, vel0)  # enter the first stage
    t_mid = 0.5 * mission.stages[0].duration_s
    lead = np.array(mission.route.state(t_mid)[0])
    rng = np.random.default_rng(0)
    where = lead + mission.stage_slots_ned_m(0) + rng.normal(0, 0.3, (n, 3))
    # the batches of every tick, made before the clock runs (what the shards would send)
    payloads: list[list[bytes]] = []
    for t in range(ticks + _WARM):
        tick = []
        for sid in range(k):
            rows = []
            for i, m in enumerate(mavs[sid]):
                x, y, z = where[sid * per_shard + i]
                d = m.local_position_ned_encode(1000 + 50 * t, x, y, z, 0.0, 0.0, 0.0).pack(m)
                rows.append((0, i, d, 0.0))
            tick.append(encode_batch(TELEMETRY, shard=sid, seq=t, sent_s=0.0, rows=rows))
        payloads.append(tick)
    times: dict[str, list[float]] = {"merge_parse": [], "controller": [], "setpoints": [], "tick": []}
    for t, tick in enumerate(payloads):
        c0 = time.perf_counter()
        for p in tick:
            hub._rx_in(p)
        later.run()  # the hub's dispatch, then the fleet's end of pass (the batch decode)
        c1 = time.perf_counter()
        st = fleet.state()
        out = ctrl.step(t_mid, st.pos_ned_m, st.vel_ned_mps)
        c2 = time.perf_counter()
        fleet.send_accel_setpoints(out.accel_ned_mps2)
        later.run()  # one setpoint batch per shard
        c3 = time.perf_counter()
        transport.published.clear()
        if t >= _WARM:  # the clock fits settle first (a sample refits a young fit)
            times["merge_parse"].append(c1 - c0)
            times["controller"].append(c2 - c1)
            times["setpoints"].append(c3 - c2)
            times["tick"].append(c3 - c0)
    times["predecoded_merge"] = predecoded_merge(fleet.protocol.table, n, per_shard, ticks)
    return {"vehicles": n, "shards": k, "ticks": ticks,
            **{name: {"p50_ms": round(float(np.percentile(v, 50)) * 1e3, 2),
                      "p99_ms": round(float(np.percentile(v, 99)) * 1e3, 2)} for name, v in times.items()}}


#: A position a shard would have decoded (not built: the projection of ``predecoded_merge``).
POSITION = np.dtype([("vehicle", "<u4"), ("time_boot_ms", "<i8"), ("pos", "<f8", (3,)), ("vel", "<f8", (3,)),
                     ("rx_s", "<f8")])


def predecoded_merge(table: Any, n: int, per_shard: int, ticks: int) -> list[float]:
    """What the controller's receive would cost if the shards sent decoded positions
    (:data:`POSITION` rows) instead of datagrams: the K arrays concatenated, the fleet's
    order gate on them (:meth:`PositionGate.admit_many`) and one write into the telemetry
    table, per tick [s]. A projection for the arithmetic in benchmarks/README.md: sessions,
    codecs and the tlog are not fed."""
    k = -(-n // per_shard)
    epochs = np.zeros(n, dtype=np.int64)
    out = []
    for t in range(ticks + _WARM):
        arrays = []
        for sid in range(k):
            lo, hi = sid * per_shard, min(n, (sid + 1) * per_shard)
            a = np.zeros(hi - lo, dtype=POSITION)
            a["vehicle"] = np.arange(lo, hi)
            a["time_boot_ms"] = 10_000 + 50 * t
            a["rx_s"] = t
            arrays.append(a)
        c0 = time.perf_counter()
        a = np.concatenate(arrays)
        idx = a["vehicle"].astype(np.intp)
        ok = table.gate.admit_many(idx, a["time_boot_ms"], a["pos"], epochs)
        table.write(idx[ok], a["time_boot_ms"][ok], a["rx_s"][ok], a["pos"][ok], a["vel"][ok])
        if t >= _WARM:
            out.append(time.perf_counter() - c0)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shards", default="1,2,4", help="K values of the live run, comma-separated")
    ap.add_argument("--vehicles", type=int, default=250, help="M vehicles per shard in the live run")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each live run [s]")
    ap.add_argument("--controller", type=int, default=10000, help="vehicles of the controller measurement")
    ap.add_argument("--ticks", type=int, default=40, help="ticks of the controller measurement")
    ap.add_argument("--only", choices=["live", "controller"], default=None)
    args = ap.parse_args(argv)
    out: dict[str, Any] = {}
    if args.only in (None, "live"):
        out["live"] = []
        for k in [int(x) for x in args.shards.split(",")]:
            r = asyncio.run(live(k, args.vehicles, args.seconds))
            print(f"live K={k} x M={args.vehicles}: rtt p50 {r['rtt_ms'] and r['rtt_ms']['p50']} ms p99 "
                  f"{r['rtt_ms'] and r['rtt_ms']['p99']} ms, lost {r['lost_fraction']:.2%}; shard CPU "
                  f"{r['shard_cpu_pct_per_vehicle']:.4f} % of a core per vehicle "
                  f"({r['shard_us_per_datagram_both_ways']} us per datagram), controller "
                  f"{r['controller_cpu_core']:.3f} core ({r['controller_us_per_datagram_both_ways']} us per datagram), "
                  f"merge p99 {r['controller_merge_ms_p99']} ms, generator {r['generator_cpu_core']} core", flush=True)
            out["live"].append(r)
    if args.only in (None, "controller"):
        r = controller(args.controller, ticks=args.ticks)
        print(f"controller at {r['vehicles']} ({r['shards']} shards' batches): "
              + ", ".join(f"{k} p50 {v['p50_ms']} / p99 {v['p99_ms']} ms" for k, v in r.items()
                          if isinstance(v, dict)), flush=True)
        out["controller"] = r
    print(f"wrote {write_results('sharded_loop', out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
