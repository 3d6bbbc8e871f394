"""The asyncio facade the fly loop uses: a fleet of vehicles over any mix of links.

    async with FleetLink.connect(["udp://127.0.0.1:14540-14544"], expected=5) as fleet:
        vehicles = await fleet.discover(timeout_s=30)
        await fleet.request_telemetry(rate_hz=20)
        await fleet.wait_ready(timeout_s=60)           # origins and positions known
        for v in vehicles:
            await v.set_mode("GUIDED")                 # confirmed in HEARTBEAT
            await v.arm()                              # retried while "Need Position Estimate"
            await v.takeoff(10.0)
        async for state in fleet.telemetry():          # arrays in the common NED frame
            fleet.send_accel_setpoints(accel_ned_mps2) # (N, 3), one batch

The protocol work is done by the sans-IO :class:`~.protocol.FleetProtocol` (and the
:class:`VehicleSession` s under it); this module only moves bytes between it and the links,
runs the timers (GCS heartbeat, command retries, TIMESYNC), turns :class:`CommandFinished`
events into awaitables that raise :class:`CommandError`, and writes the tlog and the mirror.
(Over 500 lines: the facade's public methods with their docstrings; the protocol is
``protocol.py``, one vehicle's commands ``vehicle.py``.)
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ControllerError, DiscoveryError, LinkError
from ..wire import FRAME_LEN, AccelSetpointBatch
from ..wire.hot import SET_POSITION_TARGET_LOCAL_NED
from ..wire.signing import all_keys, fixed_signer, sign_rows, sign_unsigned
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, PeerCodec, mavlink2
from .commands import PendingCommand
from .demux import Demux, VehicleKey
from .discovery import (
    check_discovery,
    check_keys,
    check_signed,
    discovery_complete,
    fleet_order,
    normalise_expected,
)
from .endpoints import parse_endpoints
from .events import CommandFinished, Event
from .frames import CommonFrame
from .ordering import GateLimits
from .params import ParamFinished, ParamOp
from .protocol import FleetProtocol, FleetTelemetry
from .session import VehicleSession, gcs_heartbeat
from .signing import LinkSigning, SigningMode
from .tlog import TlogWriter, TrafficMirror
from .together import all_or_cancel
from .transports import Link, UdpInLink, open_link
from .vehicle import FleetVehicle

__all__ = ["FleetLink", "FleetTelemetry", "FleetVehicle"]

# Links or sessions served per event-loop pass by FleetLink._timers.
_TIMER_CHUNK = 64

class FleetLink:
    """Ground-station side of a fleet: links, timers, commands. Use as an async context manager.

    Received LOCAL_POSITION_NED frames of known vehicles (the bulk of a fleet's downlink) are
    decoded together at the end of the event-loop pass that read them (see
    :class:`~.protocol.FleetProtocol`): until then a session's ``local_position``, its codec's
    counters and the tlog lag by that one pass (each vehicle's own order is kept).
    :meth:`state` and :meth:`wait_ready` take everything received so far.

    Parameters
    ----------
    links : list of Link
        Unopened links (see :meth:`connect` to build them from endpoint strings).
    expected : int or list of int, optional
        How many vehicles, or which system ids, :meth:`discover` must find.
    origin : (lat_deg, lon_deg, alt_m), optional
        The common NED frame's origin; default vehicle 0's (the leader's) GPS_GLOBAL_ORIGIN.
    tlog : str or Path, optional
        Write every frame, both directions, to this .tlog.
    forward : str, optional
        ``HOST:PORT``: mirror all vehicle traffic to another GCS over UDP.
    clock : callable
        Ground-station time [s] (monotonic).
    heartbeat_period_s, poll_period_s, timesync_period_s : float
        Timers: our HEARTBEAT, command retries, clock sync.
    command_timeout_s, command_attempts, command_backoff : float, int, float
        First ACK timeout, tries before ``"TIMEOUT"``, and the growth of the timeout per retry
        (defaults: 1 s, 3 tries, x2: a command fails after 7 s of silence).
    gate : GateLimits, optional
        What a vehicle's LOCAL_POSITION_NED may move from its last one (:mod:`.ordering`; the
        fly loop passes the mission's ``max_speed_mps``); default: the order only. Samples
        dropped or flagged are counted per vehicle (:attr:`FleetTelemetry.stale_dropped`,
        :attr:`FleetTelemetry.position_jumps`).
    signing : LinkSigning, optional
        MAVLink 2 signing (:mod:`.signing`): everything we send to a vehicle with a key is
        signed with it (commands, setpoints, HEARTBEAT), and its frames are checked; refusals
        are counted per system id (:meth:`signature_failures`). With mode ``require``,
        :meth:`discover` refuses a vehicle that does not sign, naming it.
    """

    def __init__(self, links: Sequence[Link], *, expected: int | Iterable[int] | None = None,
                 origin: tuple[float, float, float] | None = None, tlog: str | None = None,
                 forward: str | None = None, clock: Callable[[], float] = time.monotonic,
                 heartbeat_period_s: float = 1.0, poll_period_s: float = 0.05,
                 timesync_period_s: float = 5.0, command_timeout_s: float = 1.0,
                 command_attempts: int = 3, command_backoff: float = 2.0, gate: GateLimits | None = None,
                 gcs_system: int = GCS_SYSTEM_ID, gcs_component: int = GCS_COMPONENT_ID,
                 signing: LinkSigning | None = None) -> None:
        if not links:
            raise LinkError("FleetLink: no links given")
        names = [ln.name for ln in links]
        if len(set(names)) != len(names):
            raise LinkError(f"FleetLink: a link is given twice: {names}")
        self.links = list(links)
        self.expected = normalise_expected(expected)
        self.now = clock
        self.heartbeat_period_s = heartbeat_period_s
        self.poll_period_s = poll_period_s
        self.timesync_period_s = timesync_period_s
        self._tlog_path = tlog
        self._forward = forward
        self.tlog: TlogWriter | None = None
        self.mirror: TrafficMirror | None = None
        self.protocol = FleetProtocol(
            expected=self.expected if isinstance(self.expected, list) else None, origin=origin,
            gate=gate, gcs_system=gcs_system, gcs_component=gcs_component, signing=signing,
            stream_links=[ln.name for ln in links if not ln.datagrams],
            session_kwargs={"command_timeout_s": command_timeout_s, "command_attempts": command_attempts,
                            "command_backoff": command_backoff})
        self._link_by_name = {ln.name: ln for ln in self.links}
        self._link_codecs = {ln.name: PeerCodec(gcs_system, gcs_component) for ln in self.links}
        self.signing = signing
        if signing is not None:
            for ln in self.links:
                signing.link_id(ln.name)  # link ids in link order
        self._gcs = (gcs_system, gcs_component)
        self.vehicles: list[FleetVehicle] = []
        self._by_session: dict[int, FleetVehicle] = {}
        self._waiters: dict[tuple[int, int], asyncio.Future[Any]] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._failure: Exception | None = None
        self._found = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._flush_due = False
        self._batch: AccelSetpointBatch | None = None
        #: When each vehicle's latest setpoint left [s, :attr:`now`'s time base; NaN: none yet].
        self.setpoint_sent_s = np.zeros(0)
        self._sample_waiter: asyncio.Future[None] | None = None
        self._shared_port: list[bool] = []  # per vehicle: behind a shared (udpin) port
        # Links whose HEARTBEAT is due [link name -> when, :attr:`now`'s time base]: while the
        # setpoints stream, it rides in the datagram of the link's next setpoint (one sendto,
        # not two: at 1,000 links and 4 Hz that is 4,000 datagrams a second fewer), or goes
        # alone after a quarter period if no setpoint came.
        self._hb_due: dict[str, float] = {}
        self._hb_wait_s = 0.0
        self._last_batch_s = -math.inf

    # ------------------------------------------------------------------ life cycle
    @classmethod
    def connect(cls, endpoints: str | Iterable[str | Link], **kwargs) -> FleetLink:
        """Build a fleet from endpoint strings (``udp://127.0.0.1:14540-14544``) and/or Links."""
        items = [endpoints] if isinstance(endpoints, str) else list(endpoints)
        links: list[Link] = []
        for item in items:
            if isinstance(item, Link):
                links.append(item)
            else:
                links.extend(open_link(ep) for ep in parse_endpoints(item))
        return cls(links, **kwargs)

    async def __aenter__(self) -> FleetLink:
        opened: list[Link] = []
        try:
            for link in self.links:
                await link.open()
                opened.append(link)
            if self._tlog_path is not None:
                self.tlog = TlogWriter(self._tlog_path)
                self.protocol.record_frames = True
            if self._forward is not None:
                self.mirror = TrafficMirror(self._forward)
        except BaseException:
            for link in opened:
                await link.close()
            raise
        self._loop = asyncio.get_running_loop()
        for link in self.links:
            link.set_receiver(self._receiver(link))
        self._tasks.append(asyncio.create_task(self._timers(), name="fleet-timers"))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for task in self._tasks:
            task.cancel()
        results = await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()
        for link in self.links:
            link.set_receiver(None)
            await link.close()
        for fut in self._waiters.values():
            if not fut.done():
                fut.cancel()
        self._end_of_pass()  # the last pass's frames, into the tlog before it closes
        if self.tlog is not None:
            self.tlog.close()
        if self.mirror is not None:
            self.mirror.close()
        self._loop = None
        crashed = [r for r in results if isinstance(r, Exception) and not isinstance(r, asyncio.CancelledError)]
        if crashed and exc[0] is None:
            raise crashed[0]

    async def sleep(self, seconds: float) -> None:
        """Sleep (a seam for tests; the fleet's timers keep running)."""
        await asyncio.sleep(seconds)

    @property
    def demux(self) -> Demux:
        """The sessions and peer parsers (their counters) behind the fleet."""
        return self.protocol.demux

    @property
    def frame(self) -> CommonFrame:
        """The common NED frame of the table."""
        return self.protocol.frame

    @property
    def events(self) -> list[tuple[None, Event]]:
        """Link-level events so far (unknown systems, duplicates), for the log."""
        return [(None, ev) for ev in self.protocol.link_events]

    # ------------------------------------------------------------------ bytes in
    def _receiver(self, link: Link) -> Callable[[bytes, object], None]:
        def receive(data: bytes, peer: object) -> None:
            try:
                self._on_data(link, data, peer)
            except Exception as exc:  # a bug here must not pass silently: state() raises it
                self._failure = exc
        return receive

    def _on_data(self, link: Link, data: bytes, peer: object) -> None:
        """One datagram into the protocol; what it produced out (replies, events, the tlog)."""
        if self.mirror is not None:
            self.mirror.send(data)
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
        self._drain()

    def _end_of_pass(self) -> None:
        self._flush_due = False
        try:
            self.protocol.flush()
            self._drain()
        except Exception as exc:  # as in the receive callback: state() raises it
            self._failure = exc

    def _drain(self) -> None:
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
                tlog.write_many([f for f, _ in received], self._wall_times(np.array([t for _, t in received])))
        for key, frames in proto.data_to_send():
            link = self._link_by_name[key[0]]
            link.send(b"".join(frames), self._peer_for(key, link))
            if tlog is not None:
                wall = time.time()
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
            self._found.set()
        if proto.fresh_samples:
            self._wake_sample_waiter()

    def _wake_sample_waiter(self) -> None:
        waiter = self._sample_waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def _wall_times(self, gcs_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """UNIX times [s] of ground-station times [s, :attr:`now`'s time base] (for the tlog)."""
        return time.time() - (self.now() - gcs_s)

    # ------------------------------------------------------------------ bytes out
    @staticmethod
    def _behind_shared_port(link: Link) -> bool:
        """Whether ``link`` (or the link it wraps) is a shared ``udpin`` port, where a vehicle is
        reached at the peer it sends from rather than at the link's own remote."""
        return isinstance(getattr(link, "inner", link), UdpInLink)

    def _peer_for(self, key: VehicleKey, link: Link) -> object:
        return self.demux.peer_of.get(key) if self._behind_shared_port(link) else None

    def send_queued(self, session: VehicleSession) -> None:
        """Send what ``session`` queued now (SETUP_SIGNING, a command queued by hand)."""
        self._flush(session)

    def _flush(self, session: VehicleSession) -> None:
        """Send what ``session`` queued (a command, a TIMESYNC) to its vehicle."""
        if not session.has_data_to_send:
            return
        frames = session.data_to_send()
        key = self.demux.key_of(session)
        link = self._link_by_name[key[0]]
        link.send(b"".join(frames), self._peer_for(key, link))
        if self.tlog is not None:
            wall = time.time()
            for f in frames:
                self.tlog.write(f, wall)

    async def _timers(self) -> None:
        """GCS HEARTBEAT on every link, TIMESYNC to every vehicle, command retries and origin
        requests. A round over a big fleet (1,000 links: ~10 ms) yields to the event loop
        every :data:`_TIMER_CHUNK` links or sessions, so that it never holds up the telemetry
        and the setpoints for long."""
        next_hb = next_sync = self.now()
        while True:
            now = self.now()
            if now >= next_hb:
                # once per heartbeat_period_s of *vehicle* time: a GCS-loss failsafe timeout
                # (vehicle seconds) must never see a gap the ground station did not make
                period = self.heartbeat_period_s / self.protocol.clock_speed()
                next_hb = now + period
                self._hb_wait_s = period / 4.0
                streaming = now - self._last_batch_s < self._hb_wait_s
                for k, link in enumerate(self.links, 1):
                    if streaming and not self._behind_shared_port(link):
                        self._hb_due.setdefault(link.name, now)  # sent with the next setpoint
                    else:
                        self._send_heartbeat(link)
                    if k % _TIMER_CHUNK == 0:
                        await asyncio.sleep(0)
            if self._hb_due:  # no setpoint took them (the stream paused): alone, late by a quarter period
                late = [name for name, due in self._hb_due.items() if now - due >= self._hb_wait_s]
                for name in late:  # taken before the loop below yields: no setpoint sends them twice
                    del self._hb_due[name]
                for k, name in enumerate(late, 1):
                    self._send_heartbeat(self._link_by_name[name])
                    if k % _TIMER_CHUNK == 0:
                        await asyncio.sleep(0)
            do_sync = now >= next_sync
            if do_sync:
                next_sync = now + self.timesync_period_s
                self.demux.expire(now)  # stray peers' parsers silent too long: freed
            for k, session in enumerate(list(self.demux.sessions.values()), 1):
                if k % _TIMER_CHUNK == 0:
                    await asyncio.sleep(0)
                    now = self.now()
                if do_sync and id(session) in self._by_session:
                    session.timesync(self.now())  # stamped when it leaves (a round trip's start)
                for ev in session.poll(now):
                    if isinstance(ev, CommandFinished | ParamFinished):  # parameter tokens are negative
                        self._finish(session, ev)
                self._flush(session)
            await asyncio.sleep(self.poll_period_s)

    def _send_heartbeat(self, link: Link) -> None:
        frames = self._heartbeats(link)
        link.send(b"".join(frames))
        if self.tlog is not None:
            wall = time.time()
            for frame in frames:
                self.tlog.write(frame, wall)

    def _heartbeats(self, link: Link, sysid: int | None = None) -> list[bytes]:
        """Our HEARTBEAT for ``link``: unsigned without signing; else one signed with each key
        of the vehicles on it (``sysid``: that vehicle's), the fleet key before any is known."""
        codec = self._link_codecs[link.name]
        signing = self.signing
        if signing is None or signing.mode is SigningMode.OFF:
            codec.signer = None
            return [gcs_heartbeat(codec)]
        if sysid is not None:
            keys = all_keys([signing.key_for(sysid)])
        else:
            keys = all_keys(signing.key_for(k[1]) for k in self.demux.sessions if k[0] == link.name)
            if not keys and not any(k[0] == link.name for k in self.demux.sessions):
                fleet = signing.keys.fleet
                keys = [fleet.key] if fleet is not None else []
        if not keys:
            codec.signer = None
            return [gcs_heartbeat(codec)]
        out = []
        link_id = signing.link_id(link.name)
        for key in keys:
            codec.signer = fixed_signer(key, link_id, signing.clock)
            out.append(gcs_heartbeat(codec))
        codec.signer = None
        return out

    def signature_failures(self) -> NDArray[np.int64]:
        """Per fleet vehicle, its frames refused by signing so far (forged, replayed, unsigned
        where its key requires a signature). Zeros without signing."""
        signing = self.signing
        if signing is None:
            return np.zeros(len(self.vehicles), dtype=np.int64)
        return np.array([signing.rejected_on_link(v.key[0], v.sysid) for v in self.vehicles], dtype=np.int64)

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
        self._flush(session)
        return fut

    def withdraw_command(self, vehicle: FleetVehicle, pending: PendingCommand | ParamOp) -> None:
        """Forget a command registered by :meth:`register_command` whose waiter gave up: the
        session stops resending it (see :meth:`VehicleSession.withdraw`)."""
        self._waiters.pop((id(vehicle.session), pending.token), None)
        vehicle.session.withdraw(pending)

    # ------------------------------------------------------------------ discovery
    async def discover(self, timeout_s: float = 30.0, *, settle_s: float = 1.5) -> list[FleetVehicle]:
        """Wait for the expected vehicles' heartbeats; fix the fleet's order and size.

        Once every expected vehicle answered, listen ``settle_s`` longer (a heartbeat period
        and a half) so that a second vehicle with a taken system id shows up as a duplicate.
        Without ``expected``, listen the whole ``timeout_s`` and take whoever answered.
        Order: the ``expected`` list's order when given, else (link order, system id).

        Raises
        ------
        DiscoveryError
            Listing missing system ids, duplicates (naming both), and link errors.
        """
        check_keys(self.signing, self.expected)
        deadline = self.now() + timeout_s
        complete_at: float | None = None
        while not self.demux.duplicates:
            now = self.now()
            if complete_at is None and discovery_complete(list(self.demux.sessions), self.expected):
                complete_at = now
            if complete_at is not None and now >= min(deadline, complete_at + settle_s):
                break
            left = deadline - now
            if left <= 0:
                break
            self._found.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._found.wait(), min(left, 0.1))
        keys = list(self.demux.sessions)
        check_signed(self.signing, keys, self.expected, gcs_system=self._gcs[0])
        errors = {ln.name: getattr(ln, "inner", ln).last_error for ln in self.links
                  if getattr(ln, "inner", ln).last_error}
        check_discovery(keys, self.expected, self.demux.duplicates, timeout_s=timeout_s,
                        link_errors=errors)
        keys = fleet_order(keys, [ln.name for ln in self.links], self.expected)
        self._set_vehicles(keys)
        return self.vehicles

    def reorder(self, order: Sequence[int]) -> list[FleetVehicle]:
        """Renumber the discovered vehicles: the new vehicle ``i`` is the one that was
        ``order[i]`` (a permutation). Every array, the setpoint encoder and each vehicle's
        ``index`` follow; what the sessions know (origin, latest position) is kept. Call it
        before any setpoint stream starts."""
        old = [v.key for v in self.vehicles]
        idx = [int(i) for i in order]
        if sorted(idx) != list(range(len(old))):
            raise ValueError(f"FleetLink.reorder: not a permutation of 0..{len(old) - 1}: {idx}")
        self._set_vehicles([old[i] for i in idx])
        return self.vehicles

    def _set_vehicles(self, keys: list[VehicleKey]) -> None:
        self.protocol.set_vehicles(keys)
        self._drain()
        n = len(keys)
        self.vehicles = []
        self._by_session = {}
        for i, key in enumerate(keys):
            session = self.protocol.session(i)
            v = FleetVehicle(self, i, key, self._link_by_name[key[0]], session)
            self.vehicles.append(v)
            self._by_session[id(session)] = v
        self._shared_port = [self._behind_shared_port(v.link) for v in self.vehicles]  # for the send loop
        self.setpoint_sent_s = np.full(n, np.nan)
        self._batch = AccelSetpointBatch([k[1] for k in keys], [k[2] for k in keys],
                                         gcs_system=self._gcs[0], gcs_component=self._gcs[1])
        if self.vehicles:
            self.sync_clocks()

    def sync_clocks(self) -> None:
        """Send every vehicle a TIMESYNC request now (beside the timer's, every
        ``timesync_period_s``): its reply feeds the vehicle's clock and
        ``session.round_trips_s``."""
        self._require_vehicles()
        for v in self.vehicles:
            v.session.timesync(self.now())
            self._flush(v.session)

    def _require_vehicles(self) -> None:
        if not self.vehicles:
            raise DiscoveryError("no vehicles: call `await fleet.discover()` first")

    # ------------------------------------------------------------------ fleet-wide
    async def request_telemetry(self, rate_hz: float = 20.0, *, attitude: bool = False,
                                global_rate_hz: float | None = None,
                                check: bool = True) -> list[tuple[FleetVehicle, int, CommandFinished]]:
        """Ask every vehicle for the controller's telemetry at ``rate_hz`` (see
        :meth:`VehicleSession.request_telemetry`); raise :class:`CommandError` if a vehicle
        refuses a stream. One-shot requests that the vehicle cannot serve yet (the origin
        before its EKF has one) are not errors: the session asks again. With ``check=False``,
        return the SET_MESSAGE_INTERVAL requests that failed as (vehicle, message id, result)
        instead (a lost ACK of a stream that runs: :mod:`gcs_swarm.live.startup` decides)."""
        self._require_vehicles()
        now = self.now()
        jobs = []
        for v in self.vehicles:
            for pending in v.session.request_telemetry(rate_hz, now, attitude=attitude,
                                                       global_rate_hz=global_rate_hz):
                jobs.append((v, pending, self.register_command(v, pending)))
        results = await asyncio.gather(*(j[2] for j in jobs))
        failed = [(v, int(pending.params[0]), fin) for (v, pending, _), fin in zip(jobs, results, strict=True)
                  if pending.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL and not fin.ok]
        if check and failed:
            raise failed[0][0].session.command_error(failed[0][2])
        return failed

    async def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Wait until every vehicle has reported its origin and a local position.

        Raises
        ------
        DiscoveryError
            Naming the vehicles still without origin or position.
        """
        self._require_vehicles()
        deadline = self.now() + timeout_s
        while True:
            has = self.protocol.has_position()
            missing = [v for v in self.vehicles if v.session.origin is None or not has[v.index]]
            if not missing:
                return
            left = deadline - self.now()
            if left <= 0:
                names = ", ".join(f"{v.name} ({'no origin' if v.session.origin is None else 'no position'})"
                                  for v in missing)
                raise DiscoveryError(f"not ready after {timeout_s:g} s: {names}")
            await missing[0].wait_change(min(left, 0.5))

    async def for_each(self, action: Callable[[FleetVehicle], Awaitable[object]]) -> None:
        """Run an async action on every vehicle concurrently (``fleet.for_each(lambda v: v.arm())``);
        the first failure cancels the others' (:func:`~.together.all_or_cancel`)."""
        await all_or_cancel(*(action(v) for v in self.vehicles))

    def send_accel_setpoints(self, accel_ned_mps2: ArrayLike, mask: ArrayLike | None = None, *,
                             vel_ned_mps: ArrayLike | None = None) -> None:
        """Send one acceleration setpoint per vehicle [m/s^2; common NED], shape (N, 3); with
        ``vel_ned_mps`` [m/s; common NED] (N, 3), velocity + acceleration setpoints
        (``TYPE_MASK_VEL_ACCEL``: the velocity is the target, the acceleration its feed-forward).

        Rotated into each vehicle's own NED when origins are far apart, stamped with each
        vehicle's estimated ``time_boot_ms``, encoded in one NumPy batch. With ``mask`` (bool,
        shape (N,)), only the vehicles where it is True get theirs (a lost vehicle, or one that
        left GUIDED/OFFBOARD, is left to its own failsafe); rows outside the mask may be NaN.
        They are sent oldest telemetry first, and :attr:`setpoint_sent_s` says when each left.
        """
        self._require_vehicles()
        assert self._batch is not None
        a = np.asarray(accel_ned_mps2, dtype=np.float64)
        n = len(self.vehicles)
        if a.shape != (n, 3):
            raise ControllerError(f"send_accel_setpoints: expected shape ({n}, 3), got {a.shape}")
        send = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if send.shape != (n,):
            raise ControllerError(f"send_accel_setpoints: mask must have shape ({n},), got {send.shape}")
        bad = ~np.isfinite(a).all(axis=1) & send
        if bad.any():
            names = [self.vehicles[i].name for i in np.flatnonzero(bad)[:5]]
            raise ControllerError(f"send_accel_setpoints: non-finite acceleration for {names}")
        vel = None
        if vel_ned_mps is not None:
            vel = np.asarray(vel_ned_mps, dtype=np.float64)
            if vel.shape != (n, 3):
                raise ControllerError(f"send_accel_setpoints: vel_ned_mps must have shape ({n}, 3), got {vel.shape}")
            bad = ~np.isfinite(vel).all(axis=1) & send
            if bad.any():
                names = [self.vehicles[i].name for i in np.flatnonzero(bad)[:5]]
                raise ControllerError(f"send_accel_setpoints: non-finite velocity for {names}")
        now = self.now()
        if not send.all():
            a = np.where(send[:, None], a, 0.0)
            if vel is not None:
                vel = np.where(send[:, None], vel, 0.0)
        frame = self.protocol.frame
        local = frame.vectors_to_local(a)
        vel_local = None if vel is None else frame.vectors_to_local(vel)
        rows = np.flatnonzero(send)
        if not rows.size:
            return
        # the vehicles whose telemetry is oldest first: theirs has waited longest
        rows = rows[np.argsort(self.protocol.rx_time_s[rows], kind="stable")]
        t = self.protocol.vehicle_times_s(now)[rows]
        tms = np.where(np.isfinite(t), np.nan_to_num(t) * 1000.0, 0.0).astype(np.int64)
        vehicles = self.vehicles
        chosen = [vehicles[i] for i in rows.tolist()]
        seqs = [v.session.codec.take_seq() for v in chosen]
        signing = self.signing
        keys = [] if signing is None else [signing.key_for(v.sysid) for v in chosen]
        all_signed = bool(keys) and all(k is not None for k in keys)
        buf = self._batch.encode_buffer(local[rows], tms, seqs, rows=rows,
                                        vel_ned_mps=None if vel_local is None else vel_local[rows],
                                        signed=all_signed)
        peer_of = self.demux.peer_of
        shared = self._shared_port
        clock = self.now
        frames = [buf[j * FRAME_LEN : (j + 1) * FRAME_LEN] for j in range(len(chosen))]
        if signing is not None and any(k is not None for k in keys):
            frames = self._sign_setpoints(signing, chosen, frames, keys, all_signed)
        sent = []
        hb_due = self._hb_due
        riders: list[bytes] = []
        for v, f in zip(chosen, frames, strict=True):
            if hb_due and not shared[v.index] and v.link.name in hb_due:
                # the link's HEARTBEAT rides in this datagram (see _hb_due)
                del hb_due[v.link.name]
                hb = b"".join(self._heartbeats(v.link, v.sysid))
                riders.append(hb)
                f = f + hb
            # a shared (udpin) port sends to the vehicle's peer, any other link to its own remote
            v.link.send(f, peer_of.get(v.key) if shared[v.index] else None)
            sent.append(clock())
        self.setpoint_sent_s[rows] = sent
        self._last_batch_s = sent[-1]
        if self.tlog is not None:
            self.tlog.write_many(frames, self._wall_times(np.asarray(sent)))
            if riders:
                self.tlog.write_many(riders, [time.time()] * len(riders))

    @staticmethod
    def _sign_setpoints(signing: LinkSigning, chosen: list[FleetVehicle], frames: list[bytes],
                        keys: list[bytes | None], flagged: bool) -> list[bytes]:
        """The batch's frames signed with each vehicle's key: all at once when every vehicle
        has one (the batch set the flag and its CRC), else one by one (a vehicle without a key
        under ``prefer`` gets its frame unsigned)."""
        link_ids = [signing.link_id(v.link.name) for v in chosen]
        if flagged:
            return sign_rows(frames, keys, link_ids, signing.clock)  # type: ignore[arg-type]
        extra = SET_POSITION_TARGET_LOCAL_NED.crc_extra
        return [f if k is None else sign_unsigned(f, extra, k, lid, signing.clock.take())
                for f, k, lid in zip(frames, keys, link_ids, strict=True)]

    def check_alive(self) -> None:
        """Raise :class:`LinkError` if receiving or the timers failed (the fleet would fly blind)."""
        if self._failure is not None:
            raise LinkError(f"fleet receive failed: {self._failure!r}") from self._failure
        for task in self._tasks:
            if task.done() and not task.cancelled() and task.exception() is not None:
                raise LinkError(f"fleet task {task.get_name()!r} died: {task.exception()!r}") from task.exception()

    def state(self) -> FleetTelemetry:
        """Snapshot of positions, velocities and ages in the common frame (see
        :class:`FleetTelemetry`); its samples stop being new.

        Raises :class:`LinkError` if a reader or timer task died.
        """
        self.check_alive()
        state = self.protocol.telemetry(self.now())
        self._drain()  # what taking the queue produced (a reboot's request, the tlog)
        return state

    async def telemetry(self, *, timeout_s: float = math.inf) -> AsyncIterator[FleetTelemetry]:
        """The fleet's states as new samples arrive: each one is :meth:`state` taken once a
        LOCAL_POSITION_NED arrived that no state has taken yet (the first one at once).

        ``timeout_s`` [s]: stop when no new sample came for that long.

            async for state in fleet.telemetry():
                fleet.send_accel_setpoints(controller(state))
        """
        yield self.state()
        while await self.wait_samples(timeout_s):
            yield self.state()

    def vehicle_time_s(self, index: int) -> float:
        """Vehicle ``index``'s clock now [s since its boot], estimated (NaN before sync)."""
        t = self.vehicles[index].session.clock.vehicle_time_s(self.now())
        return t if math.isfinite(t) else math.nan

    def vehicle_times_s(self, now_s: float | None = None) -> NDArray[np.float64]:
        """Every vehicle's clock [s since its boot] at ground-station time ``now_s`` (default
        now), estimated from its clock fit; NaN where not synced yet. Shape (N,)."""
        return self.protocol.vehicle_times_s(self.now() if now_s is None else now_s)

    def has_new_samples(self) -> bool:
        """True if a LOCAL_POSITION_NED arrived that no :meth:`state` has taken yet."""
        return self.protocol.fresh_samples > 0

    @property
    def new_sample_count(self) -> int:
        """LOCAL_POSITION_NED samples received since the last :meth:`state`."""
        return self.protocol.fresh_samples

    def oldest_new_sample_s(self) -> float:
        """Reception time [s, :attr:`now`'s time base] of the first LOCAL_POSITION_NED since
        the last :meth:`state` (inf if there is none)."""
        return self.protocol.oldest_fresh_s

    async def wait_samples(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s, ground-station time] for a LOCAL_POSITION_NED that no
        :meth:`state` has taken yet; True if there is one.

        The wake-up comes on the event loop's next pass after the receive callback that parsed
        the sample, so a burst of datagrams read in one pass wakes the waiter once.
        """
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


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
