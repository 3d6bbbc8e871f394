"""Byte-stream links: TCP to a vehicle or a SITL (:class:`TcpLink`, reconnecting) and a serial
port (:class:`SerialLink`, pyserial). A frame may continue in the next chunk (``datagrams`` is
False), which the fleet protocol's parsers allow for.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
from typing import Any

from ..errors import LinkError
from .interface import Link, Peer, resolve

__all__ = ["SerialLink", "TcpLink"]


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
        await resolve(self.name, *self.address, socket.SOCK_STREAM)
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
