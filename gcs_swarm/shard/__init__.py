"""Link shards: the fleet's links in several processes (or machines), one controller over them.

A shard (:class:`LinkShard`, ``gcs-swarm shard``) owns a slice of the links and moves their
bytes in batches (:mod:`.batch`, NumPy structured arrays); the controller's :class:`ShardHub`
shows every shard's links to the fleet as :class:`RemoteLink` s, so the ground station above
them (sessions, the controller, mission, web view, MQTT, flight log, takeover) is the one that
flies links in its own process. The transport is one small interface (:class:`ShardTransport`),
Eclipse Zenoh under it (:class:`ZenohTransport`). :class:`LocalShards` starts K shards on this
machine (``demo`` / ``fly --shards K``).
"""

from .batch import Batch, BatchError, decode_batch, encode_batch, merge_batches, newest_setpoints
from .hub import RemoteLink, RemotePeer, ShardHub
from .local import LocalShards, split_endpoints
from .transport import ShardTransport, ZenohTransport
from .worker import LinkShard

__all__ = ["Batch", "BatchError", "LinkShard", "LocalShards", "RemoteLink", "RemotePeer", "ShardHub",
           "ShardTransport", "ZenohTransport", "decode_batch", "encode_batch", "merge_batches",
           "newest_setpoints", "split_endpoints"]
