"""A link shard: a process that owns a slice of the fleet's links and moves their bytes in batches.

    shard = LinkShard(["udp://127.0.0.1:14540-14544"], transport, fleet="demo", shard_id=0)
    await shard.run()        # until cancelled

It opens its links (any endpoint :func:`~gcs_swarm.link.open_link` opens: per-vehicle UDP ports,
one shared ``udpin`` port, TCP, serial), so the sockets' system calls and the per-datagram work
of the event loop are its own, not the controller's. What its links receive in one event-loop
pass (a simulator's physics step, a burst of radios) is one telemetry batch
(:mod:`.batch`), published once the burst is read: the shard flushes when a pass brings nothing
new or the burst's first datagram has waited :data:`BURST_WAIT_S`, which is just before the
controller's step (the controller steps on the samples' arrival, see
:mod:`gcs_swarm.live.setpoint_loop`): a sample waits less than a tick. What the controller sends
(one setpoint batch per pass: setpoints, commands, heartbeats) it sends on at once, keeping of
several setpoints queued for one vehicle only the newest (:func:`~.batch.newest_setpoints`).

The shard makes no MAVLink of its own: the heartbeats that keep each vehicle's GCS-loss failsafe
from firing are the controller's. A shard that dies (or loses the controller) goes silent, and
its vehicles fly their failsafe.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
from collections.abc import Sequence
from typing import Any

from ..clock import monotonic_s
from ..errors import LinkError
from ..link.endpoints import parse_endpoints
from ..link.interface import Link
from ..link.transports import open_link
from .batch import (
    DEFAULT_PEER,
    SETPOINT,
    TELEMETRY,
    BatchError,
    decode_batch,
    encode_batch,
    newest_setpoints,
)
from .transport import ShardTransport

__all__ = ["BURST_WAIT_S", "HELLO_PERIOD_S", "LinkShard", "keys"]

#: A flush waits for the rest of a burst until its first datagram waited this long [s, wall].
BURST_WAIT_S = 0.002
#: How often a shard says which links it holds [s].
HELLO_PERIOD_S = 0.25


def keys(fleet: str, shard_id: int | str) -> dict[str, str]:
    """The Zenoh keys of shard ``shard_id`` of ``fleet``: its telemetry, its setpoints, its
    hello and its liveliness token."""
    base = f"gcs_swarm/{fleet}"
    return {"rx": f"{base}/shard/{shard_id}/rx", "tx": f"{base}/shard/{shard_id}/tx",
            "hello": f"{base}/shard/{shard_id}/hello", "alive": f"{base}/alive/{shard_id}"}


class LinkShard:
    """One shard (see the module). ``endpoints``: endpoint strings (ranges allowed) or Links."""

    def __init__(self, endpoints: Sequence[str | Link], transport: ShardTransport, *, fleet: str,
                 shard_id: int) -> None:
        links: list[Link] = []
        for item in endpoints:
            if isinstance(item, Link):
                links.append(item)
            else:
                links.extend(open_link(ep) for ep in parse_endpoints(item))
        if not links:
            raise LinkError(f"shard {shard_id}: no links given")
        self.links = links
        self.transport = transport
        self.fleet = fleet
        self.shard_id = shard_id
        self.keys = keys(fleet, shard_id)
        self._rows: list[tuple[int, int, bytes, float]] = []
        self._new_peers: list[tuple[int, int, str]] = []
        self._peer_ids: dict[tuple[int, object], int] = {}
        self._peers: list[tuple[int, object]] = []
        self._seq = 0
        self._flush_due = False
        self._seen = 0
        self._tx: list[bytes] = []
        self._tx_due = False
        self._loop: asyncio.AbstractEventLoop | None = None
        #: counters: batches and datagrams each way, tx batches unreadable, setpoints replaced
        self.stats = {"rx_batches": 0, "rx_datagrams": 0, "tx_batches": 0, "tx_datagrams": 0,
                      "tx_bad": 0, "tx_replaced": 0}

    def hello(self) -> bytes:
        """What the controller learns of this shard: its links, in order, and who runs it."""
        return json.dumps({"shard": self.shard_id, "host": socket.gethostname(), "pid": os.getpid(),
                           "links": [{"name": ln.name, "datagrams": ln.datagrams} for ln in self.links]}).encode()

    async def run(self) -> None:
        """Open the links, announce the shard, move bytes until cancelled; close everything."""
        loop = self._loop = asyncio.get_running_loop()
        opened: list[Link] = []
        try:
            for link in self.links:
                await link.open()
                opened.append(link)
            for i, link in enumerate(self.links):
                link.set_receiver(self._receiver(i))
            self.transport.subscribe(self.keys["tx"],
                                     lambda _k, payload: loop.call_soon_threadsafe(self._tx_in, payload))
            self.transport.declare_alive(self.keys["alive"])
            while True:
                self.transport.publish(self.keys["hello"], self.hello())
                await asyncio.sleep(HELLO_PERIOD_S)
        finally:
            for link in opened:
                link.set_receiver(None)
                await link.close()

    # ------------------------------------------------------------- telemetry: links -> controller
    def _receiver(self, index: int) -> Any:
        def receive(data: bytes, peer: object) -> None:
            pid = self._peer_ids.get((index, peer))
            if pid is None:
                pid = self._peer_ids[(index, peer)] = len(self._peers)
                self._peers.append((index, peer))
                self._new_peers.append((pid, index, _address(peer)))
            self._rows.append((index, pid, data, monotonic_s()))
            if not self._flush_due:
                self._flush_due = True
                self._seen = 0
                assert self._loop is not None
                self._loop.call_soon(self._flush)
        return receive

    def _flush(self) -> None:
        """At the end of a pass: publish the batch unless the burst goes on (see the module)."""
        rows = self._rows
        if rows and len(rows) != self._seen and monotonic_s() - rows[0][3] < BURST_WAIT_S:
            self._seen = len(rows)
            assert self._loop is not None
            self._loop.call_soon(self._flush)  # the next pass reads the rest of the burst
            return
        self._flush_due = False
        if not rows:
            return
        self._rows, peers, self._new_peers = [], self._new_peers, []
        self._seq += 1
        self.transport.publish(self.keys["rx"], encode_batch(
            TELEMETRY, shard=self.shard_id, seq=self._seq, sent_s=monotonic_s(), rows=rows, peers=peers))
        self.stats["rx_batches"] += 1
        self.stats["rx_datagrams"] += len(rows)

    # ------------------------------------------------------------- setpoints: controller -> links
    def _tx_in(self, payload: bytes) -> None:
        self._tx.append(payload)
        if not self._tx_due:
            self._tx_due = True
            assert self._loop is not None
            self._loop.call_soon(self._send)

    def _send(self) -> None:
        """Every setpoint batch that arrived since the last pass, on to the links (of several
        setpoints queued for one vehicle, the newest)."""
        self._tx_due = False
        payloads, self._tx = self._tx, []
        out: list[tuple[int, int, bytes]] = []
        for payload in payloads:
            try:
                batch = decode_batch(payload)
            except BatchError:
                self.stats["tx_bad"] += 1
                continue
            if batch.kind == SETPOINT:
                out.extend((link, peer, data) for link, peer, data, _ in batch.datagrams())
            self.stats["tx_batches"] += 1
        keep = newest_setpoints(out) if len(payloads) > 1 else None
        links, peers = self.links, self._peers
        for j, (index, pid, data) in enumerate(out):
            if keep is not None and not keep[j]:
                self.stats["tx_replaced"] += 1
                continue
            if index >= len(links):
                continue
            if pid == DEFAULT_PEER:
                links[index].send(data)
            elif pid < len(peers) and peers[pid][0] == index:
                links[index].send(data, peers[pid][1])
            self.stats["tx_datagrams"] += 1


def _address(peer: object) -> str:
    """A peer as the operator reads it (``127.0.0.1:14540``)."""
    if isinstance(peer, tuple) and len(peer) >= 2:
        return f"{peer[0]}:{peer[1]}"
    return str(peer)
