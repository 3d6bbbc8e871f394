"""The parameter exchange (gcs_swarm.link.params) on literal bytes: a VehicleSession reads and
writes parameters, a pymavlink codec plays the vehicle; no socket, no clock. Then the same
over loopback UDP against vehicle-sim (FleetVehicle.set_param)."""

from __future__ import annotations

import itertools
import re
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as m2

from gcs_swarm.errors import ParamError
from gcs_swarm.link import FleetLink, VehicleSession
from gcs_swarm.link.params import ParamFinished, ParamValue, decode_param_value, encode_param_value

INT8, INT32, REAL32 = m2.MAV_PARAM_TYPE_INT8, m2.MAV_PARAM_TYPE_INT32, m2.MAV_PARAM_TYPE_REAL32


class Vehicle:
    """The vehicle's side: decodes what the session sends, encodes PARAM_VALUE and HEARTBEAT."""

    def __init__(self, autopilot: int = m2.MAV_AUTOPILOT_ARDUPILOTMEGA) -> None:
        self.mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = m2.MAVLink(None)
        self.autopilot = autopilot

    def frame(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self) -> bytes:
        return self.frame(self.mav.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, self.autopilot, 0, 0, 3))

    def value(self, name: str, wire: float, ptype: int, index: int = 3, count: int = 20) -> bytes:
        return self.frame(self.mav.param_value_encode(name.encode(), wire, ptype, count, index))

    def decode(self, frames: list[bytes]) -> list:
        return [m for f in frames for m in self.rx.parse_buffer(f) or []]


def session(autopilot: int = m2.MAV_AUTOPILOT_ARDUPILOTMEGA) -> tuple[VehicleSession, Vehicle]:
    s = VehicleSession(sysid=1, command_timeout_s=1.0, command_attempts=3)
    v = Vehicle(autopilot)
    s.receive_data(v.heartbeat(), 0.0)
    return s, v


def test_values_are_cast_on_ardupilot_and_bytewise_on_px4():
    assert encode_param_value(5, INT8, bytewise=False) == 5.0
    wire = encode_param_value(3, INT32, bytewise=True)
    assert struct.pack("<f", wire) == b"\x03\x00\x00\x00"
    assert decode_param_value(wire, INT32, bytewise=True) == 3.0
    assert decode_param_value(2.5, REAL32, bytewise=True) == 2.5
    with pytest.raises(ValueError, match="integer"):
        encode_param_value(2.5, INT8, bytewise=False)


def test_read_sends_param_request_read_by_name_and_the_value_finishes_it():
    s, v = session()
    op = s.read_param("FS_GCS_ENABLE", 0.0)
    (req,) = v.decode(s.data_to_send())
    assert req.get_type() == "PARAM_REQUEST_READ"
    assert (req.target_system, req.target_component, req.param_id, req.param_index) == (1, 1, "FS_GCS_ENABLE", -1)
    events = s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.2)
    pv, fin = events
    assert isinstance(pv, ParamValue) and (pv.name, pv.value, pv.param_type) == ("FS_GCS_ENABLE", 0.0, INT8)
    assert isinstance(fin, ParamFinished) and fin.ok and fin.token == op.token < 0 and fin.value == 0.0
    assert not s.params.busy


def test_px4_write_is_bytewise_on_the_wire_and_confirmed_by_its_echo():
    s, v = session(m2.MAV_AUTOPILOT_PX4)
    s.receive_data(v.value("NAV_DLL_ACT", encode_param_value(0, INT32, bytewise=True), INT32), 0.1)
    op = s.set_param("NAV_DLL_ACT", 3, 0.2)
    (frame,) = s.data_to_send()
    # MAVLink 2 PARAM_SET (id 23): 10-byte header, then param_value's 4 bytes first
    assert frame[0] == 0xFD and int.from_bytes(frame[7:10], "little") == 23
    assert frame[10:14] == b"\x03\x00\x00\x00"
    (ps,) = v.decode([frame])
    assert (ps.param_id, ps.param_type, ps.target_system) == ("NAV_DLL_ACT", INT32, 1)
    (_, fin) = s.receive_data(v.value("NAV_DLL_ACT", ps.param_value, INT32), 0.3)
    assert fin.ok and fin.token == op.token and fin.value == 3.0 and fin.requested == 3.0


def test_a_write_without_an_answer_is_resent_with_backoff_then_times_out():
    s, v = session()
    s.receive_data(v.value("FS_GCS_TIMEOUT", 5.0, REAL32), 0.0)
    s.set_param("FS_GCS_TIMEOUT", 3.0, 0.0)
    sent = [0.0]
    s.data_to_send()
    t, finished = 0.0, []
    while not finished and t < 60:
        t += 0.05
        for ev in s.poll(t):
            if isinstance(ev, ParamFinished):
                finished.append(ev)
        frames = s.data_to_send()
        if frames:
            (m,) = v.decode(frames)
            assert m.get_type() == "PARAM_SET" and m.param_value == 3.0
            sent.append(t)
    assert len(sent) == 5  # max(5, command_attempts)
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    assert gaps == sorted(gaps) and gaps[0] == pytest.approx(1.0, abs=0.06)  # the wait grows
    (fin,) = finished
    assert fin.result == "TIMEOUT" and fin.attempts == 5 and fin.value is None


def test_an_echo_of_another_value_is_resent_once_then_a_refusal():
    s, v = session()
    s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.0)
    s.set_param("FS_GCS_ENABLE", 5, 0.0)
    s.data_to_send()
    # the first echo may be an older PARAM_VALUE on its way: resend at once
    assert [type(e) for e in s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.1)] == [ParamValue]
    (again,) = v.decode(s.data_to_send())
    assert again.get_type() == "PARAM_SET" and again.param_value == 5.0
    _, fin = s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.2)
    assert fin.result == "REJECTED" and fin.value == 0.0 and fin.requested == 5.0


def test_a_stale_echo_then_the_right_one_is_ok():
    s, v = session()
    s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.0)
    s.set_param("FS_GCS_ENABLE", 5, 0.0)
    s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.1)
    s.data_to_send()
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 5.0, INT8), 0.2)
    assert fin.ok and fin.attempts == 2


def _read_resent_twice(s: VehicleSession, v: Vehicle) -> None:
    """A read of FS_GCS_ENABLE (0) on a slow link: sent at 0.0, 1.0 and 2.5 s; the first answer
    arrives at 2.6 s and finishes it, the other two are still on their way."""
    s.read_param("FS_GCS_ENABLE", 0.0)
    assert len(v.decode(s.data_to_send())) == 1
    for t in (1.0, 2.5):
        s.poll(t)
        assert [m.get_type() for m in v.decode(s.data_to_send())] == ["PARAM_REQUEST_READ"]
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 2.6)
    assert fin.ok and fin.attempts == 3


def test_the_late_answers_of_a_resent_read_do_not_refuse_the_write_after_it():
    s, v = session()
    _read_resent_twice(s, v)
    op = s.set_param("FS_GCS_ENABLE", 5, 2.6)
    assert [m.param_value for m in v.decode(s.data_to_send())] == [5.0]
    for t in (2.7, 2.8):  # the read's answers: the old value, nothing finished, nothing resent
        assert [type(e) for e in s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), t)] == [ParamValue]
        assert s.data_to_send() == []
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 5.0, INT8), 2.9)
    assert fin.token == op.token and fin.ok and fin.attempts == 1


def test_a_refusal_after_the_late_answers_of_a_resent_read_is_still_a_refusal():
    s, v = session()
    _read_resent_twice(s, v)
    s.set_param("FS_GCS_ENABLE", 5, 2.6)
    s.data_to_send()
    for t in (2.7, 2.8):
        s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), t)
    # the write's own answer, the old value: resent once, then refused
    assert [type(e) for e in s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 2.9)] == [ParamValue]
    assert [m.param_value for m in v.decode(s.data_to_send())] == [5.0]
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 3.0)
    assert fin.result == "REJECTED" and fin.value == 0.0 and fin.attempts == 2


def test_a_read_takes_the_late_answer_of_an_earlier_read_at_once():
    s, v = session()
    _read_resent_twice(s, v)
    op = s.read_param("FS_GCS_ENABLE", 2.6)
    s.data_to_send()
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 2.7)  # no write between: the same value
    assert fin.token == op.token and fin.ok and fin.value == 0.0


def _written_after_the_read(s: VehicleSession, v: Vehicle) -> None:
    """:func:`_read_resent_twice`, then FS_GCS_ENABLE = 5 written and confirmed at 2.7 s."""
    _read_resent_twice(s, v)
    s.set_param("FS_GCS_ENABLE", 5, 2.6)
    s.data_to_send()
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 5.0, INT8), 2.7)
    assert fin.ok


def test_a_read_back_takes_no_old_value_from_before_the_write_and_the_written_one_at_once():
    s, v = session()
    _written_after_the_read(s, v)
    op = s.read_param("FS_GCS_ENABLE", 2.7)
    s.data_to_send()
    # an answer to the first read, sent before the write: the old value, not the read-back's
    assert [type(e) for e in s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 2.8)] == [ParamValue]
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 5.0, INT8), 2.9)
    assert fin.token == op.token and fin.ok and fin.value == 5.0


def test_a_request_lost_before_the_write_is_waited_for_until_late_s_after_it():
    # the first read's request of 2.5 s was lost; the read-back's answer shows another value
    # (someone else wrote 3): it may be the answer to that request, so it is held...
    s, v = session()
    _written_after_the_read(s, v)
    s.read_param("FS_GCS_ENABLE", 2.7)
    s.data_to_send()
    assert [type(e) for e in s.receive_data(v.value("FS_GCS_ENABLE", 3.0, INT8), 2.8)] == [ParamValue]
    # ... but not once late_s (4 s) has passed since that request went out
    s, v = session()
    _written_after_the_read(s, v)
    op = s.read_param("FS_GCS_ENABLE", 2.7)
    s.data_to_send()
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 3.0, INT8), 2.5 + s.params.late_s + 0.1)
    assert fin.token == op.token and fin.ok and fin.value == 3.0


def test_writes_of_one_parameter_queue_behind_each_other():
    s, v = session()
    s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.0)
    a = s.set_param("FS_GCS_ENABLE", 5, 0.0)
    b = s.set_param("FS_GCS_ENABLE", 1, 0.0)
    assert [m.param_value for m in v.decode(s.data_to_send())] == [5.0]
    (_, fin_a) = s.receive_data(v.value("FS_GCS_ENABLE", 5.0, INT8), 0.1)
    assert fin_a.token == a.token
    assert [m.param_value for m in v.decode(s.data_to_send())] == [1.0]  # the next one, at once
    (_, fin_b) = s.receive_data(v.value("FS_GCS_ENABLE", 1.0, INT8), 0.2)
    assert fin_b.token == b.token and fin_b.ok


def test_a_withdrawn_write_is_not_resent_and_the_next_write_of_its_name_goes_out():
    s, v = session()
    s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.0)
    a = s.set_param("FS_GCS_ENABLE", 5, 0.0)
    b = s.set_param("FS_GCS_ENABLE", 0, 0.0)
    s.data_to_send()
    assert s.withdraw(a) and a.result == "CANCELLED" and not s.withdraw(a)
    events = s.poll(0.05)
    assert [m.param_value for m in v.decode(s.data_to_send())] == [0.0] and not events  # b, no event for a
    (_, fin) = s.receive_data(v.value("FS_GCS_ENABLE", 0.0, INT8), 0.1)
    assert fin.token == b.token and fin.ok
    assert s.poll(30.0) == [] and s.data_to_send() == []  # a is never sent again


def test_a_write_needs_the_type_and_a_valid_name():
    s, _ = session()
    with pytest.raises(ValueError, match="read it first"):
        s.set_param("FS_GCS_ENABLE", 5, 0.0)
    with pytest.raises(ValueError, match=r"1\.\.16"):
        s.read_param("A_NAME_LONGER_THAN_16", 0.0)


def test_param_error_names_vehicle_param_and_values():
    e = ParamError("udp://127.0.0.1:14540/1", "FS_GCS_ENABLE", 5, "REJECTED", 0.0)
    assert str(e) == "vehicle udp://127.0.0.1:14540/1: PARAM_SET FS_GCS_ENABLE = 5 -> REJECTED (the vehicle kept 0)"
    assert isinstance(e, RuntimeError)


# ---- against vehicle-sim over loopback UDP -------------------------------------------------------

@pytest.mark.timeout(60)
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
async def test_fleet_vehicle_reads_and_writes_vehicle_sim_parameters(flavour):
    from vehicle_sim.fleet import SimFleet

    async with SimFleet(count=1, autopilot=flavour, speedup=5.0, ekf_delay_s=1.0, seed=2) as sim, \
            FleetLink.connect([f"udp://{e.host}:{e.port}" for e in sim.endpoints], expected=1,
                              command_timeout_s=0.2) as fleet:
        (v,) = await fleet.discover(timeout_s=10, settle_s=0.2)
        ap = sim.autopilots[0]
        if flavour == "ardupilot":
            assert await v.read_param("FS_GCS_ENABLE") == 0
            assert await v.set_param("FS_GCS_ENABLE", 5) == 5
            assert await v.set_param("FS_GCS_TIMEOUT", 2.5) == 2.5
            assert (ap.params["FS_GCS_ENABLE"], ap.params["FS_GCS_TIMEOUT"]) == (5, 2.5)
            bad = ("FS_GCS_TIMEOUT", 500.0)  # over its 120 s maximum: the sim keeps 2.5
        else:
            assert await v.read_param("NAV_DLL_ACT") == 0
            assert await v.set_param("NAV_DLL_ACT", 3) == 3
            assert await v.set_param("COM_DL_LOSS_T", 7) == 7
            assert (ap.params["NAV_DLL_ACT"], ap.params["COM_DL_LOSS_T"]) == (3, 7)
            bad = ("COM_DL_LOSS_T", 1)  # under PX4's 5 s minimum
        with pytest.raises(ParamError, match=re.escape(f"{bad[0]} = {bad[1]:g} -> REJECTED")) as err:
            await v.set_param(*bad)
        assert err.value.vehicle == v.name and err.value.got is not None
        with pytest.raises(ParamError, match=r"NO_SUCH_PARAM.*TIMEOUT"):
            await v.read_param("NO_SUCH_PARAM")
