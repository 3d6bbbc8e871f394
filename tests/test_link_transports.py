"""Transports with a small pymavlink vehicle written here (not the project's simulator).

``MiniVehicle`` is the least an autopilot does for a ground station: heartbeats, COMMAND_ACKs,
SET_MESSAGE_INTERVAL streams of LOCAL_POSITION_NED, acceleration setpoints integrated into its
velocity. It is sans-IO; each test wires it to one real transport: per-vehicle UDP on
127.0.0.1, a TCP server (ArduPilot SITL's default link) that drops the connection once, and a
pty pair standing in for a serial port.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as m2

from gcs_swarm.errors import LinkError
from gcs_swarm.link import FleetLink, MavlinkOutputs, SerialLink, TcpLink, UdpLink

pytestmark = pytest.mark.timeout(60)


class MiniVehicle:
    """A tiny ArduCopter-like MAVLink peer (GUIDED = 4), time in wall seconds."""

    def __init__(self, sysid: int) -> None:
        self.mav = m2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.t0 = time.monotonic()
        self.custom_mode = 0
        self.armed = False
        self.vel = np.zeros(3)
        self.accel = np.zeros(3)
        self.interval_s: dict[int, float] = {}
        self.next_s: dict[int, float] = {}
        self.next_hb = 0.0
        self.last = 0.0
        self.setpoints = 0

    def _pack(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def receive(self, data: bytes) -> bytes:
        out = b""
        for msg in self.mav.parse_buffer(data) or []:
            t = msg.get_type()
            if t == "COMMAND_LONG" and msg.target_system == self.mav.srcSystem:
                result = m2.MAV_RESULT_ACCEPTED
                if msg.command == m2.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.armed = msg.param1 == 1.0
                elif msg.command == m2.MAV_CMD_DO_SET_MODE:
                    self.custom_mode = int(msg.param2)
                elif msg.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.interval_s[int(msg.param1)] = msg.param2 * 1e-6
                elif msg.command == m2.MAV_CMD_REQUEST_MESSAGE:
                    result = m2.MAV_RESULT_ACCEPTED if int(msg.param1) == 49 else m2.MAV_RESULT_UNSUPPORTED
                out += self._pack(self.mav.command_ack_encode(msg.command, result, 0, 0, 255, 190))
                if msg.command == m2.MAV_CMD_REQUEST_MESSAGE and result == m2.MAV_RESULT_ACCEPTED:
                    out += self._pack(self.mav.gps_global_origin_encode(-353632610, 1491652300, 584000, 0))
            elif t == "SET_POSITION_TARGET_LOCAL_NED" and msg.type_mask == 0x0C3F and self.custom_mode == 4:
                self.accel = np.array([msg.afx, msg.afy, msg.afz])
                self.setpoints += 1
        return out

    def step(self) -> bytes:
        now = time.monotonic() - self.t0
        self.vel += self.accel * (now - self.last)
        self.last = now
        out = b""
        if now >= self.next_hb:
            self.next_hb = now + 0.25
            base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            out += self._pack(self.mav.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                        base, self.custom_mode, m2.MAV_STATE_STANDBY))
        for mid, iv in self.interval_s.items():
            if mid == m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED and iv > 0 and now >= self.next_s.get(mid, 0.0):
                self.next_s[mid] = now + iv
                out += self._pack(self.mav.local_position_ned_encode(int(now * 1000), 0, 0, 0, *self.vel))
        return out


async def fly_one(fleet: FleetLink, vehicle: MiniVehicle) -> None:
    """The ground-station story every transport must carry."""
    (v,) = await fleet.discover(timeout_s=10, settle_s=0.0)
    assert v.sysid == vehicle.mav.srcSystem
    await fleet.request_telemetry(rate_hz=20)
    await fleet.wait_ready(timeout_s=10)
    await v.set_mode("GUIDED")
    await v.arm()
    for _ in range(20):
        fleet.send_accel_setpoints([[0.0, 2.0, 0.0]])
        await asyncio.sleep(0.02)
    await asyncio.sleep(0.1)
    state = fleet.state()
    assert state.armed[0] and state.mode == ["GUIDED"]
    assert vehicle.setpoints >= 15 and state.vel_ned_mps[0, 1] > 0.4, state.vel_ned_mps
    assert abs(state.age_s[0]) < 0.2


# ---------------------------------------------------------------- UDP, one port per vehicle
async def test_udp_per_vehicle_endpoint_gcs_speaks_first():
    vehicle = MiniVehicle(sysid=3)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    loop = asyncio.get_running_loop()
    peer: list[tuple[str, int]] = []

    def readable() -> None:
        with contextlib.suppress(BlockingIOError):
            while True:
                data, addr = sock.recvfrom(65535)
                if not peer:
                    peer.append(addr)
                if reply := vehicle.receive(data):
                    sock.sendto(reply, addr)

    async def run() -> None:
        while True:
            if peer and (out := vehicle.step()):  # like a UDP SITL: silent until a GCS speaks
                sock.sendto(out, peer[0])
            await asyncio.sleep(0.005)

    loop.add_reader(sock.fileno(), readable)
    task = asyncio.create_task(run())
    try:
        async with FleetLink.connect(f"udp://127.0.0.1:{sock.getsockname()[1]}", expected=[3]) as fleet:
            await fly_one(fleet, vehicle)
    finally:
        task.cancel()
        loop.remove_reader(sock.fileno())
        sock.close()


# ---------------------------------------------------------------- TCP with reconnect
@pytest.mark.slow
async def test_tcp_client_flies_and_reconnects_after_the_vehicle_drops_it():
    vehicle = MiniVehicle(sysid=1)
    connections: list[asyncio.StreamWriter] = []

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        connections.append(writer)

        async def pump() -> None:
            while True:
                if out := vehicle.step():
                    writer.write(out)
                await asyncio.sleep(0.005)

        task = asyncio.create_task(pump())
        try:
            while data := await reader.read(4096):
                if reply := vehicle.receive(data):
                    writer.write(reply)
        except ConnectionError:
            pass
        finally:
            task.cancel()
            writer.close()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    async with server:
        link = TcpLink("127.0.0.1", port, reconnect_s=0.1)
        async with FleetLink([link], expected=1) as fleet:
            await fly_one(fleet, vehicle)
            connections[0].close()  # the vehicle drops the link
            await asyncio.wait_for(_until(lambda: link.connections >= 2), 5)
            hb_before = fleet.vehicles[0].heartbeat
            await asyncio.wait_for(_until(lambda: fleet.vehicles[0].heartbeat is not hb_before), 5)
            assert "closed" in link.last_error


async def _until(cond) -> None:
    while not cond():
        await asyncio.sleep(0.01)


async def test_tcp_to_nobody_fails_at_once_naming_the_endpoint_and_the_refusal():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # a port nobody listens on
    t0 = time.monotonic()
    with pytest.raises(LinkError, match="cannot connect: Connection refused") as info:
        async with FleetLink.connect(f"tcp://127.0.0.1:{port}", expected=1):
            pass
    assert time.monotonic() - t0 < 2.0
    assert str(info.value).startswith(f"tcp://127.0.0.1:{port}: ")


@pytest.mark.parametrize("scheme", ["udp", "tcp"])
async def test_an_unknown_host_fails_at_once_naming_it(scheme):
    with pytest.raises(LinkError, match=r"unknown host 'no-such-host\.invalid'") as info:
        async with FleetLink.connect(f"{scheme}://no-such-host.invalid:14540", expected=1):
            pass
    assert str(info.value).startswith(f"{scheme}://no-such-host.invalid:14540: ")


# ---------------------------------------------------------------- serial (pty pair)
@pytest.mark.slow
async def test_serial_link_over_a_pty_pair():
    pytest.importorskip("serial")
    master, slave = os.openpty()
    vehicle = MiniVehicle(sysid=2)
    os.set_blocking(master, False)
    loop = asyncio.get_running_loop()

    def readable() -> None:
        with contextlib.suppress(BlockingIOError):
            if reply := vehicle.receive(os.read(master, 65536)):
                assert os.write(master, reply) == len(reply)

    async def run() -> None:
        while True:
            if out := vehicle.step():
                assert os.write(master, out) == len(out)
            await asyncio.sleep(0.005)

    link = SerialLink(os.ttyname(slave), 115200)
    await link.open()  # (opening flushes what the pty had buffered)
    os.write(master, b"Init ArduCopter\r\n")  # boot text on the wire: skipped, counted
    loop.add_reader(master, readable)
    task = asyncio.create_task(run())
    try:
        async with FleetLink([link], expected=[2]) as fleet:
            await fly_one(fleet, vehicle)
            stats = next(iter(fleet.demux.codecs().values())).stats
            assert stats.bad_data >= 1 and stats.messages > 10 and stats.lost == 0, stats
    finally:
        task.cancel()
        loop.remove_reader(master)
        os.close(master)
        os.close(slave)


async def test_serial_link_names_a_missing_device():
    pytest.importorskip("serial")
    link = SerialLink("/dev/does-not-exist", 57600)
    with pytest.raises(LinkError, match=r"serial:///dev/does-not-exist:57600: cannot open serial port"):
        await link.open()


# ---------------------------------------------------------------- forward mirror
async def test_forward_mirrors_vehicle_traffic_to_another_gcs():
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(2.0)
    # --forward HOST:PORT: a read-only MAVLink output (tests/test_mavlink_outputs.py)
    mirror = MavlinkOutputs([f"127.0.0.1:{other.getsockname()[1]}"], clock=time.monotonic,
                            vehicles=list, route=lambda sysid, frame: 0)
    await mirror.open()
    v = m2.MAVLink(None, 1, 1)
    frame = v.heartbeat_encode(2, 3, 0, 0, 0).pack(v)
    mirror.vehicle_data(frame)
    data, _ = await asyncio.get_running_loop().run_in_executor(None, other.recvfrom, 65535)
    assert data == frame and mirror.outputs[0].frames == 1
    await mirror.close()
    other.close()


async def test_udp_link_names_itself_and_reports_its_address():
    link = UdpLink("127.0.0.1", 9)
    with pytest.raises(LinkError, match=r"udp://127\.0\.0\.1:9: not open"):
        _ = link.local_address
    async with link:
        assert link.local_address[0] == "127.0.0.1"


async def test_setpoint_mask_sends_only_to_the_chosen_vehicles():
    socks = []
    for _ in range(3):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    links = [UdpLink("127.0.0.1", s.getsockname()[1]) for s in socks]
    from gcs_swarm.link import VehicleSession

    async with FleetLink(links, heartbeat_period_s=3600.0) as fleet:
        for k, link in enumerate(links):  # vehicles known in advance (no discovery traffic)
            fleet.demux.add_session(link.name, VehicleSession(sysid=k + 1, name=f"{link.name}/{k + 1}"))
        fleet._set_vehicles(list(fleet.demux.sessions))
        await asyncio.sleep(0.05)
        for s in socks:  # drop the TIMESYNC requests and heartbeat sent on set-up
            with contextlib.suppress(BlockingIOError):
                while True:
                    s.recv(65535)
        accel = np.array([[1.0, 0, 0], [np.nan, np.nan, np.nan], [0, 0, -1.0]])
        fleet.send_accel_setpoints(accel, mask=[True, False, True])  # the NaN row is not sent
        await asyncio.sleep(0.05)
        got = []
        for s in socks:
            try:
                got.append(m2.MAVLink(None).parse_buffer(s.recv(65535))[0])
            except BlockingIOError:
                got.append(None)
        assert got[1] is None
        assert (got[0].target_system, got[0].afx) == (1, 1.0) and (got[2].target_system, got[2].afz) == (3, -1.0)
        with pytest.raises(Exception, match="non-finite acceleration"):
            fleet.send_accel_setpoints(accel)
    for s in socks:
        s.close()


async def test_a_whole_fleets_burst_is_read_in_batches_that_let_waiting_tasks_run():
    """200 vehicle sockets ready at once: every datagram is read, and a task woken by the first
    datagrams runs before the last ones are read (the setpoint loop must not wait for the whole
    burst: benchmarks/closed_loop.py)."""
    n = 200
    links = [UdpLink("127.0.0.1", 9, name=f"v{k}") for k in range(n)]
    got: list[int] = []
    woke_after: list[int] = []
    first = asyncio.get_running_loop().create_future()

    def receiver(k: int):
        def on(data: bytes, peer: object) -> None:
            got.append(k)
            if not first.done():
                first.set_result(None)
        return on

    async def waiter() -> None:
        await first
        woke_after.append(len(got))

    for k, link in enumerate(links):
        await link.open()
        link.set_receiver(receiver(k))
    task = asyncio.create_task(waiter())
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for link in links:
            tx.sendto(b"x", link.local_address)
        await asyncio.wait_for(task, 5.0)
        deadline = time.monotonic() + 5.0
        while len(got) < n and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        assert sorted(got) == list(range(n))
        assert woke_after[0] < n, "the woken task waited for the whole burst"
    finally:
        tx.close()
        for link in links:
            await link.close()


async def test_while_setpoints_stream_our_heartbeat_rides_in_their_datagrams_and_goes_alone_when_they_stop():
    """HEARTBEAT (what holds a vehicle's GCS-loss failsafe off) at 5 Hz: streaming at 50 Hz it
    travels in a setpoint's datagram (no datagram of its own); with the stream stopped it still
    comes, alone, at its rate."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    link = UdpLink("127.0.0.1", sock.getsockname()[1])
    from gcs_swarm.link import VehicleSession

    def drain() -> list[list[str]]:
        out = []
        with contextlib.suppress(BlockingIOError):
            while True:
                out.append([m.get_type() for m in m2.MAVLink(None).parse_buffer(sock.recv(65535)) or []])
        return out

    async with FleetLink([link], heartbeat_period_s=0.2, poll_period_s=0.01) as fleet:
        fleet.demux.add_session(link.name, VehicleSession(sysid=1, name=f"{link.name}/1"))
        fleet._set_vehicles(list(fleet.demux.sessions))
        await asyncio.sleep(0.05)
        drain()
        for _ in range(50):  # 1 s of setpoints at 50 Hz
            fleet.send_accel_setpoints(np.array([[0.5, 0.0, 0.0]]))
            await asyncio.sleep(0.02)
        streaming = drain()
        await asyncio.sleep(1.0)  # no setpoints
        alone = drain()
    sock.close()
    hb_streaming = [d for d in streaming if "HEARTBEAT" in d]
    assert len(hb_streaming) >= 4, streaming  # ~5 in the second
    assert all(d == ["SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT"] for d in hb_streaming), hb_streaming
    assert sum(1 for d in streaming if d == ["HEARTBEAT"]) <= 1  # (the one due as the stream began)
    assert sum(1 for d in alone if d == ["HEARTBEAT"]) >= 4, alone
