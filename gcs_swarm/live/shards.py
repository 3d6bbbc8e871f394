"""The live runner over link shards (``demo`` / ``fly --shards K``): what it starts and reports.

:func:`local_links` starts K shards over the endpoints (:class:`~gcs_swarm.shard.LocalShards`)
or none (K = 0: the links in this process, as ever) and gives the runner its ``connect``;
:func:`report_lost_shards` makes a shard's loss an event of the flight (``shard_lost``: the
status line, the flight log's events, MQTT, the web view), once its runner exists.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator, Sequence
from typing import Any

from ..shard import LocalShards, ShardHub, ZenohTransport

__all__ = ["local_links", "remote_links", "report_lost_shards"]


@contextlib.asynccontextmanager
async def local_links(endpoints: Sequence[str], shards: int) -> AsyncIterator[tuple[list[Any], LocalShards | None]]:
    """``(connect, shards)``: the endpoints themselves with ``shards == 0``, else the links of
    ``shards`` local shard processes over them (stopped when the block ends)."""
    if shards <= 0:
        yield list(endpoints), None
        return
    async with LocalShards(endpoints, shards=shards) as local:
        yield list(local.links), local


class _Remote:
    """Remote shards as :func:`report_lost_shards` sees local ones (their hub)."""

    def __init__(self, hub: ShardHub) -> None:
        self.hub = hub
        self.links = list(hub.links)
        self.procs: list[Any] = []


@contextlib.asynccontextmanager
async def remote_links(*, fleet: str, shards: int, listen: Sequence[str] = (), connect: Sequence[str] = (),
                       timeout_s: float = 60.0) -> AsyncIterator[tuple[list[Any], Any]]:
    """``(connect, shards)`` of ``shards`` shards started elsewhere (``gcs-swarm shard --fleet
    FLEET``), reached on the Zenoh endpoints ``listen`` (ours) or ``connect`` (a router's)."""
    transport = ZenohTransport(listen=listen, connect=connect)
    try:
        async with ShardHub(transport, fleet=fleet, shards=shards) as hub:
            links = await hub.wait_shards(timeout_s)
            yield links, _Remote(hub)
    finally:
        transport.close()


def report_lost_shards(runner: Any, local: Any) -> None:
    """Tell ``runner``'s flight when one of ``local``'s shards dies (a no-op without shards)."""
    if local is None or local.hub is None:
        return

    def lost(shard: int, links: list[str]) -> None:
        runner._emit("shard_lost", shard=shard, links=len(links),
                     note="its vehicles fly their GCS-loss failsafe; the rest fly on")
    local.hub.on_lost = lost
    runner.shards = local
