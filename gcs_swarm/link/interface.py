"""The one interface of every link: a thin asyncio transport that only moves bytes.

Every link has the same small interface, :class:`Link`: ``await open()``, ``send(data, peer)``
(never blocks; drops and counts when it cannot send), ``async for data, peer in link`` (or a
receiver callback, :meth:`Link.set_receiver`), and ``await close()``. No MAVLink in here:
parsing lives in the sans-IO sessions. The transports are :mod:`.udp` (UDP out and in, behind
one epoll), :mod:`.stream` (TCP, serial) and :mod:`.lossy` (loss and latency, by wrapping a
link); :func:`~.transports.open_link` opens the one an endpoint names.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator, Callable, Hashable

from ..errors import LinkError

__all__ = ["Link", "Peer", "resolve"]

Peer = Hashable
_QUEUE_MAX = 65536  # datagrams buffered before the oldest are dropped (a stalled consumer)


class Link:
    """Base class: a queue of received ``(bytes, peer)`` fed by a transport.

    Attributes
    ----------
    name : str
        The endpoint string, used in every error and event.
    last_error : str
        The last transport error (connection refused, ...), for discovery's report.
    dropped_tx, dropped_rx : int
        Frames that could not be sent / were dropped because nobody read them.
    """

    #: Whether what arrives comes in datagrams that each end every frame (UDP), or as a byte
    #: stream whose frames may continue in the next chunk (TCP, serial).
    datagrams = True

    def __init__(self, name: str) -> None:
        self.name = name
        self.last_error = ""
        self.dropped_tx = 0
        self.dropped_rx = 0
        self.bytes_tx = 0
        self.bytes_rx = 0
        self._queue: asyncio.Queue[tuple[bytes, Peer] | None] = asyncio.Queue()
        self._closed = False
        self._receiver: Callable[[bytes, Peer], None] | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    async def open(self) -> None:
        """Open the transport (bind, connect); a no-op when open. Raises :class:`LinkError`."""

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        """Send ``data`` to ``peer`` (None: the link's default peer(s))."""
        raise NotImplementedError

    @property
    def peers(self) -> list[Peer]:
        """The peers this link can reach now."""
        return []

    async def close(self) -> None:
        """Close the transport; iteration ends."""
        if not self._closed:
            self._closed = True
            self._queue.put_nowait(None)

    def set_receiver(self, receiver: Callable[[bytes, Peer], None] | None) -> None:
        """Deliver received data by calling ``receiver(data, peer)`` from the event loop
        instead of through the async iterator (saves a task switch per datagram; the fleet
        uses it). The receiver must not block."""
        self._receiver = receiver

    def _received(self, data: bytes, peer: Peer) -> None:
        self.bytes_rx += len(data)
        if self._receiver is not None:
            self._receiver(data, peer)
            return
        if self._queue.qsize() >= _QUEUE_MAX:
            self.dropped_rx += 1
            return
        self._queue.put_nowait((data, peer))

    def __aiter__(self) -> AsyncIterator[tuple[bytes, Peer]]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[tuple[bytes, Peer]]:
        while True:
            item = await self._queue.get()
            if item is None:
                return
            yield item

    async def __aenter__(self) -> Link:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


async def resolve(name: str, host: str, port: int, kind: int) -> None:
    """Raise :class:`LinkError` naming the link if ``host`` does not resolve."""
    try:
        await asyncio.get_running_loop().getaddrinfo(host, port, type=kind)
    except socket.gaierror as exc:
        raise LinkError(f"{name}: unknown host {host!r} ({exc.strerror})") from exc
