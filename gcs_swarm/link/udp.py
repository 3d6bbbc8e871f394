"""UDP links: to one vehicle's port (:class:`UdpLink`) or one port many vehicles push to
(:class:`UdpInLink`), every socket of an event loop behind one epoll (:class:`_DatagramPoller`).
"""

from __future__ import annotations

import asyncio
import contextlib
import select
import socket
from collections import OrderedDict
from typing import Any, ClassVar

from ..errors import LinkError
from .interface import Link, Peer, resolve

__all__ = ["UdpInLink", "UdpLink"]


class _DatagramPoller:
    """Every UDP socket of one event loop behind one epoll: one loop callback per wake-up.

    asyncio's datagram transport costs one selector event, one callback and one ``recvfrom``
    per datagram; with a socket per vehicle a 1,000-vehicle fleet wakes it ~25,000 times a
    second. Here the loop watches only the epoll object (readable when any of its sockets is)
    and :meth:`_ready` drains every ready socket (Python has no ``recvmmsg``). Level-triggered:
    a socket left with data after its batch is reported again on the next pass.
    """

    _by_loop: ClassVar[dict[asyncio.AbstractEventLoop, _DatagramPoller]] = {}

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.links: dict[int, _UdpBase] = {}
        self.epoll = select.epoll() if hasattr(select, "epoll") else None
        if self.epoll is not None:
            loop.add_reader(self.epoll.fileno(), self._ready)

    @classmethod
    def of(cls, loop: asyncio.AbstractEventLoop) -> _DatagramPoller:
        poller = cls._by_loop.get(loop)
        if poller is None:
            poller = cls._by_loop[loop] = cls(loop)
        return poller

    def register(self, fd: int, link: _UdpBase) -> None:
        self.links[fd] = link
        if self.epoll is not None:
            self.epoll.register(fd, select.EPOLLIN)
        else:  # pragma: no cover - not Linux: one reader per socket (still drains in batches)
            self.loop.add_reader(fd, link._drain)

    def unregister(self, fd: int) -> None:
        if self.links.pop(fd, None) is None:
            return
        if self.epoll is not None:
            with contextlib.suppress(OSError, ValueError):
                self.epoll.unregister(fd)
        else:  # pragma: no cover
            self.loop.remove_reader(fd)
        if not self.links:
            if self.epoll is not None:
                with contextlib.suppress(Exception):
                    self.loop.remove_reader(self.epoll.fileno())
                self.epoll.close()
            self._by_loop.pop(self.loop, None)

    def _ready(self) -> None:
        assert self.epoll is not None
        links = self.links
        # At most _POLL_BATCH sockets per wake-up: epoll is level-triggered, so the rest are
        # reported on the next pass of the event loop, after the tasks this batch woke (the
        # setpoint loop). Reading a whole fleet's burst at once (1,000 sockets, ~20 ms) made
        # the first sample of the burst wait for the last; 32 sockets are ~1 ms of work.
        for fd, _ in self.epoll.poll(0, _POLL_BATCH):
            link = links.get(fd)
            if link is not None:
                link._drain()


# Ready sockets read per wake-up of the event loop (see _DatagramPoller._ready); chosen on
# benchmarks/closed_loop.py at 1,000 UAVs (the figures per value: benchmarks/README.md).
_POLL_BATCH = 32

# Datagrams read from one socket per wake-up. A one-vehicle socket gets ~1 datagram per
# wake-up, and a second ``recvfrom`` that raises BlockingIOError costs more than the read
# itself (measured: benchmarks/link_receive.py), so read one: level-triggered epoll reports a
# socket that still holds data again on the next pass. A shared port (UdpInLink) drains more.
_RECV_BATCH = 1
_RECV_BATCH_SHARED = 64


class _UdpBase(Link):
    _recv_batch = _RECV_BATCH

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self._sock: socket.socket | None = None
        self._poller: _DatagramPoller | None = None

    def _open_socket(self, bind: tuple[str, int], what: str) -> None:
        family = socket.AF_INET6 if ":" in bind[0] else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            with contextlib.suppress(OSError):  # room for a whole fleet's burst of telemetry
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(bind)
        except OSError as exc:
            sock.close()
            raise LinkError(f"{self.name}: {what}: {exc}") from exc
        self._sock = sock
        self._poller = _DatagramPoller.of(asyncio.get_running_loop())
        self._poller.register(sock.fileno(), self)

    def _drain(self) -> None:
        sock = self._sock
        if sock is None:
            return
        for _ in range(self._recv_batch):
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                # ICMP port unreachable on loopback while a vehicle is not up yet: not fatal.
                self.last_error = f"{type(exc).__name__}: {exc}"
                continue
            self._on_datagram(data, (addr[0], addr[1]))

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        self._received(data, addr)

    def _sendto(self, data: bytes, addr: Any) -> None:
        if self._sock is None:
            self.dropped_tx += 1
            return
        try:
            self._sock.sendto(data, addr)
        except (BlockingIOError, InterruptedError):
            self.dropped_tx += 1  # socket buffer full: UDP drops rather than blocks the loop
            return
        except OSError as exc:
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.dropped_tx += 1
            return
        self.bytes_tx += len(data)

    @property
    def local_address(self) -> tuple[str, int]:
        """The (host, port) this link's socket is bound to."""
        if self._sock is None:
            raise LinkError(f"{self.name}: not open")
        return self._sock.getsockname()[:2]

    async def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            if self._poller is not None:
                self._poller.unregister(sock.fileno())
            sock.close()
        await super().close()


class UdpLink(_UdpBase):
    """One vehicle per UDP port: we send first (from an ephemeral port) and it answers us.

    ``peers`` is the vehicle's address; replies from any address are accepted (an autopilot
    may answer from another port than it listens on).
    """

    def __init__(self, host: str, port: int, *, name: str | None = None) -> None:
        super().__init__(name or f"udp://{host}:{port}")
        self.remote = (host, port)

    async def open(self) -> None:
        if self._sock is not None:
            return
        await resolve(self.name, *self.remote, socket.SOCK_DGRAM)  # an unknown host fails now
        bind = "127.0.0.1" if self.remote[0] in ("127.0.0.1", "localhost") else "0.0.0.0"
        self._open_socket((bind, 0), "cannot open UDP socket")

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        self._sendto(data, peer or self.remote)

    @property
    def peers(self) -> list[Peer]:
        return [self.remote]


class UdpInLink(_UdpBase):
    """A listening UDP port many vehicles push to (``--serial0 udpclient:HOST:PORT``).

    Peers are learned from what arrives; ``send(data)`` without a peer goes to all of them.
    They are the ``max_peers`` heard from most recently (anyone can send from any source
    port: without a bound, 20,000 spoofed sources would each get every broadcast HEARTBEAT);
    ``peers_forgotten`` counts those dropped from the list.
    """

    _recv_batch = _RECV_BATCH_SHARED

    def __init__(self, host: str, port: int, *, name: str | None = None, max_peers: int = 1024) -> None:
        super().__init__(name or f"udpin://{host}:{port}")
        if max_peers < 1:
            raise LinkError(f"{self.name}: max_peers must be >= 1, got {max_peers!r}")
        self.bind = (host, port)
        self.max_peers = max_peers
        self.peers_forgotten = 0
        self._peers: OrderedDict[Peer, None] = OrderedDict()

    async def open(self) -> None:
        if self._sock is not None:
            return  # already open (a caller may bind port 0 first to learn the port)
        self._open_socket(self.bind, "cannot listen")

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        peers = self._peers
        if addr in peers:
            peers.move_to_end(addr)
        else:
            peers[addr] = None
            if len(peers) > self.max_peers:
                peers.popitem(last=False)  # the one silent longest
                self.peers_forgotten += 1
        self._received(data, addr)

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        if peer is not None:
            self._sendto(data, peer)
            return
        if not self._peers:
            self.dropped_tx += 1
        for p in self._peers:
            self._sendto(data, p)

    @property
    def peers(self) -> list[Peer]:
        return list(self._peers)
