"""The transport between link shards and the controller: one small interface, Eclipse Zenoh under it.

:class:`ShardTransport` is all the shards and the controller use (publish bytes on a key,
subscribe to a key, say "I am alive", watch who is alive), so another engine (NATS, the fallback
the research named) replaces :class:`ZenohTransport` without touching them. Callbacks may run on
the engine's own threads: the asyncio side hands them to its loop
(``loop.call_soon_threadsafe``).

Zenoh as configured here (:func:`zenoh_config`): peer-to-peer on one machine (the controller
listens on a loopback TCP port, the shards connect to it, no multicast scouting, so two ground
stations on one host never see each other), a router across machines (``zenohd``, or
``gcs-swarm shard --zenoh tcp/HOST:PORT`` straight to the controller's listening port). Every
publication is *express* (sent at once, not batched by Zenoh) and *dropped on congestion*
(a late setpoint is worth nothing; the sessions retry what must arrive: commands). Liveliness
tokens tell the controller that a shard died: a killed process drops its TCP session at once; a
hung one misses its lease (:data:`LEASE_MS`).
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from ..errors import LinkError

__all__ = ["LEASE_MS", "ShardTransport", "ZenohTransport", "free_tcp_port", "zenoh_config"]

#: Zenoh session lease [ms]: a peer silent this long (a hung process, a cut cable) is gone, its
#: liveliness tokens with it (the keep-alive goes 4 times per lease).
LEASE_MS = 1000


class ShardTransport(Protocol):
    """What the shards and the controller need of a message engine."""

    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on ``key`` now (never blocks; dropped when the network is congested)."""

    def subscribe(self, key: str, callback: Callable[[str, bytes], object]) -> None:
        """Call ``callback(key, payload)`` for each publication on ``key`` (may end in ``/**``),
        possibly from another thread."""

    def declare_alive(self, key: str) -> None:
        """Say that this process is alive under ``key`` until it closes (or dies)."""

    def watch_alive(self, pattern: str, callback: Callable[[str, bool], object]) -> None:
        """Call ``callback(key, alive)`` when a key under ``pattern`` appears or goes (those
        alive already: at once), possibly from another thread."""

    def close(self) -> None:
        """Leave: this process's alive keys go."""


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (for the controller's Zenoh listener)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def zenoh_config(*, mode: str = "peer", connect: Sequence[str] = (), listen: Sequence[str] = ()) -> Any:
    """A Zenoh configuration: ``mode`` ``peer``, ``client`` or ``router``; endpoints like
    ``tcp/127.0.0.1:7447``; no multicast scouting; the lease :data:`LEASE_MS`."""
    import zenoh

    for ep in [*connect, *listen]:
        proto, _, rest = ep.partition("/")
        if proto not in ("tcp", "udp", "tls", "quic") or ":" not in rest:
            raise LinkError(f"zenoh endpoint {ep!r}: expected PROTO/HOST:PORT, e.g. tcp/192.168.1.10:7447")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        # keep trying: a shard may start before the controller, a router may restart
        conf.insert_json5("connect/timeout_ms", "-1")
        # ... and soon: a shard waiting for its controller (or a router back) joins within 0.5 s
        conf.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}')
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


class ZenohTransport:
    """:class:`ShardTransport` over an Eclipse Zenoh session (see the module)."""

    def __init__(self, *, mode: str = "peer", connect: Sequence[str] = (), listen: Sequence[str] = ()) -> None:
        import zenoh

        self._zenoh = zenoh
        conf = zenoh_config(mode=mode, connect=connect, listen=listen)
        try:
            self.session = zenoh.open(conf)
        except Exception as exc:  # zenoh.ZError: a port taken, an endpoint that does not parse
            raise LinkError(f"zenoh: cannot open a {mode} session (connect {list(connect)}, listen "
                            f"{list(listen)}): {exc}") from None
        self._publishers: dict[str, Any] = {}
        self._keep: list[Any] = []  # subscribers and tokens live as long as we hold them
        self._lock = threading.Lock()
        self._closed = False

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            z = self._zenoh
            pub = self.session.declare_publisher(key, congestion_control=z.CongestionControl.DROP,
                                                 express=True, priority=z.Priority.REAL_TIME)
            self._publishers[key] = pub
        pub.put(payload)

    def subscribe(self, key: str, callback: Callable[[str, bytes], object]) -> None:
        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())
        self._keep.append(self.session.declare_subscriber(key, on_sample))

    def declare_alive(self, key: str) -> None:
        self._keep.append(self.session.liveliness().declare_token(key))

    def watch_alive(self, pattern: str, callback: Callable[[str, bool], object]) -> None:
        put = self._zenoh.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.kind == put)
        self._keep.append(self.session.liveliness().declare_subscriber(pattern, on_sample, history=True))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for obj in [*self._publishers.values(), *reversed(self._keep)]:
            with contextlib.suppress(Exception):  # already gone with its session
                obj.undeclare()
        self._publishers.clear()
        self._keep.clear()
        self.session.close()
