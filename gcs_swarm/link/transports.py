"""Links: thin asyncio transports that only move bytes.

Every link has the same small interface, :class:`Link`: ``await open()``, ``send(data, peer)``
(never blocks; drops and counts when it cannot send), ``async for data, peer in link``, and
``await close()``. No MAVLink in here: parsing lives in the sans-IO sessions.

Faults are injected by wrapping a link (:class:`LossyLink`), not by ``if`` inside one.

Over 500 lines because it holds all four transports (UDP out, UDP in, TCP, serial), the shared
epoll poller and the lossy wrapper: one interface, read side by side.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import select
import socket
from collections import OrderedDict
from collections.abc import AsyncIterator, Callable, Hashable
from typing import Any, ClassVar

from ..errors import LinkError
from .endpoints import Endpoint

__all__ = ["Link", "LossyLink", "SerialLink", "TcpLink", "UdpInLink", "UdpLink", "open_link"]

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
        await _resolve(self.name, *self.remote, socket.SOCK_DGRAM)  # an unknown host fails now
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


class _StreamLink(Link):
    """A byte stream with one peer (TCP, serial): ``peer`` is the endpoint itself."""

    datagrams = False

    @property
    def peers(self) -> list[Peer]:
        return [self.name]


class TcpLink(_StreamLink):
    """TCP client with reconnect (ArduPilot SITL listens on 5760 + 10 * instance).

    ``open()`` makes the first connection: an unknown host or a refused connection (nobody
    listens there) raises :class:`LinkError` at once, naming the endpoint; a connection that
    gets no answer within ``connect_timeout_s`` is retried in the background, as is any lost
    later, every ``reconnect_s`` (discovery reports ``last_error`` if it never comes).
    """

    def __init__(self, host: str, port: int, *, reconnect_s: float = 1.0, connect_timeout_s: float = 3.0,
                 name: str | None = None) -> None:
        super().__init__(name or f"tcp://{host}:{port}")
        self.address = (host, port)
        self.reconnect_s = reconnect_s
        self.connect_timeout_s = connect_timeout_s
        self.connections = 0
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self.connected = asyncio.Event()

    async def open(self) -> None:
        if self._task is not None:
            return
        await _resolve(self.name, *self.address, socket.SOCK_STREAM)
        first: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None
        try:
            first = await asyncio.wait_for(asyncio.open_connection(*self.address), self.connect_timeout_s)
        except TimeoutError:
            self.last_error = f"connect: no answer within {self.connect_timeout_s:g} s"  # retried below
        except OSError as exc:
            why = os.strerror(exc.errno) if exc.errno else str(exc)  # "Connection refused"
            raise LinkError(f"{self.name}: cannot connect: {why}; is the vehicle (or SITL) "
                            "up and listening on that port?") from exc
        self._task = asyncio.create_task(self._run(first), name=f"tcp-link {self.name}")

    async def _run(self, first: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None) -> None:
        while not self._closed:
            if first is not None:
                (reader, writer), first = first, None
            else:
                try:
                    reader, writer = await asyncio.open_connection(*self.address)
                except OSError as exc:
                    self.last_error = f"connect failed: {exc}"
                    await asyncio.sleep(self.reconnect_s)
                    continue
            self._writer = writer
            self.connections += 1
            self.connected.set()
            try:
                while True:
                    data = await reader.read(65536)
                    if not data:
                        self.last_error = "connection closed by peer"
                        break
                    self._received(data, self.name)
            except OSError as exc:
                self.last_error = f"connection lost: {exc}"
            finally:
                self._writer = None
                self.connected.clear()
                writer.close()
                with contextlib.suppress(Exception):
                    await writer.wait_closed()
            if not self._closed:
                await asyncio.sleep(self.reconnect_s)

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        w = self._writer
        if w is None or w.is_closing():
            self.dropped_tx += 1
            return
        w.write(data)
        self.bytes_tx += len(data)

    async def close(self) -> None:
        self._closed = True
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        await super().close()


class SerialLink(_StreamLink):
    """A serial port (telemetry radio, USB) through pyserial, read via the event loop.

    Writes that the port cannot take at once are buffered and finished when it is writable;
    past ``max_buffer`` bytes new frames are dropped (a radio slower than the traffic).
    """

    def __init__(self, device: str, baud: int, *, max_buffer: int = 65536, name: str | None = None) -> None:
        super().__init__(name or f"serial://{device}:{baud}")
        self.device = device
        self.baud = baud
        self.max_buffer = max_buffer
        self._port: Any = None
        self._fd = -1
        self._pending = bytearray()

    async def open(self) -> None:
        if self._fd >= 0:
            return
        try:
            import serial  # pyserial: the extra "serial" of gcs-swarm
        except ImportError as exc:
            raise LinkError(f"{self.name}: serial links need pyserial (pip install 'gcs-swarm[serial]')") from exc
        try:
            self._port = serial.Serial(self.device, self.baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"{self.name}: cannot open serial port: {exc}") from exc
        self._fd = self._port.fileno()
        os.set_blocking(self._fd, False)
        asyncio.get_running_loop().add_reader(self._fd, self._on_readable)

    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, 65536)
        except BlockingIOError:
            return
        except OSError as exc:
            self.last_error = f"read failed: {exc}"
            asyncio.get_running_loop().remove_reader(self._fd)
            return
        if data:
            self._received(data, self.name)

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        if self._fd < 0:
            self.dropped_tx += 1
            return
        if self._pending:
            if len(self._pending) + len(data) > self.max_buffer:
                self.dropped_tx += 1
                return
            self._pending += data
            return
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self.last_error = f"write failed: {exc}"
            self.dropped_tx += 1
            return
        self.bytes_tx += n
        if n < len(data):
            self._pending += data[n:]
            asyncio.get_running_loop().add_writer(self._fd, self._on_writable)

    def _on_writable(self) -> None:
        try:
            n = os.write(self._fd, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            self.last_error = f"write failed: {exc}"
            n = len(self._pending)
        self.bytes_tx += n
        del self._pending[:n]
        if not self._pending:
            asyncio.get_running_loop().remove_writer(self._fd)

    async def close(self) -> None:
        if self._fd >= 0:
            loop = asyncio.get_running_loop()
            loop.remove_reader(self._fd)
            loop.remove_writer(self._fd)
            self._fd = -1
            self._port.close()
        await super().close()


class LossyLink(Link):
    """Wrap a link to lose and delay traffic, for tests (both directions, seeded).

    Parameters
    ----------
    inner : Link
        The real link.
    loss : float
        Probability [0, 1] that a frame (either direction) is dropped.
    latency_s : float
        Added one-way delay [s].
    seed : int
        Seed of the loss pattern, so a failing test fails the same way again.
    """

    def __init__(self, inner: Link, *, loss: float = 0.0, latency_s: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"LossyLink: loss must be within [0, 1], got {loss}")
        if latency_s < 0:
            raise ValueError(f"LossyLink: latency_s must be >= 0, got {latency_s}")
        super().__init__(inner.name)
        self.inner = inner
        self.datagrams = inner.datagrams
        self.loss = loss
        self.latency_s = latency_s
        self.lost_tx = 0
        self.lost_rx = 0
        self._rng = random.Random(seed)
        self._pump: asyncio.Task[None] | None = None

    async def open(self) -> None:
        if self._pump is not None:
            return
        await self.inner.open()
        self._pump = asyncio.create_task(self._pump_rx(), name=f"lossy-link {self.name}")

    async def _pump_rx(self) -> None:
        loop = asyncio.get_running_loop()
        async for data, peer in self.inner:
            if self._rng.random() < self.loss:
                self.lost_rx += 1
                continue
            if self.latency_s > 0:
                loop.call_later(self.latency_s, self._received, data, peer)
            else:
                self._received(data, peer)

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        if self._rng.random() < self.loss:
            self.lost_tx += 1
            return
        if self.latency_s > 0:
            asyncio.get_running_loop().call_later(self.latency_s, self.inner.send, data, peer)
        else:
            self.inner.send(data, peer)

    @property
    def peers(self) -> list[Peer]:
        return self.inner.peers

    async def close(self) -> None:
        await self.inner.close()
        if self._pump is not None:
            self._pump.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pump
        await super().close()


async def _resolve(name: str, host: str, port: int, kind: int) -> None:
    """Raise :class:`LinkError` naming the link if ``host`` does not resolve."""
    try:
        await asyncio.get_running_loop().getaddrinfo(host, port, type=kind)
    except socket.gaierror as exc:
        raise LinkError(f"{name}: unknown host {host!r} ({exc.strerror})") from exc


def open_link(endpoint: Endpoint) -> Link:
    """The (unopened) :class:`Link` for an endpoint."""
    if endpoint.scheme == "udp":
        return UdpLink(endpoint.host, endpoint.port, name=str(endpoint))
    if endpoint.scheme == "udpin":
        return UdpInLink(endpoint.host, endpoint.port, name=str(endpoint))
    if endpoint.scheme == "tcp":
        return TcpLink(endpoint.host, endpoint.port, name=str(endpoint))
    if endpoint.scheme == "serial":
        return SerialLink(endpoint.device, endpoint.baud, name=str(endpoint))
    raise LinkError(f"{endpoint}: no transport for scheme {endpoint.scheme!r}")
