"""The fuzzing tier: random and mutated MAVLink into both receive paths (hypothesis).

The ground station's sans-IO fleet protocol and a simulated vehicle's ``Autopilot.receive`` are
fed datagrams of MAVLink 2 and MAVLink 1 frames (telemetry, commands, setpoints), some of them
mutated: a bad CRC, a wrong CRC_EXTRA, a length changed with the CRC made to match (MAVLink 2
trims trailing zero bytes, so a shorter payload is often legal), an unknown message id, a bit
flipped, a frame cut short, random bytes between frames, senders with any system id, from any
peer. Whatever comes:

* no exception escapes, and no handler fails (``internal_errors``);
* nothing is mis-attributed: a vehicle's session and row hold only what that vehicle sent from
  its own address; what one vehicle of the simulator is sent never touches another;
* the counters add up: per peer, messages + bad data + unknown ids are what a fresh parser
  finds in each datagram, and for datagrams of whole frames they are the frames fed;
* the fast paths and their general twins agree: ``FleetProtocol`` with and without its hot
  path and its NumPy batch, ``Autopilot.receive`` and ``receive_general``.

Deterministic and quick for CI (``derandomize``, bounded examples, no deadline, no database);
``GCS_SWARM_FUZZ_EXAMPLES=2000`` explores further. Examples hypothesis once found are kept
below as explicit regression tests.
"""

from __future__ import annotations

import math
import os
import struct
from collections import Counter, defaultdict
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link.codec import PeerCodec, make_codec
from gcs_swarm.link.protocol import FleetProtocol
from gcs_swarm.wire import crc16
from vehicle_sim.codec import BadInputCounters, PeerParser
from vehicle_sim.fleet import SimFleet

EXAMPLES = int(os.environ.get("GCS_SWARM_FUZZ_EXAMPLES", "40"))
# no "explain" phase: it traces every line, minutes on a failure; GCS_SWARM_FUZZ_SHRINK=0 reports
# the first failing example as found
_PHASES = [Phase.explicit, Phase.reuse, Phase.generate]
if os.environ.get("GCS_SWARM_FUZZ_SHRINK", "1") != "0":
    _PHASES.append(Phase.shrink)
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None, print_blob=True,
                phases=_PHASES, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

LINK = "udp://fuzz"
NV = 10  # vehicles: sysid i + 1 from peer PEERS[i] (10: enough for the protocol's NumPy batch)
PEERS = [("127.0.0.1", 14541 + i) for i in range(NV)]
STRAYS = [("10.0.0.9", 5000 + i) for i in range(3)]
GCS = (255, 190)

# ---------------------------------------------------------------- frames and their mutations

f32 = st.floats(width=32)  # NaN and infinities included: a sensor may send anything
u8, u16, u32 = st.integers(0, 0xFF), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF)
i16, i32 = st.integers(-0x8000, 0x7FFF), st.integers(-0x80000000, 0x7FFFFFFF)
i64, u64 = st.integers(-(2**63), 2**63 - 1), st.integers(0, 2**64 - 1)


def _downlink(m: mav.MAVLink, kind: str, v: Any) -> mav.MAVLink_message:
    """A vehicle's message of ``kind`` with the drawn values ``v``."""
    if kind == "lpn":
        return m.local_position_ned_encode(*v)
    if kind == "gpi":
        return m.global_position_int_encode(*v)
    if kind == "hb":
        return m.heartbeat_encode(*v)
    if kind == "att":
        return m.attitude_encode(*v)
    if kind == "systime":
        return m.system_time_encode(*v)
    if kind == "ack":
        return m.command_ack_encode(*v)
    if kind == "origin":
        return m.gps_global_origin_encode(*v)
    if kind == "text":
        return m.statustext_encode(v[0], v[1])
    if kind == "timesync":
        return m.timesync_encode(*v)
    if kind == "param":
        return m.param_value_encode(v[0], v[1], 9, v[2], v[3])
    if kind == "version":
        return m.autopilot_version_encode(0, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, v[0], list(v[1]))
    raise AssertionError(kind)


DOWNLINK = {
    "lpn": st.tuples(u32, f32, f32, f32, f32, f32, f32),
    "gpi": st.tuples(u32, i32, i32, i32, i32, i16, i16, i16, u16),
    "hb": st.tuples(st.sampled_from([mav.MAV_TYPE_QUADROTOR, mav.MAV_TYPE_GCS, 0]),
                    st.sampled_from([mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_AUTOPILOT_PX4,
                                     mav.MAV_AUTOPILOT_INVALID, 0]), u8, u32, u8),
    "att": st.tuples(u32, f32, f32, f32, f32, f32, f32),
    "systime": st.tuples(u64, u32),
    "ack": st.tuples(u16, u8),
    "origin": st.tuples(i32, i32, i32),
    "text": st.tuples(u8, st.binary(max_size=50)),
    "timesync": st.tuples(i64, i64),
    "param": st.tuples(st.binary(min_size=1, max_size=16), f32, u16, u16),
    "version": st.tuples(u64, st.binary(min_size=18, max_size=18)),
}

_extras = {mid: cls.crc_extra for mid, cls in mav.mavlink_map.items()}


def _v2_frame(header: bytes, payload: bytes, extra: int) -> bytes:
    """A MAVLink 2 frame of ``header`` (bytes 0..9, its length byte replaced) and ``payload``
    whose CRC checks with ``extra``."""
    body = bytes([len(payload)]) + header[2:10] + payload
    return b"\xfd" + body + struct.pack("<H", crc16(body + bytes([extra])))


_CLEAN = ["none", "none", "none", "bad_crc", "wrong_extra", "relen", "unknown_id"]
_UNKNOWN_IDS = [i for i in range(0x8000, 0x8400) if i not in _extras] + [0xFFFFFF, 0xABCDEF]
#: What to do to a frame: (kind, a position, a non-zero byte, a length, filler bytes), drawn at
#: once and applied by :func:`_mutate` (strategies built per draw would cost most of the time).
MUTATION = {dirty: st.tuples(st.sampled_from(_CLEAN + (["flip", "truncate"] if dirty else [])),
                             st.integers(0, 2**16), st.integers(1, 255), u8, st.binary(max_size=64))
            for dirty in (False, True)}


def _mutate(frame: bytes, how: tuple[str, int, int, int, bytes]) -> bytes:
    """``frame`` mutated as ``how`` says (see :data:`MUTATION`)."""
    kind, pos, nonzero, n, filler = how
    if kind == "bad_crc":  # one of the two CRC bytes
        i = len(frame) - 1 - pos % 2
        return frame[:i] + bytes([frame[i] ^ nonzero]) + frame[i + 1:]
    if kind == "flip":
        i = pos % len(frame)
        return frame[:i] + bytes([frame[i] ^ (1 << nonzero % 8)]) + frame[i + 1:]
    if kind == "truncate":
        return frame[: 1 + pos % (len(frame) - 1)]
    if frame[0] != 0xFD or kind == "none":
        return frame
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    payload = frame[10:-2]
    if kind == "wrong_extra":
        return _v2_frame(frame, payload, _extras[msgid] ^ nonzero)
    if kind == "relen":  # valid CRC, another length: shorter (often legal: trailing zeros) or longer
        longer = (filler * (1 + 255 // max(1, len(filler))))[: max(0, n - len(payload))] if filler else bytes(n)
        return _v2_frame(frame, (payload + longer)[:n], _extras[msgid])
    # unknown_id: a well-formed frame of a message the dialect does not have
    header = frame[:7] + _UNKNOWN_IDS[pos % len(_UNKNOWN_IDS)].to_bytes(3, "little")
    return _v2_frame(header, payload, n)


ANYONE = st.one_of(st.integers(1, NV).map(lambda s: (s, 1)),  # a fleet vehicle's id
                   st.tuples(st.integers(0, 255), st.integers(0, 255)),  # anyone
                   st.just(GCS))  # our own id: an echo
DOWN_KIND = st.just("lpn") | st.sampled_from(sorted(DOWNLINK))  # mostly LOCAL_POSITION_NED


@st.composite
def downlink_frame(draw: st.DrawFn, encoders: dict[tuple[int, int], mav.MAVLink], own: tuple[int, int] | None,
                   *, dirty: bool) -> bytes:
    """A frame as a vehicle (mostly ``own``, the one at the peer it comes from; or an impostor,
    another GCS, anyone) would send it: mostly LOCAL_POSITION_NED, as a fleet's downlink is."""
    sender = own if own is not None and draw(st.integers(0, 2)) else draw(ANYONE)
    m = encoders.get(sender)
    if m is None:
        m = encoders[sender] = mav.MAVLink(None, srcSystem=sender[0], srcComponent=sender[1])
    kind = draw(DOWN_KIND)
    msg = _downlink(m, kind, draw(DOWNLINK[kind]))
    frame = msg.pack(m, force_mavlink1=draw(st.integers(0, 5)) == 0)
    m.seq = (m.seq + 1) % 256
    return _mutate(frame, draw(MUTATION[dirty]))


Traffic = list[tuple[float, list[tuple[Any, bytes]]]]


@st.composite
def downlink_traffic(draw: st.DrawFn, *, dirty: bool) -> Traffic:
    """Bursts (read in one event-loop pass) of datagrams (peer, bytes), each after a pause [s]
    (0 here: within the demux's peer timeout, so that no vehicle is followed to another address;
    that case is :func:`test_a_vehicle_that_moved_is_not_fed_from_its_old_address`)."""
    encoders: dict[tuple[int, int], mav.MAVLink] = {}
    peer = st.one_of(st.sampled_from(PEERS), st.sampled_from(PEERS), st.sampled_from(STRAYS))
    bursts = []
    for _ in range(draw(st.integers(1, 6))):
        gap = 0.0
        burst = []
        if draw(st.booleans()):
            # a tick of the fleet's downlink: most vehicles' LOCAL_POSITION_NED in one pass
            # (what the protocol decodes in one NumPy batch), a few with more behind it
            for i in draw(st.permutations(range(NV)))[: draw(st.integers(7, NV))]:
                m = encoders.setdefault((i + 1, 1), mav.MAVLink(None, srcSystem=i + 1, srcComponent=1))
                lpn = m.local_position_ned_encode(*draw(DOWNLINK["lpn"])).pack(m)
                m.seq = (m.seq + 1) % 256
                parts = [_mutate(lpn, draw(MUTATION[dirty])) if draw(st.integers(0, 4)) == 0 else lpn]
                parts += [draw(downlink_frame(encoders, (i + 1, 1), dirty=dirty))
                          for _ in range(draw(st.integers(0, 2)))]
                burst.append((PEERS[i], b"".join(parts)))
            bursts.append((gap, burst))
            continue
        for _ in range(draw(st.integers(1, 12))):
            at = draw(peer)
            own = (PEERS.index(at) + 1, 1) if at in PEERS else None
            parts = [draw(downlink_frame(encoders, own, dirty=dirty)) for _ in range(draw(st.integers(1, 3)))]
            if dirty and draw(st.booleans()):  # random bytes between (or before, after) frames
                parts.insert(draw(st.integers(0, len(parts))), draw(st.binary(min_size=1, max_size=40)))
            burst.append((at, b"".join(parts)))
        bursts.append((gap, burst))
    return bursts


# ---------------------------------------------------------------- the ground station


def _fleet(*, hot_path: bool) -> FleetProtocol:
    """Ten vehicles discovered, each from its own peer, at t = 0."""
    proto = FleetProtocol(hot_path=hot_path)
    for i, peer in enumerate(PEERS):
        m = mav.MAVLink(None, srcSystem=i + 1, srcComponent=1)
        proto.receive_data(LINK, peer, m.heartbeat_encode(2, 3, 0, 7, 4).pack(m), 0.0)
    proto.set_vehicles([(LINK, i + 1, 1) for i in range(NV)])
    for i, peer in enumerate(PEERS):  # heard again: now each peer's LOCAL_POSITION_NED may skip the demux
        m = mav.MAVLink(None, srcSystem=i + 1, srcComponent=1)
        proto.receive_data(LINK, peer, m.heartbeat_encode(2, 3, 0, 7, 4).pack(m), 0.0)
        # commands waiting for their ACKs, a TIMESYNC for its answer: what the fuzzed
        # COMMAND_ACK, TIMESYNC and PARAM_VALUE frames meet
        s = proto.session(i)
        s.request_telemetry(20.0, 0.0)
        s.arm(0.0)
        s.timesync(0.0)
        s.data_to_send()
    proto.next_events()
    return proto


def _key(x: Any) -> Any:
    """A value with NaN made comparable (NaN != NaN), for equality of whole states."""
    if isinstance(x, float):
        return "nan" if math.isnan(x) else x
    if isinstance(x, tuple | list):
        return tuple(_key(v) for v in x)
    if isinstance(x, np.ndarray):
        return _key(x.tolist())
    if hasattr(x, "__slots__") and not isinstance(x, str | bytes):
        return (type(x).__name__, *(_key(getattr(x, f)) for f in x.__slots__))
    return x


def _state(proto: FleetProtocol, now_s: float) -> dict[str, Any]:
    """Everything the fleet protocol holds that a reader could see."""
    tel = proto.telemetry(now_s)
    out: dict[str, Any] = {
        f: _key(getattr(tel, f)) for f in ("samples", "stamp_s", "stale_dropped", "position_jumps", "mode",
                                           "armed", "pos_ned_m", "vel_ned_mps")}
    for i in range(NV):
        s = proto.session(i)
        out[f"session {i}"] = _key((s.local_position, s.global_position, s.heartbeat, s.origin,
                                    s.clock.reboots, s.version))
    out["anomalies"] = proto.link_anomalies()
    out["peers"] = {k: _key((c.stats.messages, c.stats.bad_data, c.stats.unknown_ids, c.stats.lost,
                             c.stats.bytes_received)) for k, c in proto.demux.codecs().items()}
    return out


def _feed(proto: FleetProtocol, bursts: Traffic, *, per_datagram: bool, events: dict[Any, list[str]]) -> float:
    """Feed the traffic from t = 1 s, one burst per event-loop pass (``per_datagram``: each
    datagram taken at once); collect each session's events. Returns the last time."""
    t = 1.0
    for gap, burst in bursts:
        t += gap
        for peer, data in burst:
            t += 1e-3
            proto.receive_data(LINK, peer, data, t)
            if per_datagram:
                proto.flush()
        proto.flush()
        for session, ev in proto.next_events():
            events[None if session is None else session.sysid].append(type(ev).__name__)
        for key, frames in proto.data_to_send():  # the replies (TIMESYNC, origin requests, ...)
            events[("sent", key)].extend(frames)
        for i in range(NV):  # the timers: retries and timeouts
            s = proto.session(i)
            events[("polled", i)].extend(type(ev).__name__ for ev in s.poll(t))
            if s.has_data_to_send:
                events[("sent", i)].extend(s.data_to_send())
    return t


def _classify(datagram: bytes) -> tuple[list[mav.MAVLink_message], int, int]:
    """What a fresh ground-station parser makes of one datagram: (messages, bad, unknown);
    a frame still incomplete at its end is bad (a datagram ends every frame)."""
    codec = make_codec()
    try:
        out = codec.parse_buffer(datagram) or []
    except Exception:
        return [], 1, 0
    msgs = [m for m in out if m.get_msgId() not in (mav.MAVLINK_MSG_ID_BAD_DATA, mav.MAVLINK_MSG_ID_UNKNOWN)]
    bad = sum(m.get_msgId() == mav.MAVLINK_MSG_ID_BAD_DATA for m in out) + (1 if codec.buf_len() else 0)
    return msgs, bad, sum(m.get_msgId() == mav.MAVLINK_MSG_ID_UNKNOWN for m in out)


def _check_ground_station(bursts: Traffic) -> FleetProtocol:
    """Every property on ``bursts``; returns the general path's protocol after them."""
    ref, one, batch = _fleet(hot_path=False), _fleet(hot_path=True), _fleet(hot_path=True)
    events: list[dict[Any, list[str]]] = [defaultdict(list) for _ in range(3)]
    t = _feed(ref, bursts, per_datagram=True, events=events[0])
    _feed(one, bursts, per_datagram=True, events=events[1])
    _feed(batch, bursts, per_datagram=False, events=events[2])
    # the hot path and the batch have exactly the general path's effects
    want = _state(ref, t)
    assert _state(one, t) == want
    assert _state(batch, t) == want
    # each vehicle's events in its order; the link's (unknown systems, duplicates) may come in
    # another order within one pass (the batch takes the queued datagrams after the others:
    # found at 1,000 examples), so those are compared as a multiset
    for got in events[1:]:
        assert {k: v for k, v in got.items() if k is not None} == {k: v for k, v in events[0].items() if k is not None}
        assert Counter(got[None]) == Counter(events[0][None])
    # the counters add up, per peer: what a fresh parser finds in each of its datagrams
    expect: dict[Any, Counter[str]] = defaultdict(Counter)
    genuine: dict[int, set[Any]] = defaultdict(set)  # what each vehicle sent from its own peer
    for _, burst in bursts:
        for peer, data in burst:
            msgs, bad, unknown = _classify(data)
            expect[peer].update(messages=len(msgs), bad=bad, unknown=unknown)
            for m in msgs:
                if peer in PEERS and (m.get_srcSystem(), m.get_srcComponent()) == (PEERS.index(peer) + 1, 1):
                    genuine[m.get_srcSystem()].add(_key((m.get_type(), *[getattr(m, f) for f in m.fieldnames])))
    codecs = ref.demux.codecs()
    for peer, want_counts in expect.items():
        stats = codecs[(LINK, peer)].stats
        # the two HEARTBEATs of discovery came through each vehicle's parser too
        found = stats.messages - (2 if peer in PEERS else 0), stats.bad_data, stats.unknown_ids
        assert found == (want_counts["messages"], want_counts["bad"], want_counts["unknown"]), peer
    # nothing mis-attributed: each session holds only what its vehicle sent from its own peer
    for i in range(NV):
        s = ref.session(i)
        sent = genuine[i + 1]
        lp = s.local_position
        if lp is not None:
            assert _key(("LOCAL_POSITION_NED", lp.time_boot_ms, *lp.pos_ned_m, *lp.vel_ned_mps)) in sent
        hb = s.heartbeat
        assert hb.custom_mode == 7 or any(k[0] == "HEARTBEAT" and k[4] == hb.custom_mode for k in sent)
        assert all(isinstance(x, str) for x in ref.telemetry(t).mode)
    return ref


@FUZZ
@given(downlink_traffic(dirty=False))
@pytest.mark.slow
def test_whole_frames_mutated_or_not_add_up_and_paths_agree(bursts):
    ref = _check_ground_station(bursts)
    # datagrams of whole frames: every frame fed is one message, one bad frame or one unknown id
    fed: Counter[Any] = Counter()
    for _, burst in bursts:
        for peer, data in burst:
            fed[peer] += len(_split_frames(data))
    for peer, n in fed.items():
        stats = ref.demux.codecs()[(LINK, peer)].stats
        assert stats.messages + stats.bad_data + stats.unknown_ids == n + (2 if peer in PEERS else 0), peer


def _split_frames(data: bytes) -> list[bytes]:
    """The frames of a datagram of whole frames (each length byte read as it was sent)."""
    out, off = [], 0
    while off < len(data):
        n = (12 + data[off + 1]) if data[off] == 0xFD else (8 + data[off + 1])
        out.append(data[off : off + n])
        off += n
    return out


@FUZZ
@given(downlink_traffic(dirty=True))
@pytest.mark.slow
def test_garbage_cut_frames_and_impostors_change_nothing_they_should_not(bursts):
    _check_ground_station(bursts)


# ---------------------------------------------------------------- a simulated vehicle

VEHICLE_SYSID = 1


def _uplink(m: mav.MAVLink, kind: str, v: Any, target: int) -> mav.MAVLink_message:
    """A ground station's message of ``kind`` to system ``target``."""
    if kind == "command_long":
        return m.command_long_encode(target, 1, v[0], v[1], *v[2])
    if kind == "command_int":
        return m.command_int_encode(target, 1, v[1], v[0], v[2] & 1, 0, *v[3][:4], v[4], v[5], v[3][4])
    if kind == "set_mode":
        return m.set_mode_encode(target, v[0], v[1])
    if kind == "sp_local":
        return m.set_position_target_local_ned_encode(v[0], target, 1, v[1], v[2], *v[3])
    if kind == "sp_global":
        return m.set_position_target_global_int_encode(v[0], target, 1, v[1], v[2], v[4], v[5], *v[3][2:])
    if kind == "param_set":
        return m.param_set_encode(target, 1, v[0], v[1], v[2])
    if kind == "param_read":
        return m.param_request_read_encode(target, 1, v[0], v[1])
    if kind == "param_list":
        return m.param_request_list_encode(target, 1)
    if kind == "mission_count":
        return m.mission_count_encode(target, 1, v[0], v[1])
    if kind == "mission_item":
        return m.mission_item_int_encode(target, 1, v[0], v[1], v[2], 0, 1, *v[3][:4], v[4], v[5], v[3][4], v[6])
    if kind == "mission_request":
        return m.mission_request_int_encode(target, 1, v[0], v[1])
    if kind == "mission_list":
        return m.mission_request_list_encode(target, 1, v[0])
    if kind == "stream":
        return m.request_data_stream_encode(target, 1, v[0], v[1], v[2])
    if kind == "timesync":
        return m.timesync_encode(*v)
    if kind == "hb":
        return m.heartbeat_encode(6, 8, 0, 0, 4)
    if kind == "ping":
        return m.ping_encode(v[0], v[1], target, 1)
    raise AssertionError(kind)


_commands = st.sampled_from([mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND,
                             mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                             mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                             mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_CMD_MISSION_START,
                             mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mav.MAV_CMD_GET_HOME_POSITION]) | u16
_params = st.tuples(*[st.floats(width=32) | st.sampled_from([0.0, 1.0, 4.0, 21196.0, 33.0, 10.0])] * 7)
_frames = st.sampled_from([mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_NED,
                           mav.MAV_FRAME_BODY_OFFSET_NED, mav.MAV_FRAME_GLOBAL_INT,
                           mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT]) | u8
_names = st.sampled_from([b"GUID_TIMEOUT", b"FS_GCS_ENABLE", b"FS_GCS_TIMEOUT", b"WPNAV_SPEED", b"NAV_DLL_ACT",
                          b"COM_OF_LOSS_T", b"SYSID_MYGCS", b""]) | st.binary(max_size=16)
UPLINK = {
    "command_long": st.tuples(_commands, u8, _params),
    "command_int": st.tuples(_commands, _frames, u8, _params, i32, i32),
    "set_mode": st.tuples(u8, u32),
    "sp_local": st.tuples(u32, _frames, u16 | st.sampled_from([0x0C3F, 0x0C07, 0x0DF8, 0x0FF8, 0x0E3F]),
                          st.tuples(*[f32] * 11)),
    "sp_global": st.tuples(u32, _frames, u16, st.tuples(*[f32] * 11), i32, i32),
    "param_set": st.tuples(_names, f32, u8),
    "param_read": st.tuples(_names, i16),
    "param_list": st.tuples(),
    "mission_count": st.tuples(u16, u8),
    "mission_item": st.tuples(u16, _frames, _commands, _params, i32, i32, u8),
    "mission_request": st.tuples(u16, u8),
    "mission_list": st.tuples(u8),
    "stream": st.tuples(u8, u16, u8),
    "timesync": st.tuples(i64, i64),
    "hb": st.tuples(),
    "ping": st.tuples(u64, u32),
}


def _airborne_in_guided() -> list[tuple[float, Any, bytes]]:
    """What a ground station sends first: GUIDED, arm once the EKF is ready, take off, so that
    the fuzzed setpoints meet a vehicle that flies them."""
    m = mav.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
    msgs = [(0.5, m.heartbeat_encode(6, 8, 0, 0, 4)), (3.9, m.set_mode_encode(VEHICLE_SYSID, 1, 4)),
            (4.0, m.command_long_encode(VEHICLE_SYSID, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)),
            (4.1, m.command_long_encode(VEHICLE_SYSID, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10))]
    out = []
    for t, msg in msgs:
        out.append((t, ("gcs", 1), msg.pack(m)))
        m.seq = (m.seq + 1) % 256
    return out


@st.composite
def uplink_traffic(draw: st.DrawFn) -> list[tuple[float, Any, bytes]]:
    """Datagrams (time, peer, bytes) a vehicle receives: mostly its ground station's, after
    (or without) the take-off."""
    encoders: dict[tuple[int, int], mav.MAVLink] = {}
    out = _airborne_in_guided() if draw(st.integers(0, 3)) else []
    t = 4.2
    for _ in range(draw(st.integers(1, 25))):
        t += draw(st.floats(0.0, 0.5))
        parts = []
        for _ in range(draw(st.integers(1, 3))):
            sender = draw(st.just(GCS) | st.tuples(st.integers(0, 255), st.integers(0, 255)))
            m = encoders.get(sender)
            if m is None:
                m = encoders[sender] = mav.MAVLink(None, srcSystem=sender[0], srcComponent=sender[1])
            kind = draw(st.sampled_from(sorted(UPLINK)))
            target = draw(st.sampled_from([VEHICLE_SYSID, VEHICLE_SYSID, 0, 2]) | u8)
            frame = _uplink(m, kind, draw(UPLINK[kind]), target).pack(m, force_mavlink1=draw(st.integers(0, 5)) == 0)
            m.seq = (m.seq + 1) % 256
            parts.append(_mutate(frame, draw(MUTATION[True])))
        if draw(st.integers(0, 3)) == 0:
            parts.insert(draw(st.integers(0, len(parts))), draw(st.binary(min_size=1, max_size=40)))
        out.append((t, draw(st.sampled_from([("gcs", 1), ("gcs", 1), ("other", 2)])), b"".join(parts)))
    return out


def _sim() -> SimFleet:
    return SimFleet(2, base_port=0, seed=11)  # not entered: no socket, the autopilots in memory


def _vehicle_state(fleet: SimFleet, i: int) -> Any:
    st_, ap = fleet.state, fleet.autopilots[i]
    arrays = [st_.pos_sp[i], st_.vel_sp[i], st_.acc_sp[i], st_.use_pos[i], st_.use_vel[i], st_.use_acc[i],
              st_.armed[i], st_.vmax_xy[i], st_.vmax_up[i], st_.vmax_down[i], st_.model.pos_ned_m[i],
              st_.model.vel_ned_mps[i]]
    return _key(([np.asarray(a).tolist() for a in arrays], ap.mode.name, ap.counters.as_dict(),
                 [(p.name, p.value) for p in ap.params.params],
                 ap._sp_last_s, ap._sp_times_out, ap.internal_errors, ap.gcs.__dict__))


def test_the_fuzzed_uplink_meets_a_vehicle_armed_in_guided():
    fleet = _sim()
    ap = fleet.autopilots[0]
    for t, peer, data in _airborne_in_guided():
        ap.step(t)
        ap.receive(data, t, peer)
    assert ap.armed and ap.mode.name == "GUIDED" and ap.counters.bad == 0


@FUZZ
@given(uplink_traffic())
def test_a_simulated_vehicle_takes_any_input_without_an_error_and_counts_it(traffic):
    fast, general = _sim(), _sim()
    other_before = _vehicle_state(fast, 1)
    replies_fast, replies_general = [], []
    for t, peer, data in traffic:
        replies_fast.append(fast.autopilots[0].receive(data, t, peer))
        replies_general.append(general.autopilots[0].receive_general(data, t, peer))
        fast.autopilots[0].step(t)
        general.autopilots[0].step(t)
    ap = fast.autopilots[0]
    assert ap.internal_errors == 0  # no handler failed (a bug there is caught and counted)
    # the fast path and its general twin: the same replies, state and counters
    assert replies_fast == replies_general
    assert _vehicle_state(fast, 0) == _vehicle_state(general, 0)
    # nothing addressed to vehicle 0 touched vehicle 1 (they share the fleet's arrays)
    assert _vehicle_state(fast, 1) == other_before
    # the counters add up: what a fresh parser of each datagram counts
    want = BadInputCounters()
    for _, _, data in traffic:
        c = BadInputCounters()
        PeerParser(c).feed(data)
        want.add(c)
    got = ap.counters.as_dict()
    assert {k: v for k, v in got.items() if k != "other_sysid"} == {
        k: v for k, v in want.as_dict().items() if k != "other_sysid"}
    assert got["other_sysid"] <= got["packets"]
    # the vehicle's own state stays finite, whatever numbers came
    for arr in (fast.state.pos_sp, fast.state.vel_sp, fast.state.acc_sp, fast.state.model.pos_ned_m):
        assert np.isfinite(arr).all()


# ---------------------------------------------------------------- regression examples


def test_an_origin_off_the_globe_is_counted_not_a_crash():
    """Found by the fuzzer: a GPS_GLOBAL_ORIGIN whose CRC checks but whose longitude is
    -214.7483647 deg (int32 min) raised ValueError out of ``receive_data``; in ``FleetLink``
    that is a dead receive path, and the flight ends with "fleet receive failed"."""
    proto = _fleet(hot_path=True)
    m = mav.MAVLink(None, srcSystem=6, srcComponent=1)
    proto.receive_data(LINK, PEERS[5], m.gps_global_origin_encode(0, -2147483648, 0).pack(m), 1.0)
    assert proto.session(5).origin is None and proto.session(5).invalid_messages == 1
    assert proto.link_anomalies().invalid_messages == 1
    m.seq += 1
    proto.receive_data(LINK, PEERS[5], m.gps_global_origin_encode(473977419, 85455938, 488000).pack(m), 1.1)
    assert proto.session(5).origin.lat_deg == pytest.approx(47.3977419)  # a sane one still counts


def test_a_vehicle_that_moved_is_not_fed_from_its_old_address():
    """Found reading the hot path for the fuzzer (the paths' agreement shows it): a vehicle
    that restarted at a new address stayed "hot" at its old one, so LOCAL_POSITION_NED from
    the old address with its system id went straight into its row, past the duplicate check
    the general path makes."""
    moved = ("127.0.0.1", 24541)
    for hot_path in (False, True):
        proto = _fleet(hot_path=hot_path)
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        story = [(PEERS[0], m.local_position_ned_encode(100, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0), 0.5),
                 (moved, m.heartbeat_encode(2, 3, 0, 7, 4), 5.0),  # silent 4.5 s, then heard elsewhere
                 (moved, m.local_position_ned_encode(200, 2.0, 2.0, 2.0, 0.0, 0.0, 0.0), 5.1),
                 (PEERS[0], m.local_position_ned_encode(300, 66.0, 66.0, 66.0, 0.0, 0.0, 0.0), 5.2)]  # the old address
        for peer, msg, t in story:
            proto.receive_data(LINK, peer, msg.pack(m), t)
            m.seq = (m.seq + 1) % 256
            proto.flush()
        assert proto.session(0).local_position.pos_ned_m == (2.0, 2.0, 2.0), hot_path
        assert proto.link_anomalies().duplicate_messages == 1


def test_a_datagram_cut_short_does_not_swallow_the_next_one():
    """Found writing the fuzzer's counting property (which fails without the fix): a frame cut
    short at the end of a datagram stayed in the peer's parser, which then read the next
    datagram (a vehicle's whole HEARTBEAT) as its payload and dropped both. On UDP a datagram
    ends every frame."""
    proto = _fleet(hot_path=True)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    lpn = m.local_position_ned_encode(1000, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0).pack(m)
    hb = m.heartbeat_encode(2, 3, 0x80, 4, 4).pack(m)
    proto.receive_data(LINK, PEERS[0], lpn[:-3], 1.0)
    proto.receive_data(LINK, PEERS[0], hb, 1.1)
    proto.flush()
    assert proto.session(0).heartbeat.custom_mode == 4 and proto.session(0).heartbeat.armed
    stats = proto.demux.codecs()[(LINK, PEERS[0])].stats
    assert (stats.messages, stats.bad_data) == (3, 1)  # discovery's two and this HEARTBEAT; the cut frame
    # a byte stream (TCP, serial) keeps the partial frame for the next chunk
    codec = PeerCodec()
    assert codec.feed(lpn[:-3]) == [] and [x.get_type() for x in codec.feed(lpn[-3:])] == ["LOCAL_POSITION_NED"]
