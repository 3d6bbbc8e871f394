"""gcs_swarm.wire against pymavlink, byte for byte (pure: literal bytes, no sockets).

Both directions for every hot message: what the wire module frames is what pymavlink frames
(sequence numbers included), and what it decodes is what pymavlink decodes, also from MAVLink 2
payloads with their trailing zeros trimmed; a frame with a bad CRC, a signed or MAVLink 1
frame, a partial frame or garbage is refused and left to pymavlink, which counts it.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm import wire
from gcs_swarm.wire import hot

#: Field values (definition order) per hot message: everyday values, and ones whose payload
#: MAVLink 2 trims (trailing zero bytes).
CASES = {
    "HEARTBEAT": [(2, 3, 0x81, 4, 4, 3), (6, 8, 0, 0, 0, 3)],
    "LOCAL_POSITION_NED": [(123456, 1.5, -2.25, -20.0, 0.5, -0.125, 3.0),
                           (1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                           (4294967295, 1e6, -1e-6, 7.0, 0.0, 0.0, 0.0)],
    "GLOBAL_POSITION_INT": [(123456, -353632610, 1491652300, 584123, 10500, -12, 0, 35, 27000),
                            (1600, 1, 2, 3, 4, 0, 0, 0, 0)],
    "ATTITUDE": [(5000, 0.1, -0.2, 3.1, 0.01, 0.0, -0.03), (5000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)],
    "SYSTEM_TIME": [(1_700_000_000_000_000, 123456), (0, 0)],
    "SET_POSITION_TARGET_LOCAL_NED": [
        (1234, 1, 1, 1, 0x0C07, 0.0, 0.0, 0.0, 1.0, -2.0, 0.5, 0.5, -1.25, 0.0, 0.0, 0.0),
        (0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # all zeros: one byte kept
    ],
}
HOT = [(name, values) for name, cases in CASES.items() for values in cases]


def _ref(sysid: int = 7, compid: int = 1) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    return m


def _encode(m: mav.MAVLink, name: str, values: tuple) -> bytes:
    data = getattr(m, f"{name.lower()}_encode")(*values).pack(m)
    m.seq = (m.seq + 1) % 256  # pack() keeps the sequence number; send() would advance it
    return data


def _fields(msg: object, names: tuple[str, ...]) -> dict:
    return {k: getattr(msg, k) for k in names}


@pytest.mark.parametrize(("name", "values"), HOT)
def test_pack_is_pymavlinks_bytes_with_its_sequence_numbers(name: str, values: tuple) -> None:
    enc = wire.FrameEncoder(42, 3)
    ref = _ref(42, 3)
    for _ in range(300):  # past 255: the sequence number wraps as pymavlink's does
        assert enc.pack(name, values) == _encode(ref, name, values)
    assert enc.seq == ref.seq == 300 % 256


def test_one_sequence_for_fast_and_pymavlink_frames() -> None:
    enc = wire.FrameEncoder(9, 1)
    ref = _ref(9, 1)
    hb = CASES["HEARTBEAT"][0]
    got = [enc.pack("HEARTBEAT", hb), enc.encode(enc.mav.statustext_encode(4, b"hello")),
           enc.pack(wire.layout("HEARTBEAT"), hb)]
    want = [_encode(ref, "HEARTBEAT", hb), _encode(ref, "STATUSTEXT", (4, b"hello")),
            _encode(ref, "HEARTBEAT", hb)]
    assert got == want and [f[4] for f in got] == [0, 1, 2]
    assert enc.take_seq(5) == 3 and enc.seq == 8


@pytest.mark.parametrize(("name", "values"), HOT)
def test_scan_decodes_what_pymavlink_decodes(name: str, values: tuple) -> None:
    m = _ref(7, 1)
    frame = _encode(m, name, values) + _encode(m, name, values)  # two coalesced, seq 0 and 1
    lay = wire.layout(name)
    want = _ref(255, 190).parse_buffer(frame)
    for known in (wire.TELEMETRY if name != "SET_POSITION_TARGET_LOCAL_NED" else wire.SETPOINT,
                  {lay.msgid: lay}):
        got, off = wire.scan(frame + b"\xfe tail", known)
        assert off == len(frame) and len(got) == 2
        for g, w in zip(got, want, strict=True):
            assert (g.get_type(), g.get_msgId(), g.get_srcSystem(), g.get_srcComponent(), g.get_seq()) == \
                   (w.get_type(), w.get_msgId(), w.get_srcSystem(), w.get_srcComponent(), w.get_seq())
            assert _fields(g, lay.fieldnames) == _fields(w, lay.fieldnames)
            assert g.get_msgbuf() == bytes(w.get_msgbuf())
    runs, off = wire.scan_fields(frame, lay)
    assert off == len(frame)
    for (values_wire, sysid, compid, seq), w in zip(runs, want, strict=True):
        assert (sysid, compid, seq) == (7, 1, w.get_seq())
        assert dict(zip(lay.wire_names, values_wire, strict=True)) == _fields(w, lay.fieldnames)
        again = lay.message_of(values_wire, sysid, compid, seq)
        assert again.get_msgbuf() == bytes(w.get_msgbuf())  # framed again, the same bytes


def test_trimmed_payloads_really_are_trimmed() -> None:
    """The zero cases above exercise MAVLink 2's truncation (else the test could not fail)."""
    m = _ref()
    lpn = _encode(m, "LOCAL_POSITION_NED", CASES["LOCAL_POSITION_NED"][1])
    assert lpn[1] == 1 and len(lpn) == 13  # only the low byte of time_boot_ms = 1 is left
    sp = _encode(m, "SET_POSITION_TARGET_LOCAL_NED", CASES["SET_POSITION_TARGET_LOCAL_NED"][1])
    assert sp[1] == 1  # an all-zero payload keeps one byte


def _variants(frame: bytes, m: mav.MAVLink) -> dict[str, bytes]:
    bad_crc = bytearray(frame)
    bad_crc[12] ^= 0x40  # a payload bit flipped in transit
    bad_sum = bytearray(frame)
    bad_sum[-1] ^= 0x01
    signed = bytearray(frame)
    signed[2] = 0x01  # incompat flag SIGNED (and no signature: pymavlink's business)
    m1 = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    v1 = m1.local_position_ned_encode(1, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0).pack(m1, force_mavlink1=True)
    return {"bad payload bit": bytes(bad_crc), "bad checksum": bytes(bad_sum), "signed": bytes(signed),
            "cut short": frame[:-1], "header only": frame[:10], "empty": b"", "one byte": b"\xfd",
            "MAVLink 1": v1, "garbage first": b"ArduPilot Ready\n" + frame}


@pytest.mark.parametrize("name", list(CASES))
def test_what_is_not_a_whole_good_frame_is_left_to_pymavlink(name: str) -> None:
    m = _ref()
    frame = _encode(m, name, CASES[name][0])
    lay = wire.layout(name)
    for what, data in _variants(frame, m).items():
        assert wire.scan(data, {lay.msgid: lay}) == ([], 0), what
        assert wire.scan_fields(data, lay) == ([], 0), what
        assert lay.frame_end(data) == -1, what
    # and pymavlink, given the bad CRC, counts and drops it
    (bad,) = _ref().parse_buffer(_variants(frame, m)["bad payload bit"])
    assert bad.get_type() == "BAD_DATA" and "CRC" in str(bad.reason)


def test_scan_stops_at_the_first_frame_it_does_not_know() -> None:
    m = _ref()
    lpn = _encode(m, "LOCAL_POSITION_NED", CASES["LOCAL_POSITION_NED"][0])
    other = _encode(m, "STATUSTEXT", (4, b"not hot"))
    got, off = wire.scan(lpn + other + lpn, wire.TELEMETRY)
    assert [g.get_type() for g in got] == ["LOCAL_POSITION_NED"] and off == len(lpn)
    assert wire.scan(lpn, wire.SETPOINT) == ([], 0)  # the simulator's set knows only setpoints


def test_position_records_and_layouts_agree_with_pymavlink() -> None:
    m = _ref(7, 1)
    for values in CASES["LOCAL_POSITION_NED"]:
        frame = _encode(m, "LOCAL_POSITION_NED", values)
        (w,) = _ref(255, 190).parse_buffer(frame)
        rec = wire.lpn_record(frame)
        assert len(rec) == wire.LPN_FRAME.itemsize  # trimmed: padded back
        a = np.frombuffer(rec, dtype=wire.LPN_FRAME)[0]
        assert int(a["seq"]) == w.get_seq() and int(a["time_boot_ms"]) == w.time_boot_ms
        assert a["pos"].tolist() == [w.x, w.y, w.z] and a["vel"].tolist() == [w.vx, w.vy, w.vz]
    with pytest.raises(ValueError, match="extensions"):
        wire.lpn_record(frame[:-2] + bytes(wire.LPN_FRAME.itemsize) + frame[-2:])
    for values in CASES["GLOBAL_POSITION_INT"]:
        gpi = _encode(m, "GLOBAL_POSITION_INT", values)
        (w,) = _ref(255, 190).parse_buffer(gpi)
        got = hot.GLOBAL_POSITION_INT.fields(gpi, 0, len(gpi))
        assert got == tuple(getattr(w, k) for k in hot.GLOBAL_POSITION_INT.wire_names)


def test_setpoint_batch_frames_are_pymavlinks_with_their_sequence_numbers() -> None:
    rng = np.random.default_rng(2)
    for n in (3, 40):  # a row loop and the column-wise NumPy CRC
        accel = rng.normal(size=(n, 3))
        vel = rng.normal(size=(n, 3))
        vel[0] = 0.0
        tms = rng.integers(0, 2**32, n)
        seq = rng.integers(0, 256, n)
        batch = wire.AccelSetpointBatch(np.arange(1, n + 1), np.ones(n, dtype=int))
        buf = batch.encode_buffer(accel, tms, seq, vel_ned_mps=vel)
        for i in range(n):
            enc = wire.FrameEncoder(255, 190)
            enc.take_seq(int(seq[i]))
            want = wire.encode_accel_setpoint(enc, i + 1, 1, int(tms[i]), accel[i], vel[i])
            assert buf[i * wire.FRAME_LEN : (i + 1) * wire.FRAME_LEN] == want


def test_crc_matches_pymavlink_and_the_check_value() -> None:
    assert wire.crc_mcrf4xx(b"123456789") == wire.crc16(b"123456789") == 0x6F91
    data = bytes(range(256)) * 3
    assert wire.crc_mcrf4xx(data) == wire.crc16(data) == mav.x25crc(data).crc


def test_a_message_with_arrays_or_an_unknown_name_is_refused_with_its_name() -> None:
    with pytest.raises(ValueError, match="STATUSTEXT has array fields"):
        wire.layout("STATUSTEXT")
    with pytest.raises(ValueError, match="no MAVLink message named 'NOT_A_MESSAGE'"):
        wire.layout("NOT_A_MESSAGE")
