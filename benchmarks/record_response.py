"""Record how a real autopilot answers the reference profile of setpoints (to fit vehicle-sim to).

Starts one SITL instance (ArduCopter SITL or PX4 SIH, ``vehicle_sim.sitl``), takes off to 20 m
in GUIDED / OFFBOARD, streams the profile of ``tests/data/autopilots/`` at 20 Hz of vehicle time
as acceleration-only (0x0C3F) or velocity + acceleration (0x0C07: the velocity of an ideal double
integrator beside the acceleration) setpoints, then nothing for 12 s, and writes one CSV row per
LOCAL_POSITION_NED sample in the recordings' format (README beside them)::

    .venv/bin/python benchmarks/record_response.py --autopilot px4 --binary .../bin/px4 \\
        --scheme velaccel --out tests/data/autopilots/px4_velaccel_response.csv

Plain pymavlink on a UDP socket, one parser per sender; traffic on 127.0.0.1 only.
"""

from __future__ import annotations

import argparse
import csv
import math
import socket
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from vehicle_sim.replay import load_recording
from vehicle_sim.sitl import PX4_GCS_PORT, SitlFleet, line_homes

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "tests" / "data" / "autopilots" / "arducopter_accel_response.csv"
MASKS = {"accel": 0x0C3F, "velaccel": 0x0C07}
ALT_M = 20.0


class Link:
    """One vehicle on a UDP port: receive with robust parsing, send to where it sends from."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.01)
        self.rx = mav.MAVLink(None)
        self.rx.robust_parsing = True
        self.tx = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.addr: tuple[str, int] | None = None
        self.last_hb = 0.0

    def poll(self) -> list[mav.MAVLink_message]:
        out: list[mav.MAVLink_message] = []
        now = time.monotonic()
        if self.addr is not None and now - self.last_hb > 1.0:
            self.send(self.tx.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            self.last_hb = now
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (TimeoutError, BlockingIOError):
                return out
            self.addr = addr
            out.extend(m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")

    def send(self, msg: mav.MAVLink_message) -> None:
        if self.addr is not None:
            self.sock.sendto(msg.pack(self.tx), self.addr)

    def command(self, cmd: int, *p: float) -> None:
        self.send(self.tx.command_long_encode(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p)))))


def record(kind: str, binary: str, scheme: str, out: Path, speedup: float, verbose: bool = False,
           params: dict[str, float] | None = None) -> None:
    prof = load_recording(PROFILE)
    times, accs = prof.setpoints()
    vel_ff = np.cumsum(accs, axis=0) * 0.05 - accs * 0.05
    port = PX4_GCS_PORT if kind == "px4" else 14651
    link = Link(port)
    state: dict[str, object] = {"t": None, "pos": None, "mode": None, "armed": False, "amsl": None,
                                "rpy": (math.nan, math.nan)}
    rows: list[list[float]] = []
    t0_ms: list[float] = []
    cmd_now: list[np.ndarray] = [np.full(3, math.nan)]

    def pump() -> None:
        for m in link.poll():
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                state["mode"], state["armed"] = m.custom_mode, bool(m.base_mode & 0x80)
            elif t == "LOCAL_POSITION_NED":
                state["t"] = m.time_boot_ms / 1000.0
                state["pos"] = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
                if t0_ms:
                    c = cmd_now[0]
                    rows.append([m.time_boot_ms / 1000.0 - t0_ms[0], *c.tolist(), m.x, m.y, m.z,
                                 m.vx, m.vy, m.vz, *state["rpy"]])  # type: ignore[misc]
            elif t == "ATTITUDE":
                state["rpy"] = (m.roll, m.pitch)
            elif t in ("STATUSTEXT", "COMMAND_ACK") and verbose:
                print(f"  {m}", file=sys.stderr)
            elif t == "GLOBAL_POSITION_INT":
                state["amsl"] = (m.alt - m.relative_alt) / 1000.0

    def wait(cond, timeout_s: float, what: str, every=None, period_s: float = 1.0) -> None:  # type: ignore[no-untyped-def]
        end = time.monotonic() + timeout_s
        last = 0.0
        while not cond():
            if time.monotonic() > end:
                raise SystemExit(f"record_response: timed out waiting for {what}")
            pump()
            if every is not None and time.monotonic() - last > period_s / speedup:
                every()
                last = time.monotonic()

    def vtime() -> float:
        return float(state["t"]) if state["t"] is not None else -1.0  # type: ignore[arg-type]

    def sleep_vehicle(s: float) -> None:
        end = vtime() + s
        wait(lambda: vtime() >= end, 60 + s / speedup, f"{s} s of vehicle time")

    def setpoint(a: np.ndarray, v: np.ndarray) -> None:
        link.send(link.tx.set_position_target_local_ned_encode(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, MASKS[scheme], 0, 0, 0, *v.tolist(), *a.tolist(), 0, 0))

    def ask_streams() -> None:
        for mid, hz in ((32, 50), (30, 50), (33, 5)):
            link.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)

    with SitlFleet(kind, binary, line_homes(1), port=port, speedup=speedup,  # type: ignore[arg-type]
                   params=params):
        wait(lambda: link.addr is not None, 60, "the first datagram")
        wait(lambda: state["pos"] is not None, 240, "LOCAL_POSITION_NED", every=ask_streams)
        zero = np.zeros(3)
        if kind == "px4":
            wait(lambda: state["amsl"] is not None, 60, "GLOBAL_POSITION_INT", every=ask_streams)
            wait(lambda: state["armed"], 120, "arming", every=lambda: link.command(
                mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))
            link.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, float(state["amsl"]) + ALT_M)  # type: ignore[arg-type]
            wait(lambda: state["pos"][2] < -ALT_M + 0.5, 120, "the take-off")  # type: ignore[index]
            sleep_vehicle(3.0)
            end = vtime() + 1.5
            wait(lambda: vtime() >= end, 30, "the pre-stream", every=lambda: setpoint(zero, zero),
                 period_s=0.05)
            n = [0]

            def offboard() -> None:
                setpoint(zero, zero)
                n[0] += 1
                if n[0] % 10 == 0:
                    link.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            wait(lambda: state["mode"] == 6 << 16, 30, "OFFBOARD", every=offboard, period_s=0.05)
        else:
            wait(lambda: state["mode"] == 4, 60, "GUIDED", every=lambda: link.command(
                mav.MAV_CMD_DO_SET_MODE, 1, 4))
            wait(lambda: state["armed"], 240, "arming", every=lambda: link.command(
                mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))
            link.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT_M)
            wait(lambda: state["pos"][2] < -ALT_M + 0.3, 120, "the take-off")  # type: ignore[index]
            sleep_vehicle(5.0)
        t_start = vtime()
        t0_ms.append(t_start)
        for k, t in enumerate(times):
            wait(lambda t=t: vtime() >= t_start + t, 30, "the profile clock")
            cmd_now[0] = accs[k]
            setpoint(accs[k], vel_ff[k])
        end = t_start + float(times[-1]) + 0.05
        wait(lambda: vtime() >= end, 30, "the end of the profile")
        cmd_now[0] = np.full(3, math.nan)
        sleep_vehicle(12.0)
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "cmd_ax", "cmd_ay", "cmd_az", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch"])
        for r in rows:
            w.writerow([f"{v:.3f}" if j == 0 else ("" if math.isnan(v) else repr(v)) for j, v in enumerate(r)])
    print(f"wrote {out}: {len(rows)} rows over {rows[-1][0]:.1f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--autopilot", choices=["arducopter", "px4"], required=True)
    ap.add_argument("--binary", required=True)
    ap.add_argument("--scheme", choices=sorted(MASKS), default="velaccel")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--verbose", action="store_true", help="print status texts and command acks")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="an ArduCopter parameter to boot with (repeatable), e.g. SIM_WIND_SPD=5")
    args = ap.parse_args(argv)
    params = {}
    for item in args.param:
        name, _, value = item.partition("=")
        params[name.strip()] = float(value)
    record(args.autopilot, args.binary, args.scheme, args.out, args.speedup, args.verbose, params=params or None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
