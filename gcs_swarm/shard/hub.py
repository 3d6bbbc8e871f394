"""The controller's side of the link shards: every shard's links as Links of the one fleet.

    async with ShardHub(transport, fleet="demo", shards=2) as hub:
        links = await hub.wait_shards(timeout_s=30)      # [RemoteLink, ...] in shard, link order
        runner = MissionRunner(mission, links, options)  # the fleet sees links, as ever
        await runner.run()

This is the narrowest seam: the ground station's fleet (:class:`~gcs_swarm.link.FleetLink`) is
built on :class:`~gcs_swarm.link.Link` s, and a :class:`RemoteLink` is one, standing for a link
a shard opened (named as the shard named it: ``udp://127.0.0.1:14540``). So discovery, the uav
order, the sessions (ordering, signing, the command retries, the clock fits), our HEARTBEAT,
stale detection, the setpoint stream, the flight log, the takeover record, MQTT and the web view
are the same code on the same names as with the links in this process.

Bytes in: the telemetry batches of every shard that arrived since the last event-loop pass are
merged (:func:`~.batch.merge_batches`) and handed to their links in one go, so the fleet parses
them in one pass and the setpoint loop steps once on them. Bytes out: what the fleet sends on a
shard's links in one pass is one setpoint batch to that shard.

A shard whose liveliness token goes (its process killed, its machine gone: within the Zenoh
lease) is *lost*: :attr:`ShardHub.lost` names it and ``on_lost`` is told; its links go silent, so
its vehicles' telemetry ages until the flight marks them lost (``--stale``), and with our
heartbeats gone they fly their autopilots' GCS-loss failsafe. A shard that comes back (restarted
on the same links) is heard again.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import Callable, Hashable
from typing import Any, NamedTuple

from ..clock import monotonic_s
from ..errors import LinkError
from ..link.interface import Link
from .batch import (
    DEFAULT_PEER,
    SETPOINT,
    TELEMETRY,
    Batch,
    BatchError,
    decode_batch,
    encode_batch,
    merge_batches,
)
from .transport import ShardTransport
from .worker import keys

__all__ = ["RemoteLink", "RemotePeer", "ShardHub"]


class RemotePeer(NamedTuple):
    """A peer of a shard's link: its address (for the operator) and the shard's id for it."""

    address: str
    id: int


class RemoteLink(Link):
    """A link a shard opened, as a :class:`~gcs_swarm.link.Link` of this process (see the module)."""

    def __init__(self, hub: ShardHub, shard: int, index: int, name: str, datagrams: bool) -> None:
        super().__init__(name)
        self.hub = hub
        self.shard = shard
        self.index = index
        self.datagrams = datagrams
        self._peers: dict[int, RemotePeer] = {}

    def send(self, data: bytes, peer: Hashable | None = None) -> None:
        if self._closed:
            return
        pid = peer.id if isinstance(peer, RemotePeer) else DEFAULT_PEER
        if not self.hub.queue(self.shard, self.index, pid, data):
            self.dropped_tx += 1
            return
        self.bytes_tx += len(data)

    @property
    def peers(self) -> list[Any]:
        return list(self._peers.values())


class ShardHub:
    """The shards of one fleet, seen from the controller (see the module).

    Parameters
    ----------
    transport : ShardTransport
    fleet : str
        The fleet's name: the shards' keys are under ``gcs_swarm/FLEET/``.
    shards : int
        How many shards (ids ``0 .. shards-1``) :meth:`wait_shards` waits for.
    on_lost : callable, optional
        ``on_lost(shard_id, link_names)`` when a shard's liveliness goes.
    """

    def __init__(self, transport: ShardTransport, *, fleet: str, shards: int,
                 on_lost: Callable[[int, list[str]], None] | None = None) -> None:
        if shards < 1:
            raise LinkError(f"shards must be at least 1, got {shards}")
        self.transport = transport
        self.fleet = fleet
        self.count = shards
        self.on_lost = on_lost
        self.hellos: dict[int, dict[str, Any]] = {}
        #: shard ids heard that are not ours (``--id`` past ``shards - 1``)
        self.strangers: set[int] = set()
        self.links: dict[int, list[RemoteLink]] = {}
        self.alive: set[int] = set()
        #: shard id -> when its liveliness went [s, monotonic]
        self.lost: dict[int, float] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._rx: list[bytes] = []
        self._rx_due = False
        self._tx: dict[int, list[tuple[int, int, bytes, float]]] = {}
        self._tx_due = False
        self._seq: dict[int, int] = {}
        self._changed = asyncio.Event()
        #: counters: telemetry batches and datagrams in, setpoint batches out, unreadable batches
        self.stats = {"rx_batches": 0, "rx_datagrams": 0, "tx_batches": 0, "bad_batches": 0}
        #: each dispatched merge's cost [s, wall]: merging and handing the datagrams to the fleet
        self.merge_s: list[float] = []

    async def __aenter__(self) -> ShardHub:
        loop = self._loop = asyncio.get_running_loop()
        base = f"gcs_swarm/{self.fleet}"
        self.transport.subscribe(f"{base}/shard/*/hello",
                                 lambda k, p: loop.call_soon_threadsafe(self._hello, k, p))
        self.transport.subscribe(f"{base}/shard/*/rx", lambda _k, p: loop.call_soon_threadsafe(self._rx_in, p))
        self.transport.watch_alive(f"{base}/alive/*", lambda k, up: loop.call_soon_threadsafe(self._alive, k, up))
        return self

    async def __aexit__(self, *exc: object) -> None:
        self._flush_tx()

    # ------------------------------------------------------------------ shards
    async def wait_shards(self, timeout_s: float = 30.0) -> list[RemoteLink]:
        """Wait until every shard said which links it holds; its links, in shard then link order.
        Raises :class:`LinkError` naming the shards not heard within ``timeout_s`` [s]."""
        deadline = monotonic_s() + timeout_s
        while len(self.links) < self.count:
            left = deadline - monotonic_s()
            if left <= 0:
                missing = sorted(set(range(self.count)) - set(self.links))
                stray = (f"; heard shard id(s) {', '.join(map(str, sorted(self.strangers)))}, outside 0-{self.count - 1}"
                         if self.strangers else "")
                raise LinkError(f"shard(s) {', '.join(map(str, missing))} of fleet {self.fleet!r} not heard within "
                                f"{timeout_s:g} s (is each `gcs-swarm shard` running, with --fleet {self.fleet} and "
                                f"a --zenoh endpoint that reaches this controller?){stray}")
            self._changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._changed.wait(), min(left, 0.1))
        names = [ln.name for sid in sorted(self.links) for ln in self.links[sid]]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise LinkError(f"link(s) {', '.join(dup)} held by more than one shard")
        return [ln for sid in sorted(self.links) for ln in self.links[sid]]

    def _hello(self, key: str, payload: bytes) -> None:
        try:
            hello = json.loads(payload)
            sid = int(hello["shard"])
            specs = [(str(x["name"]), bool(x["datagrams"])) for x in hello["links"]]
        except (ValueError, KeyError, TypeError):
            self.stats["bad_batches"] += 1
            return
        if not 0 <= sid < self.count:
            self.strangers.add(sid)  # not one of ours (a shard of a bigger fleet under the same name)
            return
        self.hellos[sid] = hello
        if sid not in self.links:
            self.links[sid] = [RemoteLink(self, sid, i, name, dg) for i, (name, dg) in enumerate(specs)]
            self._changed.set()

    def _alive(self, key: str, up: bool) -> None:
        try:
            sid = int(key.rsplit("/", 1)[1])
        except ValueError:
            return
        if up:
            self.alive.add(sid)
            self.lost.pop(sid, None)
            return
        self.alive.discard(sid)
        self.lost[sid] = monotonic_s()
        if self.on_lost is not None:
            self.on_lost(sid, [ln.name for ln in self.links.get(sid, [])])

    # ------------------------------------------------------------------ bytes in
    def _rx_in(self, payload: bytes) -> None:
        self._rx.append(payload)
        if not self._rx_due:
            self._rx_due = True
            assert self._loop is not None
            self._loop.call_soon(self._dispatch)

    def _dispatch(self) -> None:
        """The batches of every shard that came since the last pass, to their links at once."""
        self._rx_due = False
        t0 = monotonic_s()
        payloads, self._rx = self._rx, []
        batches: list[Batch] = []
        for payload in payloads:
            try:
                b = decode_batch(payload)
            except BatchError:
                self.stats["bad_batches"] += 1
                continue
            if b.kind == TELEMETRY and b.shard in self.links:
                batches.append(b)
        if not batches:
            return
        merged = merge_batches(batches)
        for key, (index, address) in merged.peers.items():
            sid, pid = key >> 32, key & 0xFFFFFFFF
            links = self.links[sid]
            if index < len(links):
                links[index]._peers[pid] = RemotePeer(address, pid)
        rows = merged.rows
        shards = rows["shard"].tolist()
        indexes = rows["link"].tolist()
        pids = rows["peer"].tolist()
        lengths = rows["length"].tolist()
        starts = merged.offsets.tolist()
        blob = merged.blob
        for i in range(len(shards)):
            links = self.links[shards[i]]
            index = indexes[i]
            if index >= len(links):
                continue
            link = links[index]
            peer = link._peers.get(pids[i])
            if peer is None or link._closed:
                continue
            s = starts[i]
            link._received(blob[s:s + lengths[i]], peer)
        self.stats["rx_batches"] += len(batches)
        self.stats["rx_datagrams"] += len(shards)
        self.merge_s.append(monotonic_s() - t0)
        if len(self.merge_s) > 100_000:
            del self.merge_s[:50_000]

    # ------------------------------------------------------------------ bytes out
    def queue(self, shard: int, index: int, peer: int, data: bytes) -> bool:
        """Queue ``data`` for a shard's link; sent in this pass's setpoint batch. False when the
        shard is lost (nothing to send it to)."""
        if shard in self.lost:
            return False
        self._tx.setdefault(shard, []).append((index, peer, data, math.nan))
        if not self._tx_due:
            self._tx_due = True
            if self._loop is not None:
                self._loop.call_soon(self._flush_tx)
            else:
                self._flush_tx()
        return True

    def _flush_tx(self) -> None:
        self._tx_due = False
        pending, self._tx = self._tx, {}
        now = monotonic_s()
        for sid, rows in pending.items():
            seq = self._seq[sid] = self._seq.get(sid, 0) + 1
            self.transport.publish(keys(self.fleet, sid)["tx"],
                                   encode_batch(SETPOINT, shard=sid, seq=seq, sent_s=now, rows=rows))
            self.stats["tx_batches"] += 1
