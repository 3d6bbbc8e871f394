"""How many simulated vehicles one process hosts at 10 Hz telemetry and 100 Hz physics.

Starts ``vehicle-sim --count N --speedup 1`` as a subprocess for each N, asks every vehicle
(MAV_CMD_SET_MESSAGE_INTERVAL) for LOCAL_POSITION_NED, GLOBAL_POSITION_INT and ATTITUDE at
10 Hz from one client socket, counts what arrives over a window (frames are counted from their
MAVLink 2 headers, so the client stays cheap), and reads the simulator's CPU time from /proc.
A size "keeps up" when >= 97 % of the expected messages arrive and the process is below 95 %
of one core. Also times the pieces: framing (pymavlink vs the simulator's fast path) and one
vectorised physics step.

Closed-loop mode (``--closed-loop N``, default 1,000): a feeder (this process, one socket, pre-encoded
bytes) puts ``benchmarks/closed_loop.py``'s ground-station load on N vehicles: LOCAL_POSITION_NED at
20 Hz, GLOBAL_POSITION_INT at 5 Hz, SYSTEM_TIME at 2 Hz by SET_MESSAGE_INTERVAL, GUIDED, armed,
take-off to 5 m, then acceleration-only SET_POSITION_TARGET_LOCAL_NED at 20 Hz per vehicle,
HEARTBEAT at 1 Hz and TIMESYNC every 5 s; it reports the simulator's CPU share and how far it
fell behind real time (its ``behind=`` status figure) over the window.

    .venv/bin/python benchmarks/sim_scale.py [--sizes 250,500,1000,1500,2000] [--window 4]
    .venv/bin/python benchmarks/sim_scale.py --sizes "" --closed-loop 1000 --closed-seconds 15

Prints a table and writes sim_scale.json in the results directory (benchmarks/_results.py).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
from _results import results_dir
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire import FrameEncoder
from vehicle_sim import FleetState

STREAMS = (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
           mav.MAVLINK_MSG_ID_ATTITUDE)
RATE_HZ = 10.0
TICKS = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / TICKS


def _frames(data: bytes):
    """(offset, payload length, message id) of each MAVLink 2 frame in a datagram, from the headers."""
    i, n = 0, len(data)
    while i + 12 <= n and data[i] == 0xFD:
        ln = data[i + 1]
        yield i, ln, data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        i += ln + 12 + (13 if data[i + 2] & 1 else 0)


def _count_frames(data: bytes, counts: dict[int, int]) -> None:
    for _, _, mid in _frames(data):
        counts[mid] = counts.get(mid, 0) + 1


def _behind_s(line: str) -> float | None:
    """The ``behind=`` figure of a simulator status line [s], or None."""
    return float(line.rsplit("behind=", 1)[1].strip().rstrip("s")) if "behind=" in line else None


def _spawn_sim(n: int) -> subprocess.Popen:
    """``vehicle-sim`` with N vehicles at real time, 100 Hz physics, a status line a second."""
    bin_ = os.path.join(os.path.dirname(sys.executable), "vehicle-sim")
    return subprocess.Popen([bin_, "--count", str(n), "--base-port", "0", "--speedup", "1",
                             "--physics-rate", "100", "--status-interval", "1", "--seed", "1",
                             "--ekf-delay", "0", "--boot-time", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def run_size(n: int, window_s: float, warmup_s: float) -> dict:
    proc = _spawn_sim(n)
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
        b = _behind_s(line)
        behind = behind if b is None else b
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
    enc = FrameEncoder(1, 1)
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


# ---- closed-loop load ------------------------------------------------------------------------

#: What benchmarks/closed_loop.py's ground station asks of each vehicle [Hz].
CL_STREAMS_HZ = {mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
                 mav.MAVLINK_MSG_ID_SYSTEM_TIME: 2.0}
CL_SETPOINT_HZ = 20.0
CL_TIMESYNC_S = 5.0
_ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
_GUIDED = 4  # ArduCopter custom mode


class _StatusReader:
    """Keeps the simulator's latest ``behind=`` figure from its stderr status lines."""

    def __init__(self, stream) -> None:
        self.behind_s = 0.0
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._run, args=(stream,), daemon=True)
        self._t.start()

    def _run(self, stream) -> None:
        for line in stream:
            self.lines.append(line)
            b = _behind_s(line)
            if b is not None:
                self.behind_s = b

    def join(self) -> None:
        self._t.join(timeout=10)


class _Feeder:
    """The ground station's load on N vehicles from one socket, with pre-encoded bytes."""

    def __init__(self, eps: list[dict]) -> None:
        self.eps = eps
        self.addrs = [(e["host"], e["port"]) for e in eps]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.counts: dict[int, int] = {}
        self.armed: dict[int, bool] = {}
        self.guided: dict[int, bool] = {}
        self.dgrams = 0
        # Pre-encoded per vehicle: one setpoint (acceleration only, 0x0C3F, hold velocity),
        # one heartbeat, one TIMESYNC request.
        self.sp = [self._pack(self.gcs.set_position_target_local_ned_encode(
            0, e["sysid"], 1, mav.MAV_FRAME_LOCAL_NED, 0x0C3F, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0))
            for e in eps]
        self.hb = self._pack(self.gcs.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        self.ts = self._pack(self.gcs.timesync_encode(0, 12345))
        self._by_sysid_port = {(e["port"]): i for i, e in enumerate(eps)}

    def _pack(self, msg) -> bytes:
        b = msg.pack(self.gcs)
        self.gcs.seq = (self.gcs.seq + 1) % 256
        return b

    def command(self, i: int, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.sock.sendto(self._pack(self.gcs.command_long_encode(self.eps[i]["sysid"], 1, command, 0, *p)),
                         self.addrs[i])

    def drain(self, count: bool = True) -> None:
        s = self.sock
        while True:
            try:
                data, src = s.recvfrom(65535)
            except BlockingIOError:
                return
            self.dgrams += 1
            if count:
                _count_frames(data, self.counts)
            for i, ln, mid in _frames(data):
                if mid == 0 and ln >= 7:  # HEARTBEAT: custom_mode u32, then type, autopilot, base_mode
                    k = self._by_sysid_port.get(src[1])
                    if k is not None:
                        self.armed[k] = bool(data[i + 10 + 6] & _ARMED)
                        self.guided[k] = (data[i + 10] | (data[i + 11] << 8)) == _GUIDED

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.drain(count=False)
            time.sleep(0.002)

    def setup(self, n: int, timeout_s: float = 40.0) -> int:
        """Streams, GUIDED, arm, take-off; retried until all are armed in GUIDED (or timeout)."""
        for i in range(n):
            for mid, hz in CL_STREAMS_HZ.items():
                self.command(i, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)
            self.sock.sendto(self.hb, self.addrs[i])
            if i % 50 == 49:
                self.pump(0.01)
        deadline = time.monotonic() + timeout_s
        todo = list(range(n))
        while todo and time.monotonic() < deadline:
            for k, i in enumerate(todo):
                self.command(i, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _GUIDED)
                self.command(i, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                if k % 50 == 49:
                    self.pump(0.01)
            self.pump(1.5)
            for k, i in enumerate(todo):
                if self.armed.get(i) and self.guided.get(i):
                    self.command(i, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
                if k % 50 == 49:
                    self.pump(0.01)
            todo = [i for i in todo if not (self.armed.get(i) and self.guided.get(i))]
        self.pump(6.0)  # climb to 5 m
        return n - len(todo)

    def run(self, seconds: float, sim_pid: int) -> dict:
        """Setpoints at 20 Hz (spread over the period), heartbeats at 1 Hz, TIMESYNC every 5 s."""
        n = len(self.eps)
        period = 1.0 / CL_SETPOINT_HZ
        slices = 10
        chunk = math.ceil(n / slices)
        self.counts.clear()
        self.dgrams = 0
        sent = 0
        t0 = time.monotonic()
        cpu0 = _cpu_s(sim_pid)
        next_hb = t0
        next_ts = t0
        k = 0
        while True:
            now = time.monotonic()
            if now - t0 >= seconds:
                break
            lo = (k % slices) * chunk
            for i in range(lo, min(n, lo + chunk)):
                self.sock.sendto(self.sp[i], self.addrs[i])
            sent += min(n, lo + chunk) - lo
            if now >= next_hb:
                next_hb += 1.0
                for a in self.addrs:
                    self.sock.sendto(self.hb, a)
            if now >= next_ts:
                next_ts += CL_TIMESYNC_S
                for a in self.addrs:
                    self.sock.sendto(self.ts, a)
            k += 1
            self.drain()
            delay = t0 + k * period / slices - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        wall = time.monotonic() - t0
        cpu = _cpu_s(sim_pid) - cpu0
        self.drain()
        return {"wall_s": wall, "sim_cpu_s": cpu, "setpoints_sent": sent}


def run_closed_loop(n: int, seconds: float) -> dict:
    """N vehicles under benchmarks/closed_loop.py's ground-station load; the simulator's CPU and lag."""
    proc = _spawn_sim(n)
    status = _StatusReader(proc.stderr)
    try:
        eps = json.loads(proc.stdout.readline())["endpoints"]
        feeder = _Feeder(eps)
        flying = feeder.setup(n)
        behind0 = status.behind_s
        r = feeder.run(seconds, proc.pid)
        time.sleep(1.1)  # one more status line
        behind1 = status.behind_s
        feeder.sock.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        status.join()
    wall = r["wall_s"]
    rates = {mav.mavlink_map[m].msgname: round(feeder.counts.get(m, 0) / wall / n, 2)
             for m in (*CL_STREAMS_HZ, mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_TIMESYNC)}
    return {
        "vehicles": n, "flying_guided_armed": flying, "window_s": round(wall, 2),
        "sim_cpu_fraction_of_one_core": round(r["sim_cpu_s"] / wall, 3),
        "sim_behind_s_in_window": round(behind1 - behind0, 3),
        "sim_behind_s_total": behind1,
        "setpoints_per_vehicle_per_s": round(r["setpoints_sent"] / wall / n, 2),
        "telemetry_hz_per_vehicle": rates,
        "datagrams_in_per_s": round(feeder.dgrams / wall),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="250,500,1000,1500,2000",
                    help="open-loop sizes (10 Hz telemetry); empty: skip")
    ap.add_argument("--window", type=float, default=4.0, help="measuring window [s]")
    ap.add_argument("--warmup", type=float, default=2.0, help="warm-up after the requests [s]")
    ap.add_argument("--closed-loop", type=int, default=1000, metavar="N",
                    help="vehicles under the closed-loop ground-station load (0: skip)")
    ap.add_argument("--closed-seconds", type=float, default=15.0, help="closed-loop window [s]")
    a = ap.parse_args()
    path = results_dir() / "sim_scale.json"
    try:  # a part not run keeps its previous figures
        out = json.loads(path.read_text())
    except (OSError, ValueError):
        out = {}
    out.update({"physics_rate_hz": 100.0, "speedup": 1.0, "cpu_count": os.cpu_count()})
    m = micro()
    out["micro"] = m
    print(f"framing: pymavlink {m['pymavlink_encode_pack_us']:.2f} us/msg, fast path "
          f"{m['fast_pack_us']:.2f} us/msg; physics step (1000 veh) "
          f"{m['physics_step_1000_vehicles_us']:.0f} us; telemetry snapshot (1000 veh) "
          f"{m['telemetry_snapshot_1000_vehicles_us']:.0f} us")
    sizes = [int(s) for s in a.sizes.split(",") if s.strip()]
    if sizes:
        rows = []
        print(f"{'vehicles':>8} {'msgs/s':>8} {'expected':>8} {'deliv':>6} {'cpu':>6} {'us/veh/s':>9} keeps_up")
        for n in sizes:
            r = run_size(n, a.window, a.warmup)
            rows.append(r)
            print(f"{r['vehicles']:>8} {r['telemetry_msgs_per_s']:>8} {r['expected_msgs_per_s']:>8} "
                  f"{r['delivered_fraction']:>6.3f} {r['cpu_fraction_of_one_core']:>6.2f} "
                  f"{r['cpu_us_per_vehicle_per_s']:>9} {r['keeps_up']}", flush=True)
        ok = [r["vehicles"] for r in rows if r["keeps_up"]]
        out.update({"telemetry_rate_hz": RATE_HZ,
                    "streams": ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE"],
                    "sizes": rows, "max_vehicles_keeping_up": max(ok) if ok else 0})
        print(f"max vehicles keeping up: {out['max_vehicles_keeping_up']}")
    if a.closed_loop > 0:
        r = run_closed_loop(a.closed_loop, a.closed_seconds)
        r["load"] = {"streams_hz": {mav.mavlink_map[k].msgname: v for k, v in CL_STREAMS_HZ.items()},
                     "setpoint_hz": CL_SETPOINT_HZ, "timesync_every_s": CL_TIMESYNC_S, "heartbeat_hz": 1.0}
        out["closed_loop"] = r
        print(f"closed loop, {r['vehicles']} vehicles ({r['flying_guided_armed']} flying in GUIDED), "
              f"{r['window_s']:.0f} s: simulator {r['sim_cpu_fraction_of_one_core']:.2f} core, "
              f"behind +{r['sim_behind_s_in_window']:.2f} s; setpoints {r['setpoints_per_vehicle_per_s']} Hz "
              f"per vehicle; telemetry per vehicle {r['telemetry_hz_per_vehicle']}", flush=True)
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
