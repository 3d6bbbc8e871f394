"""The asyncio pump between a fleet's links and its sans-IO protocol.

:class:`FleetPump` only moves bytes and keeps time: each datagram a link receives goes into the
:class:`~.protocol.FleetProtocol`, whose queue of positions is decoded at the end of the
event-loop pass that read them; what the protocol produced comes out (the sessions' replies
sent, finished commands resolving their futures, waiters woken, the tlog and the outputs
written); and its timers run our HEARTBEAT on every link (:mod:`.heartbeats`), command retries,
origin requests and TIMESYNC. :class:`~.fleet.FleetLink` is the facade around it.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..clock import wall_s
from ..errors import LinkError
from .commands import PendingCommand
from .demux import VehicleKey
from .events import CommandFinished
from .heartbeats import GcsHeartbeats
from .interface import Link
from .output_cache import CachedVehicle
from .outputs import MavlinkOutputs
from .params import ParamFinished, ParamOp
from .protocol import FleetProtocol
from .session import VehicleSession
from .tlog import TlogWriter
from .udp import UdpInLink
from .vehicle import FleetVehicle

__all__ = ["FleetPump", "behind_shared_port"]

# Links or sessions served per event-loop pass by FleetPump._timers.
_TIMER_CHUNK = 64


def behind_shared_port(link: Link) -> bool:
    """Whether ``link`` (or the link it wraps) is a shared ``udpin`` port, where a vehicle is
    reached at the peer it sends from rather than at the link's own remote."""
    return isinstance(getattr(link, "inner", link), UdpInLink)


class FleetPump:
    """Moves bytes between ``links`` and ``protocol`` and runs the fleet's timers (see the module).

    Parameters
    ----------
    links : sequence of Link
    protocol : FleetProtocol
    heartbeats : GcsHeartbeats
    clock : callable
        Ground-station time [s] (monotonic).
    heartbeat_period_s, poll_period_s, timesync_period_s : float
        Timers: our HEARTBEAT (per second of the fastest vehicle clock), command retries, clock sync.
    """

    def __init__(self, links: Sequence[Link], protocol: FleetProtocol, heartbeats: GcsHeartbeats, *,
                 clock: Callable[[], float], heartbeat_period_s: float, poll_period_s: float,
                 timesync_period_s: float) -> None:
        self.links = list(links)
        self.protocol = protocol
        self.heartbeats = heartbeats
        self.now = clock
        self.heartbeat_period_s = heartbeat_period_s
        self.poll_period_s = poll_period_s
        self.timesync_period_s = timesync_period_s
        self.link_by_name = {ln.name: ln for ln in self.links}
        self.tlog: TlogWriter | None = None
        #: The MAVLink outputs (``--out``, ``--forward``), while the fleet runs.
        self.outputs: MavlinkOutputs | None = None
        #: The fleet's vehicles (after discovery), woken when their news arrives.
        self.vehicles: list[FleetVehicle] = []
        #: Set when a new vehicle or a duplicate appeared.
        self.found = asyncio.Event()
        self.failure: Exception | None = None  # a receive callback's bug: check_alive raises it
        self._fleet_sessions: set[int] = set()  # id(session) of the fleet's vehicles
        self._waiters: dict[tuple[int, int], asyncio.Future[Any]] = {}
        self._task: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._flush_due = False
        self._sample_waiter: asyncio.Future[None] | None = None

    # ------------------------------------------------------------------ life cycle
    async def start(self, *, tlog: str | None = None, outputs: Sequence[Any] = ()) -> None:
        """Open the links (and the tlog, the outputs: :mod:`.outputs`), take their datagrams,
        start the timers."""
        opened: list[Link] = []
        try:
            for link in self.links:
                await link.open()
                opened.append(link)
            if tlog is not None:
                self.tlog = self.heartbeats.tlog = TlogWriter(tlog)
                self.protocol.record_frames = True
            if outputs:
                self.outputs = MavlinkOutputs(outputs, clock=self.now, vehicles=self.cached_vehicles,
                                              route=self.send_raw, gcs_system=self.protocol.demux.gcs_system,
                                              gcs_component=self.protocol.demux.gcs_component)
                await self.outputs.open()
        except BaseException:
            for link in opened:
                await link.close()
            if self.tlog is not None:
                self.tlog.close()
            raise
        self._loop = asyncio.get_running_loop()
        for link in self.links:
            link.set_receiver(self._receiver(link))
        self._task = asyncio.create_task(self._timers(), name="fleet-timers")

    async def stop(self) -> Exception | None:
        """Stop the timers, close the links, the tlog and the outputs; the timers' crash, if any."""
        crashed: Exception | None = None
        if self._task is not None:
            self._task.cancel()
            result = (await asyncio.gather(self._task, return_exceptions=True))[0]
            if isinstance(result, Exception) and not isinstance(result, asyncio.CancelledError):
                crashed = result
        for link in self.links:
            link.set_receiver(None)
            await link.close()
        for fut in self._waiters.values():
            if not fut.done():
                fut.cancel()
        self._end_of_pass()  # the last pass's frames, into the tlog before it closes
        if self.tlog is not None:
            self.tlog.close()
        if self.outputs is not None:
            await self.outputs.close()
        self._loop = None
        return crashed

    def set_vehicles(self, vehicles: Sequence[FleetVehicle]) -> None:
        """The fleet's vehicles in order (after discovery)."""
        self.vehicles = list(vehicles)
        self._fleet_sessions = {id(v.session) for v in vehicles}

    def check_alive(self) -> None:
        """Raise :class:`LinkError` if receiving or the timers failed (the fleet would fly blind)."""
        if self.failure is not None:
            raise LinkError(f"fleet receive failed: {self.failure!r}") from self.failure
        task = self._task
        if task is not None and task.done() and not task.cancelled() and task.exception() is not None:
            raise LinkError(f"fleet task {task.get_name()!r} died: {task.exception()!r}") from task.exception()

    # ------------------------------------------------------------------ bytes in
    def _receiver(self, link: Link) -> Callable[[bytes, object], None]:
        def receive(data: bytes, peer: object) -> None:
            try:
                self._on_data(link, data, peer)
            except Exception as exc:  # a bug here must not pass silently: state() raises it
                self.failure = exc
        return receive

    def _on_data(self, link: Link, data: bytes, peer: object) -> None:
        """One datagram into the protocol; what it produced out (replies, events, the tlog)."""
        if self.outputs is not None:
            self.outputs.vehicle_data(data)
        if self.protocol.receive_data(link.name, peer, data, self.now()):
            if not self._flush_due:
                # decode the queue at the end of this event-loop pass, after the receive
                # callbacks of the same wake-up (at once without a loop: a test's direct call)
                self._flush_due = True
                if self._loop is not None:
                    self._loop.call_soon(self._end_of_pass)
                else:
                    self._end_of_pass()
            self._wake_sample_waiter()
            return
        self.drain()

    def _end_of_pass(self) -> None:
        self._flush_due = False
        try:
            self.protocol.flush()
            self.drain()
        except Exception as exc:  # as in the receive callback: state() raises it
            self.failure = exc

    def drain(self) -> None:
        """Send what the protocol's sessions queued, resolve commands, wake waiters, log."""
        proto = self.protocol
        if not proto.has_output:
            if proto.fresh_samples:
                self._wake_sample_waiter()
            return
        tlog = self.tlog
        if tlog is not None:
            received = proto.received_frames()
            if received:
                tlog.write_many([f for f, _ in received], self.wall_times(np.array([t for _, t in received])))
        for key, frames in proto.data_to_send():
            link = self.link_by_name[key[0]]
            link.send(b"".join(frames), self._peer_for(key, link))
            if tlog is not None:
                wall = wall_s()
                for f in frames:
                    tlog.write(f, wall)
        for session, ev in proto.next_events():
            if isinstance(ev, CommandFinished | ParamFinished) and session is not None:
                self._finish(session, ev)
        changed = proto.take_changed()
        if changed:
            vehicles = self.vehicles
            for i in changed:
                vehicles[i].mark_changed()
        if proto.take_found():
            self.found.set()
        if proto.fresh_samples:
            self._wake_sample_waiter()

    def _wake_sample_waiter(self) -> None:
        waiter = self._sample_waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    async def wait_samples(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] for a LOCAL_POSITION_NED that no snapshot has taken yet;
        True if there is one (see :meth:`gcs_swarm.link.FleetLink.wait_samples`)."""
        if self.protocol.fresh_samples:
            return True
        if timeout_s <= 0:
            return False
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._sample_waiter = fut
        timer = loop.call_later(timeout_s, _resolve, fut) if math.isfinite(timeout_s) else None
        try:
            await fut
        finally:
            if timer is not None:
                timer.cancel()
            if self._sample_waiter is fut:
                self._sample_waiter = None
        return self.protocol.fresh_samples > 0

    def wall_times(self, gcs_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """UNIX times [s] of ground-station times [s] (for the tlog)."""
        return wall_s() - (self.now() - gcs_s)

    # ------------------------------------------------------------------ bytes out
    def _peer_for(self, key: VehicleKey, link: Link) -> object:
        return self.protocol.demux.peer_of.get(key) if behind_shared_port(link) else None

    def flush(self, session: VehicleSession) -> None:
        """Send what ``session`` queued (a command, a TIMESYNC) to its vehicle."""
        if not session.has_data_to_send:
            return
        frames = session.data_to_send()
        key = self.protocol.demux.key_of(session)
        link = self.link_by_name[key[0]]
        link.send(b"".join(frames), self._peer_for(key, link))
        if self.tlog is not None:
            wall = wall_s()
            for f in frames:
                self.tlog.write(f, wall)

    async def _timers(self) -> None:
        """GCS HEARTBEAT on every link, TIMESYNC to every vehicle, command retries and origin
        requests. A round over a big fleet (1,000 links: ~10 ms) yields to the event loop
        every :data:`_TIMER_CHUNK` links or sessions, so that it never holds up the telemetry
        and the setpoints for long."""
        heartbeats = self.heartbeats
        demux = self.protocol.demux
        next_hb = next_sync = self.now()
        while True:
            now = self.now()
            if now >= next_hb:
                # once per heartbeat_period_s of *vehicle* time: a GCS-loss failsafe timeout
                # (vehicle seconds) must never see a gap the ground station did not make
                period = self.heartbeat_period_s / self.protocol.clock_speed()
                next_hb = now + period
                streaming = heartbeats.start_round(now, period)
                for k, link in enumerate(self.links, 1):
                    if streaming and not behind_shared_port(link):
                        heartbeats.mark_due(link, now)  # sent with the next setpoint
                    else:
                        heartbeats.send(link)
                    if k % _TIMER_CHUNK == 0:
                        await asyncio.sleep(0)
            # no setpoint took them (the stream paused): alone, late by a quarter period
            for k, name in enumerate(heartbeats.take_late(now), 1):
                heartbeats.send(self.link_by_name[name])
                if k % _TIMER_CHUNK == 0:
                    await asyncio.sleep(0)
            do_sync = now >= next_sync
            if do_sync:
                next_sync = now + self.timesync_period_s
                demux.expire(now)  # stray peers' parsers silent too long: freed
            for k, session in enumerate(list(demux.sessions.values()), 1):
                if k % _TIMER_CHUNK == 0:
                    await asyncio.sleep(0)
                    now = self.now()
                if do_sync and id(session) in self._fleet_sessions:
                    session.timesync(self.now())  # stamped when it leaves (a round trip's start)
                for ev in session.poll(now):
                    if isinstance(ev, CommandFinished | ParamFinished):  # parameter tokens are negative
                        self._finish(session, ev)
                self.flush(session)
            await asyncio.sleep(self.poll_period_s)

    # ------------------------------------------------------------------ the outputs' view
    def cached_vehicles(self) -> list[CachedVehicle]:
        """The fleet as the outputs see it: ids and the parameters known (:mod:`.output_cache`)."""
        return [CachedVehicle(v.sysid, v.session.compid, v.session.params.values, v.session.params.bytewise)
                for v in self.vehicles]

    def send_raw(self, sysid: int, frame: bytes) -> int:
        """Send ``frame`` as it is (an ``rw`` output's command, its sender's ids and signature
        kept) to the fleet's vehicles with system id ``sysid``; how many it went to."""
        sent = 0
        for v in self.vehicles:
            if v.sysid == sysid:
                v.link.send(frame, self._peer_for(v.key, v.link))
                if self.tlog is not None:
                    self.tlog.write(frame, wall_s())
                sent += 1
        return sent

    # ------------------------------------------------------------------ commands
    def _finish(self, session: VehicleSession, ev: CommandFinished | ParamFinished) -> None:
        fut = self._waiters.pop((id(session), ev.token), None)
        if fut is not None and not fut.done():
            fut.set_result(ev)

    def register_command(self, vehicle: FleetVehicle, pending: PendingCommand | ParamOp) -> asyncio.Future[Any]:
        """Send a command (or a parameter operation) the vehicle's session queued; the future
        resolves with its :class:`CommandFinished` (:class:`ParamFinished`) when it finishes."""
        session = vehicle.session
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._waiters[(id(session), pending.token)] = fut
        self.flush(session)
        return fut

    def withdraw_command(self, vehicle: FleetVehicle, pending: PendingCommand | ParamOp) -> None:
        """Forget a command registered by :meth:`register_command` whose waiter gave up: the
        session stops resending it (see :meth:`VehicleSession.withdraw`)."""
        self._waiters.pop((id(vehicle.session), pending.token), None)
        vehicle.session.withdraw(pending)


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
