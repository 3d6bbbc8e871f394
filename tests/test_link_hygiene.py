"""Link hygiene: what peers that are no vehicle's may cost, and what the operator is told of them.

Anyone can send a datagram to the ground station from any source address. Each stray source
once kept its own pymavlink parser for good (20,000 of them: +55 MB); now they live in a
bounded LRU that also expires (:mod:`gcs_swarm.link.demux`), and every refused frame is counted
(:class:`~gcs_swarm.link.LinkAnomalies`) where the operator reads it: the status line,
``summary.json`` and MQTT. Pure tests on the sans-IO protocol, then real UDP on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import gc
import json
import os
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link import FleetLink, LinkAnomalies, LossyLink, TcpLink, UdpInLink, UdpLink
from gcs_swarm.link.demux import MAX_DUPLICATE_REPORTS
from gcs_swarm.link.events import DuplicateSystem, UnknownSystem
from gcs_swarm.link.protocol import FleetProtocol
from gcs_swarm.live.status import format_status
from gcs_swarm.mqtt import SwarmState, swarm_payload

LINK = "udpin://127.0.0.1:14550"
VEHICLE_PEER = ("127.0.0.1", 14555)


def _encoder(sysid: int, compid: int = 1) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    return m


def _pack(m: mav.MAVLink, msg: mav.MAVLink_message) -> bytes:
    data = msg.pack(m)
    m.seq = (m.seq + 1) % 256
    return data


def _heartbeat(m: mav.MAVLink, mav_type: int = mav.MAV_TYPE_QUADROTOR,
               autopilot: int = mav.MAV_AUTOPILOT_ARDUPILOTMEGA) -> bytes:
    return _pack(m, m.heartbeat_encode(mav_type, autopilot, 0, 0, 4))


def _lpn(m: mav.MAVLink, t_ms: int, x: float) -> bytes:
    return _pack(m, m.local_position_ned_encode(t_ms, x, 0.0, -10.0, 0.0, 0.0, 0.0))


def _rss_mb() -> float:
    """This process's resident memory [MB] (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _one_vehicle(max_stray_peers: int = 1024, stray_idle_s: float = 30.0) -> tuple[FleetProtocol, mav.MAVLink]:
    proto = FleetProtocol()
    proto.demux.max_stray_peers, proto.demux.stray_idle_s = max_stray_peers, stray_idle_s
    m = _encoder(1)
    proto.receive_data(LINK, VEHICLE_PEER, _heartbeat(m), 0.0)
    proto.set_vehicles(list(proto.demux.sessions))
    proto.receive_data(LINK, VEHICLE_PEER, _pack(m, m.gps_global_origin_encode(473977419, 85455938, 488000, 0)), 0.0)
    return proto, m


def test_twenty_thousand_stray_peers_keep_the_parsers_bounded_and_the_vehicle_flying():
    """The issue's measurement (20,000 source addresses), each stray sending what a stray
    sends: garbage, half a frame (dropped at its datagram's end), another GCS's HEARTBEAT, an
    intruder's HEARTBEAT, the fleet vehicle's own system id. The known vehicle streams through it."""
    proto, m = _one_vehicle()
    intruder, other_gcs, twin = _encoder(200), _encoder(250, 190), _encoder(1)
    half = _heartbeat(_encoder(201))[:9]  # a frame cut short: a parser must not keep it
    n = 20_000
    sent = {"garbage": 0, "half": 0, "gcs": 0, "intruder": 0, "twin": 0}
    gc.collect()
    base = _rss_mb()
    t = 1.0
    for k in range(n):
        t += 1e-3
        stray = (f"10.0.{k // 250}.{k % 250}", 40000 + k % 20000)
        kind = ("garbage", "half", "gcs", "intruder", "twin")[k % 5]
        sent[kind] += 1
        data = {"garbage": b"\x00junk" * 3, "half": half,
                "gcs": _heartbeat(other_gcs, mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID),
                "intruder": _heartbeat(intruder), "twin": _heartbeat(twin)}[kind]
        proto.receive_data(LINK, stray, data, t)
        if k % 100 == 0:  # the fleet's vehicle at 100 Hz of the strays' pace
            proto.receive_data(LINK, VEHICLE_PEER, _lpn(m, 1000 + k, k * 1e-3), t)
            proto.flush()
    gc.collect()
    grown_mb = _rss_mb() - base
    demux = proto.demux
    assert demux.stray_peers == demux.max_stray_peers == 1024
    # the process's resident memory: +151 MB before the bound (the issue saw +55 MB with
    # lighter strays), +6 MB with it (1,024 parsers); the margin is for the allocator
    assert grown_mb < 30.0, f"+{grown_mb:.1f} MB for {n} stray peers"
    a = proto.link_anomalies()
    assert a.strays_evicted == n - demux.max_stray_peers
    # every refused frame counted once, by kind, over live and evicted parsers alike
    assert (a.intruder_messages, a.duplicate_messages, a.foreign_messages) == (
        sent["intruder"], sent["twin"], sent["gcs"])
    assert a.bad_frames >= sent["garbage"] + sent["half"]  # a cut frame is bad: its datagram ended
    # the operator is told of the intruder once and of the twin a bounded number of times
    events = [ev for _, ev in proto.next_events()]
    assert sum(isinstance(ev, UnknownSystem) for ev in events) == 1
    assert sum(isinstance(ev, DuplicateSystem) for ev in events) == MAX_DUPLICATE_REPORTS
    # the vehicle: every frame taken, none lost, its last position in the table
    stats = demux.rx_stats(proto.vehicles[0])
    assert (stats.messages, stats.lost, stats.bad_data) == (2 + n // 100, 0, 0)
    st = proto.telemetry(t)
    assert st.samples[0] == n // 100 and st.stamp_s[0] == pytest.approx((1000 + 19_900) * 1e-3)
    assert proto.session(0).local_position.pos_ned_m[0] == pytest.approx(19.9)


def test_a_stray_peer_silent_for_its_idle_time_is_freed_and_its_counts_stay():
    proto, m = _one_vehicle(max_stray_peers=64, stray_idle_s=5.0)
    for k in range(10):
        proto.receive_data(LINK, ("127.0.0.1", 30000 + k), b"\xfe\x09garbage", 1.0)
    demux = proto.demux
    assert demux.stray_peers == 10
    bad = proto.link_anomalies().bad_frames
    demux.expire(5.9)  # not silent long enough
    assert demux.stray_peers == 10
    proto.receive_data(LINK, ("127.0.0.1", 30000), b"\x01", 6.0)  # one speaks again: kept
    demux.expire(6.5)
    assert demux.stray_peers == 1 and proto.link_anomalies().strays_evicted == 9
    assert proto.link_anomalies().bad_frames >= bad  # the freed parsers' counts are kept
    # the vehicle's own parser is never a stray, however long it is silent
    demux.expire(1e6)
    assert demux.stray_peers == 0
    assert (LINK, VEHICLE_PEER) in demux.codecs()
    proto.receive_data(LINK, VEHICLE_PEER, _lpn(m, 5000, 3.0), 1e6)
    assert proto.telemetry(1e6).samples[0] == 1


def test_the_parser_a_vehicle_is_heard_through_counts_its_frames_and_losses():
    """The start-up's delivered fraction reads these counters: they must be the receiving
    parser's (the session's own codec only frames what the ground station sends)."""
    proto, m = _one_vehicle()
    for k in range(10):
        frame = _lpn(m, 100 * (k + 1), float(k))
        if k != 4:  # one lost in transit
            proto.receive_data(LINK, VEHICLE_PEER, frame, 1.0 + k)
    proto.flush()  # the last datagram waits for the end of the pass
    stats = proto.demux.rx_stats(proto.vehicles[0])
    assert (stats.messages, stats.lost) == (2 + 9, 1)
    assert proto.session(0).codec.stats.messages == 0  # why the start-up must not read that one


def test_the_anomalies_reach_the_status_line_and_mqtt():
    proto, m = _one_vehicle()
    bad = bytearray(_lpn(m, 100, 1.0))
    bad[14] ^= 1
    proto.receive_data(LINK, VEHICLE_PEER, bytes(bad), 1.0)  # a bad CRC
    proto.receive_data(LINK, VEHICLE_PEER, _lpn(m, 300, 1.0), 1.1)
    proto.receive_data(LINK, VEHICLE_PEER, _lpn(m, 200, 1.0), 1.2)  # late: dropped
    proto.receive_data(LINK, ("127.0.0.1", 9999), _heartbeat(_encoder(1)), 1.3)  # a twin
    proto.receive_data(LINK, ("127.0.0.1", 9998), _heartbeat(_encoder(77)), 1.4)  # an intruder
    a = proto.link_anomalies()
    assert (a.bad_frames, a.stale_dropped, a.duplicate_messages, a.intruder_messages) == (1, 1, 1, 1)
    line = format_status(mission="m", phase="mission", t_s=1.0, duration_s=2.0, stage="s", stage_index=0,
                         stages=1, stage_progress=0.5, group_err_m=[0.1], flying=1, total=1, lost=0,
                         excluded=0, max_age_s=0.05, min_sep_m=float("inf"), safety_radius_m=2.0,
                         anomalies=a)
    assert "link 1/1 ok, age 0.05s, 1 late, 1 bad, 1 dup, 1 intruder" in line
    body = json.loads(swarm_payload(SwarmState(stage=0, progress=0.5, group_err_m=[0.1], min_separation_m=3.0,
                                               link=a.as_dict()), time_s=0.0))
    assert body["link"] == a.as_dict() and body["link"]["intruder_messages"] == 1
    assert "link" not in json.loads(swarm_payload(SwarmState(0, 0.5, [0.1], 3.0), time_s=0.0))
    assert LinkAnomalies().brief() == ""


# ---------------------------------------------------------------- real UDP on 127.0.0.1
async def _until(cond, timeout_s: float = 5.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not cond():
        if asyncio.get_running_loop().time() > deadline:
            raise TimeoutError
        await asyncio.sleep(0.01)


async def test_a_shared_port_bombarded_from_many_source_ports_stays_bounded():
    """2,000 source ports on 127.0.0.1 send to a shared udpin port; the link remembers at most
    its ``max_peers`` (its broadcast HEARTBEAT goes to no more), the demux keeps at most its
    ``max_stray_peers`` parsers, and the vehicle behind the same port is still heard."""
    link = UdpInLink("127.0.0.1", 0, max_peers=64)
    await link.open()
    port = link._sock.getsockname()[1]  # type: ignore[union-attr]
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    m = _encoder(1)
    try:
        async with FleetLink([link], expected=[1]) as fleet:
            fleet.demux.max_stray_peers = 100
            vehicle.sendto(_heartbeat(m), ("127.0.0.1", port))
            await _until(lambda: bool(fleet.demux.sessions))
            n = 2000
            for k in range(n):
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.sendto(b"\xfd\x09\x00\x00" + bytes(k % 7), ("127.0.0.1", port))
                if k % 200 == 0:
                    vehicle.sendto(_heartbeat(m), ("127.0.0.1", port))
                if k % 50 == 0:
                    await asyncio.sleep(0.002)  # the receive socket's buffer must not overflow
            vehicle.sendto(_heartbeat(m), ("127.0.0.1", port))
            # the vehicle's parser was never a stray: all its heartbeats arrived, none lost
            key = (link.name, 1, 1)
            await _until(lambda: fleet.demux.rx_stats(key).messages == 2 + n // 200)
            assert fleet.demux.rx_stats(key).lost == 0
            # (the kernel may hand a closed socket's port out again: count what the demux saw)
            created = fleet.demux.link_stats[link.name].peers - 1
            assert created > 0.9 * n
            assert len(link.peers) == 64 and link.peers_forgotten > 0.9 * n
            assert fleet.demux.stray_peers == 100
            assert fleet.protocol.link_anomalies().strays_evicted == created - 100
            assert np.isfinite(fleet.demux._last_heard[(link.name, 1, 1)])
    finally:
        vehicle.close()


def test_a_datagram_ends_every_frame_but_a_byte_stream_does_not():
    """On UDP a frame cut short is dropped and counted (its rest never comes); on TCP and
    serial links it continues in the next chunk. FleetLink tells the protocol which is which."""
    tcp = "tcp://127.0.0.1:5760"
    proto = FleetProtocol(stream_links=[tcp])
    m = _encoder(1)
    hb = _heartbeat(m)
    for link in (LINK, tcp):
        proto.receive_data(link, VEHICLE_PEER, hb[:7], 0.0)
        proto.receive_data(link, VEHICLE_PEER, hb[7:], 0.1)
    stats = {link: proto.demux.codecs()[(link, VEHICLE_PEER)].stats for link in (LINK, tcp)}
    assert (stats[LINK].messages, stats[LINK].bad_data) == (0, 2)  # the cut frame, then its tail
    assert (stats[tcp].messages, stats[tcp].bad_data) == (1, 0)
    assert (LINK, 1, 1) not in proto.demux.sessions and (tcp, 1, 1) in proto.demux.sessions
    # which links are streams: what FleetLink passes to its protocol
    udp, stream = UdpLink("127.0.0.1", 14555), TcpLink("127.0.0.1", 5760)
    assert (udp.datagrams, stream.datagrams, LossyLink(stream).datagrams) == (True, False, False)
    fleet = FleetLink([udp, LossyLink(stream)])
    fleet.protocol.receive_data(stream.name, stream.name, hb[:7], 0.0)
    fleet.protocol.receive_data(stream.name, stream.name, hb[7:], 0.1)
    assert (stream.name, 1, 1) in fleet.demux.sessions
