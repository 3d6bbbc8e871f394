"""Link shards over real Eclipse Zenoh on loopback (issue 24): a shard's links reach the
controller as Links of its own, bytes both ways in batches, and a shard that goes is known
to be gone within the lease (< 1.5 s)."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest

from gcs_swarm.shard import LinkShard, RemotePeer, ShardHub, ZenohTransport
from gcs_swarm.shard.transport import free_tcp_port

pytestmark = pytest.mark.timeout(30)


def _pair() -> tuple[ZenohTransport, ZenohTransport]:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    return ZenohTransport(listen=[ep]), ZenohTransport(connect=[ep])


def test_a_closed_session_is_known_gone_within_a_second_and_a_half():
    controller, shard = _pair()
    try:
        got: list[bytes] = []
        seen: list[tuple[str, bool, float]] = []
        controller.subscribe("t/data", lambda _k, p: got.append(p))
        controller.watch_alive("t/alive/*", lambda k, up: seen.append((k, up, time.monotonic())))
        shard.declare_alive("t/alive/3")
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            shard.publish("t/data", b"batch")
            time.sleep(0.05)
        assert got and got[0] == b"batch"
        assert [(k, up) for k, up, _ in seen] == [("t/alive/3", True)]
        t0 = time.monotonic()
        shard.close()
        while len(seen) < 2 and time.monotonic() < t0 + 3:
            time.sleep(0.01)
        assert [(k, up) for k, up, _ in seen] == [("t/alive/3", True), ("t/alive/3", False)]
        assert seen[1][2] - t0 < 1.5
    finally:
        shard.close()
        controller.close()


async def test_a_shards_link_is_a_link_of_the_controller_bytes_both_ways():
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.setblocking(False)
    port = vehicle.getsockname()[1]
    ctl_t, shard_t = _pair()
    shard = LinkShard([f"udp://127.0.0.1:{port}"], shard_t, fleet="t24", shard_id=0)
    task = asyncio.create_task(shard.run())
    lost: list[int] = []
    try:
        async with ShardHub(ctl_t, fleet="t24", shards=1, on_lost=lambda sid, names: lost.append(sid)) as hub:
            (link,) = await hub.wait_shards(10)
            assert link.name == f"udp://127.0.0.1:{port}"
            got: list[tuple[bytes, object]] = []
            link.set_receiver(lambda data, peer: got.append((data, peer)))
            loop = asyncio.get_running_loop()
            link.send(b"hello vehicle")  # to the link's own remote: the vehicle's port
            data, shard_addr = await asyncio.wait_for(loop.sock_recvfrom(vehicle, 100), 5)
            assert data == b"hello vehicle"
            for _ in range(3):
                vehicle.sendto(b"telemetry", shard_addr)
            while len(got) < 3:
                await asyncio.sleep(0.01)
            assert [d for d, _ in got] == [b"telemetry"] * 3
            peer = got[0][1]
            assert isinstance(peer, RemotePeer) and peer.address == f"127.0.0.1:{port}"
            link.send(b"reply", peer)  # to the peer it came from
            data, _ = await asyncio.wait_for(loop.sock_recvfrom(vehicle, 100), 5)
            assert data == b"reply"
            assert hub.stats["rx_datagrams"] == 3 and shard.stats["tx_datagrams"] == 2
            t0 = time.monotonic()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            shard_t.close()
            while not lost and time.monotonic() < t0 + 3:
                await asyncio.sleep(0.01)
            assert lost == [0] and time.monotonic() - t0 < 1.5
            link.send(b"to nobody")
            assert link.dropped_tx == 1  # a lost shard's links send nothing
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        shard_t.close()
        ctl_t.close()
        vehicle.close()


@pytest.mark.slow  # ~1.5 s of waiting: Zenoh's connect retries and a 1 s timeout run out
async def test_the_controller_gathers_shards_started_elsewhere_in_shard_order():
    # what `fly --shards 2 --zenoh-listen EP` does with two `gcs-swarm shard --zenoh EP` (started
    # first: they keep trying until the controller listens), and a third with a wrong --id
    from gcs_swarm.errors import LinkError
    from gcs_swarm.live.shards import remote_links

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    transports = [ZenohTransport(connect=[ep]) for _ in range(3)]
    shards = [LinkShard([f"udp://127.0.0.1:{p}"], t, fleet="field", shard_id=i)
              for i, (p, t) in enumerate(zip([24601, 24600, 24602], transports, strict=True))]
    tasks = [asyncio.create_task(s.run()) for s in shards]
    try:
        async with remote_links(fleet="field", shards=2, listen=[ep], timeout_s=10) as (links, remote):
            assert [ln.name for ln in links] == ["udp://127.0.0.1:24601", "udp://127.0.0.1:24600"]
            assert len(remote.links) == 2
        tasks[1].cancel()
        transports[1].close()  # shard 1 is gone: the next controller waits for it in vain
        with pytest.raises(LinkError, match=r"shard\(s\) 1 of fleet 'field' not heard.*heard shard id\(s\) 2"):
            async with remote_links(fleet="field", shards=2, listen=[ep], timeout_s=1.0):
                pass
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for t in transports:
            t.close()
