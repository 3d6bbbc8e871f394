"""Per-frame cost of MAVLink 2 signing on the ground station (issue 11): sign and verify, on
the general path and the fast (batch) path, against the same work unsigned.

Sign (what the ground station sends):

* one frame through :class:`gcs_swarm.wire.FrameEncoder` (a COMMAND_LONG-sized HEARTBEAT
  layout), unsigned vs with a signer (:func:`gcs_swarm.wire.signing.sign_unsigned`: flag,
  CRC again, SHA-256);
* the fleet's setpoint batch for ``--vehicles`` (:class:`gcs_swarm.wire.AccelSetpointBatch`),
  unsigned vs encoded with the signed flag plus :func:`~gcs_swarm.wire.signing.sign_rows`
  (one ``hashlib`` SHA-256 per frame), per frame;
* pymavlink's own signing of the same setpoint (``MAVLink.signing``), for reference.

Verify (what it receives), per LOCAL_POSITION_NED frame of a fleet vehicle:

* the fleet protocol's datagram path (:meth:`FleetProtocol.receive_data` + ``flush``, one
  datagram per vehicle, ``--vehicles`` vehicles, 20 Hz), unsigned vs ``--signing require`` (the
  hot path's :meth:`LinkSigning.strip`, then the unsigned decoders), and the same with
  ``hot_path=False`` (every datagram through pymavlink, the demux and the session);
* the general path (:class:`gcs_swarm.link.codec.PeerCodec` ``feed`` with ``fast=False``:
  pymavlink, then :meth:`LinkSigning.admit`), unsigned vs signed.

Best of several repeats (the machine is shared). Prints the figures and writes
``signing.json`` in the results directory (``benchmarks/_results.py``).

    .venv/bin/python benchmarks/signing.py [--vehicles 1000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from _results import results_dir
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link.codec import PeerCodec
from gcs_swarm.link.protocol import FleetProtocol
from gcs_swarm.link.signing import LinkSigning
from gcs_swarm.wire import AccelSetpointBatch, FrameEncoder, layout
from gcs_swarm.wire.keyfile import KeyEntry, KeyRing
from gcs_swarm.wire.signing import FrameSigner, SigningClock, sign_rows, signing_timestamp

ROOT = Path(__file__).resolve().parents[1]
KEY = bytes(range(32))
LINK = "udp://127.0.0.1:9"


def _best_us(fn, number: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(number)
        best = min(best, (time.perf_counter() - t0) / number)
    return best * 1e6


def bench_sign(n: int, repeat: int) -> dict:
    clock = SigningClock()
    plain = FrameEncoder(255, 190)
    signed = FrameEncoder(255, 190, signer=FrameSigner(lambda: KEY, 0, clock))
    hb = layout("HEARTBEAT")
    values = (6, 8, 0, 0, 4, 3)

    def pack(enc):
        def run(k):
            for _ in range(k):
                enc.pack(hb, values)
        return run

    out = {"frame_unsigned_us": _best_us(pack(plain), 20000, repeat),
           "frame_signed_us": _best_us(pack(signed), 20000, repeat)}
    batch = AccelSetpointBatch(np.arange(n) % 255 + 1, np.ones(n))
    acc = np.random.default_rng(1).normal(size=(n, 3))
    vel = np.random.default_rng(2).normal(size=(n, 3))
    tms, seq = np.arange(n), np.arange(n)
    keys, links = [KEY] * n, [0] * n

    def unsigned_batch(k):
        for _ in range(k):
            buf = batch.encode_buffer(acc, tms, seq, vel_ned_mps=vel)
            [buf[j * 65 : (j + 1) * 65] for j in range(n)]

    def signed_batch(k):
        for _ in range(k):
            buf = batch.encode_buffer(acc, tms, seq, vel_ned_mps=vel, signed=True)
            sign_rows([buf[j * 65 : (j + 1) * 65] for j in range(n)], keys, links, clock)

    rounds = max(3, 20000 // n)
    out["batch_unsigned_us_per_frame"] = _best_us(unsigned_batch, rounds, repeat) / n
    out["batch_signed_us_per_frame"] = _best_us(signed_batch, rounds, repeat) / n
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    m.signing.secret_key, m.signing.sign_outgoing = KEY, True
    m.signing.timestamp = signing_timestamp(time.time())
    msg = m.set_position_target_local_ned_encode(1, 1, 1, 1, 0x0C07, 0, 0, 0, 1, 2, 3, 4, 5, 6, 0, 0)

    def pymav(k):
        for _ in range(k):
            msg.pack(m)

    out["pymavlink_signed_setpoint_us"] = _best_us(pymav, 5000, repeat)
    return out


def _vehicle_frames(n: int, rounds: int, key: bytes | None) -> list[list[bytes]]:
    """Each of ``n`` vehicles' HEARTBEAT (row 0), then per round one LOCAL_POSITION_NED datagram
    of each (signed with ``key``)."""
    encs = []
    for i in range(n):
        e = mav.MAVLink(None, srcSystem=i % 255 + 1, srcComponent=1 + i // 255)
        if key is not None:
            e.signing.secret_key, e.signing.sign_outgoing = key, True
            e.signing.timestamp = signing_timestamp(time.time())
        encs.append(e)
    out = [[e.heartbeat_encode(2, 3, 0, 0, 4).pack(e) for e in encs]]
    for r in range(rounds + 1):
        row = []
        for i, e in enumerate(encs):
            row.append(e.local_position_ned_encode(1000 + 50 * r, 0.01 * r + i, 2.0, -3.0, 0.1, 0.2, 0.3).pack(e))
            e.seq = (e.seq + 1) % 256
        out.append(row)
    return out


def bench_receive(n: int, rounds: int, repeat: int) -> dict:
    out = {}
    ring = KeyRing(KeyEntry(KEY))
    for label, key, hot in (("unsigned", None, True), ("signed", KEY, True),
                            ("general_unsigned", None, False), ("general_signed", KEY, False)):
        best = float("inf")
        for _ in range(repeat):
            frames = _vehicle_frames(n, rounds, key)
            proto = FleetProtocol(signing=LinkSigning(ring, "require") if key else None, hot_path=hot)
            peers = [("127.0.0.1", 20000 + i) for i in range(n)]
            for i in range(n):  # discovery: a HEARTBEAT each
                proto.receive_data(LINK, peers[i], frames[0][i], 1.0)
            proto.set_vehicles(list(proto.demux.sessions))
            for i in range(n):  # first datagram of each: the general way, it then takes the hot path
                proto.receive_data(LINK, peers[i], frames[1][i], 1.5)
            proto.flush()
            t0 = time.perf_counter()
            for r in range(2, rounds + 2):
                row = frames[r]
                for i in range(n):
                    proto.receive_data(LINK, peers[i], row[i], 1.5 + 0.05 * r)  # 20 Hz
                proto.flush()
            best = min(best, (time.perf_counter() - t0) / (rounds * n))
            assert proto.signing is None or not proto.signing.rejected, proto.signing.rejected
        out[f"fleet_protocol_{label}_us_per_frame"] = best * 1e6
    for label, key in (("unsigned", None), ("signed", KEY)):
        frames = [f for row in _vehicle_frames(1, 5000, key)[1:] for f in row]

        def run(k, frames=frames, key=key):
            codec = PeerCodec(fast=False, signing=LinkSigning(ring, "require") if key else None)
            for f in frames[:k]:
                codec.feed(f)
        out[f"general_{label}_us_per_frame"] = _best_us(run, len(frames), repeat)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=40, help="20 Hz rounds per repeat (past the clock fit's warm-up)")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    sign = bench_sign(a.vehicles, a.repeat)
    recv = bench_receive(a.vehicles, a.rounds, a.repeat)
    print(f"sign, one frame (FrameEncoder.pack):  unsigned {sign['frame_unsigned_us']:.2f} us, "
          f"signed {sign['frame_signed_us']:.2f} us")
    print(f"sign, setpoint batch of {a.vehicles}: unsigned {sign['batch_unsigned_us_per_frame']:.2f} us/frame, "
          f"signed {sign['batch_signed_us_per_frame']:.2f} us/frame "
          f"(pymavlink signs one in {sign['pymavlink_signed_setpoint_us']:.1f} us)")
    print(f"verify, LOCAL_POSITION_NED through the fleet protocol ({a.vehicles} vehicles): unsigned "
          f"{recv['fleet_protocol_unsigned_us_per_frame']:.2f} us/frame, signed (require) "
          f"{recv['fleet_protocol_signed_us_per_frame']:.2f} us/frame")
    print(f"verify, the fleet protocol without its hot path: unsigned "
          f"{recv['fleet_protocol_general_unsigned_us_per_frame']:.2f} us/frame, signed "
          f"{recv['fleet_protocol_general_signed_us_per_frame']:.2f} us/frame")
    print(f"verify, PeerCodec general path (pymavlink + rule): unsigned {recv['general_unsigned_us_per_frame']:.2f} us/frame, "
          f"signed {recv['general_signed_us_per_frame']:.2f} us/frame")
    out = results_dir() / "signing.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "signing", "python": platform.python_version(),
                               "machine": platform.machine(), "vehicles": a.vehicles,
                               "sign": sign, "receive": recv}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
