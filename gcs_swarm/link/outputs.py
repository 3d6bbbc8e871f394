"""MAVLink outputs (``--out``): other ground stations watch the fleet through the ground station.

    outputs = MavlinkOutputs([parse_output("udp:127.0.0.1:14550")], clock=monotonic_s,
                             vehicles=pump.cached_vehicles, route=pump.send_raw)
    await outputs.open()
    outputs.vehicle_data(datagram)      # every datagram the fleet sent, as received
    await outputs.close()

The asyncio side only: one UDP socket per output (:class:`MavlinkOutput`), each datagram the
fleet sends cut into frames once (:func:`~.output_cache.split_frames`) and remembered
(:class:`~.output_cache.FrameCache`), then given to each output's sans-IO
:class:`~.output_session.OutputSession`, which decides what goes out and how the observer is
answered. ``--forward HOST:PORT`` is a read-only output (``udp:HOST:PORT``), the one route.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from ..errors import LinkError
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from .output_cache import CachedVehicle, FrameCache, split_frames
from .output_session import OutputCounters, OutputSession
from .output_spec import OutputSpec, parse_output

__all__ = ["MavlinkOutput", "MavlinkOutputs", "parse_output"]


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, output: MavlinkOutput) -> None:
        self.output = output

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.output._received(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable: nobody listens yet
        self.output.send_errors += 1


class MavlinkOutput:
    """One output's socket around its :class:`OutputSession`.

    ``udpout`` (``udp:``) sends to its address from a port of its own and takes answers from
    that address; ``udpin`` listens on its address and sends to the last peer that spoke (nothing
    before one has).
    """

    def __init__(self, spec: OutputSpec, session: OutputSession, *, clock: Callable[[], float],
                 route: Callable[[int, bytes], int]) -> None:
        self.spec = spec
        self.session = session
        self.now = clock
        self.route = route
        self.peer: tuple[Any, ...] | None = None
        self.send_errors = 0
        #: Told ``(output, name, source system)`` the first time each kind of command is refused.
        self.on_refused: Callable[[MavlinkOutput, str, int], None] | None = None
        self._transport: asyncio.DatagramTransport | None = None

    @property
    def counters(self) -> OutputCounters:
        return self.session.counters

    @property
    def frames(self) -> int:
        """Datagrams sent to the observer so far (``--forward``'s count)."""
        return self.session.counters.frames

    @property
    def local_address(self) -> tuple[str, int]:
        if self._transport is None:
            raise LinkError(f"MAVLink output {self.spec}: not open")
        addr = self._transport.get_extra_info("sockname")
        return addr[0], addr[1]

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        spec = self.spec
        try:
            infos = await loop.getaddrinfo(spec.host, spec.port, type=socket.SOCK_DGRAM)
            family, _, _, _, sockaddr = infos[0]
            address = (str(sockaddr[0]), int(sockaddr[1]))
            if spec.mode == "udpin":
                transport, _ = await loop.create_datagram_endpoint(lambda: _Datagrams(self), local_addr=address)
            else:
                local = ("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0)
                transport, _ = await loop.create_datagram_endpoint(lambda: _Datagrams(self), local_addr=local)
                self.peer = address
        except OSError as exc:
            raise LinkError(f"MAVLink output {spec}: cannot open: {exc}") from exc
        self._transport = transport

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def send(self, data: bytes) -> None:
        transport, peer = self._transport, self.peer
        if transport is None or peer is None:
            return
        try:
            transport.sendto(data, peer)
            self.session.counters.frames += 1
        except OSError:  # a buffer full: an output must never stop the fleet
            self.send_errors += 1

    def _received(self, data: bytes, addr: Any) -> None:
        if self.spec.mode == "udpin":
            self.peer = addr
        elif self.peer is None or tuple(addr[:2]) != tuple(self.peer[:2]):
            return  # udpout answers come from the address we send to
        refused = self.session.counters.refused
        known = len(refused)
        replies, routes = self.session.receive_data(data, self.now())
        if len(refused) > known and self.on_refused is not None:
            source = data[5] if data[:1] == b"\xfd" else data[3] if len(data) > 3 else 0
            for name in list(refused)[known:]:
                self.on_refused(self, name, source)
        for frame in replies:
            self.send(frame)
        for sysid, frame in routes:
            self.route(sysid, frame)


class MavlinkOutputs:
    """Every output of a fleet, fed with the fleet's datagrams (see the module).

    Parameters
    ----------
    specs : iterable of OutputSpec or str
        The outputs (strings are parsed by :func:`~.output_spec.parse_output`).
    clock : callable
        Ground-station time [s] (monotonic): the rate limits' time.
    vehicles : callable () -> sequence of CachedVehicle
        The fleet as known now (ids and parameters), for the answers.
    route : callable (sysid, frame) -> int
        Sends a frame from an ``rw`` output on to vehicle ``sysid``, as it is; how many got it.
    """

    def __init__(self, specs: Iterable[OutputSpec | str], *, clock: Callable[[], float],
                 vehicles: Callable[[], Sequence[CachedVehicle]], route: Callable[[int, bytes], int],
                 gcs_system: int = GCS_SYSTEM_ID, gcs_component: int = GCS_COMPONENT_ID) -> None:
        self.cache = FrameCache()
        self.now = clock
        self.outputs: list[MavlinkOutput] = []
        for spec in specs:
            spec = parse_output(spec) if isinstance(spec, str) else spec
            session = OutputSession(spec, vehicles=vehicles, cache=self.cache, gcs_system=gcs_system,
                                    gcs_component=gcs_component)
            self.outputs.append(MavlinkOutput(spec, session, clock=clock, route=route))

    def notify_refused(self, callback: Callable[[MavlinkOutput, str, int], None] | None) -> None:
        """Call ``callback(output, name, source system)`` the first time each output refuses a
        kind of command (the operator's message: someone tried to fly the fleet from there)."""
        for out in self.outputs:
            out.on_refused = callback

    async def open(self) -> None:
        opened: list[MavlinkOutput] = []
        try:
            for out in self.outputs:
                await out.open()
                opened.append(out)
        except BaseException:
            for out in opened:
                out.close()
            raise

    async def close(self) -> None:
        for out in self.outputs:
            out.close()
        await asyncio.sleep(0)  # the transports' close callbacks

    def vehicle_data(self, data: bytes) -> None:
        """One datagram the fleet sent, as received: remembered, and out to every output."""
        frames = split_frames(data)
        self.cache.take(frames)
        now = self.now()
        for out in self.outputs:
            kept = out.session.outgoing(frames, data, now)
            if kept is not None:
                out.send(kept)

    def as_dicts(self) -> list[dict[str, Any]]:
        """Each output's counters, named (the summary's ``live.outputs``)."""
        return [{"out": str(o.spec), "rw": o.spec.rw} | o.counters.as_dict()
                | {"send_errors": o.send_errors} for o in self.outputs]

    def brief(self) -> str:
        """``out 2 (3 refused)``: for the end-of-flight line ('' without outputs)."""
        if not self.outputs:
            return ""
        refused = sum(o.counters.refused_total for o in self.outputs)
        return f"{len(self.outputs)} output(s), {refused} command(s) refused"

