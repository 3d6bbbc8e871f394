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

Under it, each piece does one thing: the sans-IO :class:`~.protocol.FleetProtocol` (bytes in,
the telemetry table, events; the :class:`VehicleSession` s), the :class:`~.pump.FleetPump`
(bytes between the links and the protocol, the timers, commands as futures, the tlog and the
MAVLink outputs of :mod:`.outputs`), our HEARTBEAT (:mod:`.heartbeats`), the setpoint stream (:mod:`.setpoint_stream`)
and one vehicle's commands as awaitables that raise :class:`CommandError` (:mod:`.vehicle`).
This module wires them together and is what a user calls: discovery, the fleet-wide requests,
the telemetry.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..clock import monotonic_s
from ..errors import DiscoveryError, LinkError
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, mavlink2
from .commands import PendingCommand
from .demux import Demux, VehicleKey
from .discovery import (
    check_discovery,
    check_keys,
    check_signed,
    check_unsigned,
    discovery_complete,
    fleet_order,
    normalise_expected,
)
from .endpoints import parse_endpoints
from .events import CommandFinished, Event
from .frames import CommonFrame
from .heartbeats import GcsHeartbeats
from .ordering import GateLimits
from .output_spec import OutputSpec, parse_output
from .outputs import MavlinkOutput
from .params import ParamOp
from .protocol import FleetProtocol, FleetTelemetry
from .pump import FleetPump, behind_shared_port
from .session import VehicleSession
from .setpoint_stream import SetpointStream
from .signing import LinkSigning
from .tlog import TlogWriter
from .together import all_or_cancel
from .transports import Link, open_link
from .vehicle import FleetVehicle

__all__ = ["FleetLink", "FleetTelemetry", "FleetVehicle"]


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
        ``HOST:PORT``: mirror all vehicle traffic to another GCS over UDP; the same as
        ``outputs=["udp:HOST:PORT"]`` (a read-only output).
    outputs : iterable of str or OutputSpec
        MAVLink outputs other ground stations watch the fleet through (``--out``: :mod:`.outputs`,
        the syntax in :mod:`.output_spec`), each checked here (:class:`EndpointError` naming it).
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
                 forward: str | None = None, outputs: Iterable[str | OutputSpec] = (), clock: Callable[[], float] = monotonic_s,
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
        self._tlog_path = tlog
        self._outputs = [parse_output(o) if isinstance(o, str) else o for o in outputs]
        if forward is not None:
            self._outputs.insert(0, parse_output(forward))
        self._forward = forward
        self.protocol = FleetProtocol(
            expected=self.expected if isinstance(self.expected, list) else None, origin=origin,
            gate=gate, gcs_system=gcs_system, gcs_component=gcs_component, signing=signing,
            stream_links=[ln.name for ln in links if not ln.datagrams],
            session_kwargs={"command_timeout_s": command_timeout_s, "command_attempts": command_attempts,
                            "command_backoff": command_backoff})
        self.signing = signing
        if signing is not None:
            for ln in self.links:
                signing.link_id(ln.name)  # link ids in link order
        self._gcs = (gcs_system, gcs_component)
        heartbeats = GcsHeartbeats(self.links, self.protocol.demux, signing, gcs_system=gcs_system,
                                   gcs_component=gcs_component)
        self.pump = FleetPump(self.links, self.protocol, heartbeats, clock=clock,
                              heartbeat_period_s=heartbeat_period_s, poll_period_s=poll_period_s,
                              timesync_period_s=timesync_period_s)
        self._setpoints = SetpointStream(self.protocol, heartbeats, signing, clock, gcs_system=gcs_system,
                                         gcs_component=gcs_component)
        self.vehicles: list[FleetVehicle] = []

    # ------------------------------------------------------------------ life cycle
    @classmethod
    def connect(cls, endpoints: str | Iterable[str | Link], **kwargs: Any) -> FleetLink:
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
        await self.pump.start(tlog=self._tlog_path, outputs=self._outputs)
        self._setpoints.tlog = self.pump.tlog
        return self

    async def __aexit__(self, *exc: object) -> None:
        crashed = await self.pump.stop()
        if crashed is not None and exc[0] is None:
            raise crashed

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

    @property
    def tlog(self) -> TlogWriter | None:
        """The tlog being written (``tlog=``), while the fleet runs."""
        return self.pump.tlog

    @property
    def outputs(self) -> list[MavlinkOutput]:
        """The MAVLink outputs (``outputs=``, ``forward=`` first), while the fleet runs."""
        hub = self.pump.outputs
        return [] if hub is None else hub.outputs

    @property
    def mirror(self) -> MavlinkOutput | None:
        """The output ``forward=`` made (``frames``: datagrams sent), while the fleet runs."""
        return self.outputs[0] if self._forward is not None and self.outputs else None

    @property
    def setpoint_sent_s(self) -> NDArray[np.float64]:
        """When each vehicle's latest setpoint left [s, :attr:`now`'s time base; NaN: none yet]."""
        return self._setpoints.sent_s

    # ------------------------------------------------------------------ commands
    def send_queued(self, session: VehicleSession) -> None:
        """Send what ``session`` queued now (SETUP_SIGNING, a command queued by hand)."""
        self.pump.flush(session)

    def register_command(self, vehicle: FleetVehicle, pending: PendingCommand | ParamOp) -> asyncio.Future[Any]:
        """Send a command (or a parameter operation) the vehicle's session queued; the future
        resolves with its :class:`CommandFinished` (:class:`ParamFinished`) when it finishes."""
        return self.pump.register_command(vehicle, pending)

    def withdraw_command(self, vehicle: FleetVehicle, pending: PendingCommand | ParamOp) -> None:
        """Forget a command registered by :meth:`register_command` whose waiter gave up: the
        session stops resending it (see :meth:`VehicleSession.withdraw`)."""
        self.pump.withdraw_command(vehicle, pending)

    def signature_failures(self) -> NDArray[np.int64]:
        """Per fleet vehicle, its frames refused by signing so far (forged, replayed, unsigned
        where its key requires a signature). Zeros without signing."""
        signing = self.signing
        if signing is None:
            return np.zeros(len(self.vehicles), dtype=np.int64)
        return np.array([signing.rejected_on_link(v.key[0], v.sysid) for v in self.vehicles], dtype=np.int64)

    # ------------------------------------------------------------------ discovery
    async def discover(self, timeout_s: float = 30.0, *, settle_s: float = 1.5,
                       keyless_signers: bool = False) -> list[FleetVehicle]:
        """Wait for the expected vehicles' heartbeats; fix the fleet's order and size.

        Once every expected vehicle answered, listen ``settle_s`` longer (a heartbeat period
        and a half) so that a second vehicle with a taken system id shows up as a duplicate.
        Without ``expected``, listen the whole ``timeout_s`` and take whoever answered.
        Order: the ``expected`` list's order when given, else (link order, system id).
        A vehicle that signs with a key we do not have (signing off, or ``prefer`` without its
        key) refuses every unsigned command, so it is refused here unless ``keyless_signers``
        (``gcs-swarm keys``, which signs with the keys the vehicles have).

        Raises
        ------
        DiscoveryError
            Listing missing system ids, duplicates (naming both), and link errors.
        SigningError
            Naming the vehicles signing refused, or that sign with a key we do not have.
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
            self.pump.found.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.pump.found.wait(), min(left, 0.1))
        keys = list(self.demux.sessions)
        check_signed(self.signing, keys, self.expected, gcs_system=self._gcs[0])
        if not keyless_signers:  # they refuse what we send unsigned (keys provision signs with their keys)
            check_unsigned(self.signing, {k: self.demux.rx_stats(k).signed_unchecked for k in keys})
        errors = {ln.name: getattr(ln, "inner", ln).last_error for ln in self.links
                  if getattr(ln, "inner", ln).last_error}
        check_discovery(keys, self.expected, self.demux.duplicates, timeout_s=timeout_s,
                        link_errors=errors, links=[ln.name for ln in self.links])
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
        self.pump.drain()
        link_by_name = self.pump.link_by_name
        self.vehicles = [FleetVehicle(self, i, key, link_by_name[key[0]], self.protocol.session(i))
                         for i, key in enumerate(keys)]
        self.pump.set_vehicles(self.vehicles)
        self._setpoints.set_vehicles(self.vehicles, [behind_shared_port(v.link) for v in self.vehicles])
        if self.vehicles:
            self.sync_clocks()

    def sync_clocks(self) -> None:
        """Send every vehicle a TIMESYNC request now (beside the timer's, every
        ``timesync_period_s``): its reply feeds the vehicle's clock and
        ``session.round_trips_s``."""
        self._require_vehicles()
        for v in self.vehicles:
            v.session.timesync(self.now())
            self.pump.flush(v.session)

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
        self._setpoints.send(accel_ned_mps2, mask, vel_ned_mps=vel_ned_mps)

    def check_alive(self) -> None:
        """Raise :class:`LinkError` if receiving or the timers failed (the fleet would fly blind)."""
        self.pump.check_alive()

    def state(self) -> FleetTelemetry:
        """Snapshot of positions, velocities and ages in the common frame (see
        :class:`FleetTelemetry`); its samples stop being new.

        Raises :class:`LinkError` if a reader or timer task died.
        """
        self.check_alive()
        state = self.protocol.telemetry(self.now())
        self.pump.drain()  # what taking the queue produced (a reboot's request, the tlog)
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
        return await self.pump.wait_samples(timeout_s)
