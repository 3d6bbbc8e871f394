"""The mission protocol, sans-IO (gcs_swarm.link.mission_transfer): frames out, messages in,
resends on silence, the vehicle's refusal named, against literal pymavlink messages."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.link.codec import PeerCodec
from gcs_swarm.link.mission_transfer import MissionItem, MissionTransfer

FENCE = mav.MAV_MISSION_TYPE_FENCE
VEHICLE = mav.MAVLink(None, srcSystem=1, srcComponent=1)


def _decode(frames: list[bytes]) -> list:
    parser = mav.MAVLink(None)
    return [m for f in frames for m in parser.parse_buffer(f) or []]


def _items(n: int) -> list[MissionItem]:
    return [MissionItem(mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mav.MAV_FRAME_GLOBAL, (n, 0, 0, 0),
                        470000000 + k, 80000000 + k) for k in range(n)]


def _msg(m):
    m.pack(VEHICLE)  # give it its source ids
    return mav.MAVLink(None).parse_buffer(m.get_msgbuf())[0]


def test_an_upload_sends_the_count_each_item_asked_for_and_ends_on_the_ack():
    x = MissionTransfer(PeerCodec(), target_system=1, timeout_s=1.0)
    op, frames = x.upload(_items(3), mission_type=FENCE, now_s=0.0)
    (count,) = _decode(frames)
    assert count.get_type() == "MISSION_COUNT" and (count.count, count.mission_type) == (3, FENCE)
    for seq in range(3):
        (item,) = _decode(x.receive(_msg(mav.MAVLink_mission_request_int_message(255, 190, seq, FENCE)), 0.1))
        assert (item.seq, item.x, item.y, item.param1, item.mission_type) == (seq, 470000000 + seq, 80000000 + seq, 3, FENCE)
    assert not op.done
    x.receive(_msg(mav.MAVLink_mission_ack_message(255, 190, mav.MAV_MISSION_ACCEPTED, FENCE)), 0.2)
    assert op.ok and not x.busy


def test_silence_is_resent_with_a_growing_wait_then_a_timeout():
    x = MissionTransfer(PeerCodec(), target_system=1, timeout_s=1.0, max_attempts=3, backoff=2.0)
    op, _ = x.upload(_items(1), mission_type=FENCE, now_s=0.0)
    assert x.poll(0.9) == []
    assert [m.get_type() for m in _decode(x.poll(1.0))] == ["MISSION_COUNT"]  # the 2nd try, then 2 s
    assert x.poll(2.9) == [] and len(x.poll(3.0)) == 1  # the 3rd, the last
    assert x.poll(10.0) == [] and op.result == "TIMEOUT"


def test_a_refusal_names_the_vehicles_result_and_a_download_reads_every_item():
    x = MissionTransfer(PeerCodec(), target_system=1)
    op, _ = x.upload(_items(2), mission_type=FENCE, now_s=0.0)
    x.receive(_msg(mav.MAVLink_mission_ack_message(255, 190, mav.MAV_MISSION_NO_SPACE, FENCE)), 0.1)
    assert op.result == "MAV_MISSION_NO_SPACE"
    op, frames = x.download(mission_type=FENCE, now_s=1.0)
    assert [m.get_type() for m in _decode(frames)] == ["MISSION_REQUEST_LIST"]
    (req,) = _decode(x.receive(_msg(mav.MAVLink_mission_count_message(255, 190, 2, FENCE)), 1.1))
    assert (req.get_type(), req.seq) == ("MISSION_REQUEST_INT", 0)
    for it, seq in zip(_items(2), range(2), strict=True):
        out = _decode(x.receive(_msg(mav.MAVLink_mission_item_int_message(
            255, 190, seq, it.frame, it.command, 0, 1, *it.params, it.x, it.y, 0.0, FENCE)), 1.2))
    assert [m.get_type() for m in out] == ["MISSION_ACK"] and op.ok
    assert op.items == _items(2)
