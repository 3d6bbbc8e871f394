"""The asyncio facade the fly loop uses: a fleet of vehicles over any mix of links.

    async with FleetLink.connect(["udp://127.0.0.1:14540-14544"], expected=5) as fleet:
        vehicles = await fleet.discover(timeout_s=30)
        await fleet.request_telemetry(rate_hz=20)
        await fleet.wait_ready(timeout_s=60)           # origins and positions known
        for v in vehicles:
            await v.set_mode("GUIDED")                 # confirmed in HEARTBEAT
            await v.arm()                              # retried while "Need Position Estimate"
            await v.takeoff(10.0)
        state = fleet.state()                          # arrays in the common NED frame
        fleet.send_accel_setpoints(accel_ned_mps2)     # (N, 3), one batch

The protocol work is done by the sans-IO :class:`VehicleSession` s and :class:`Demux`; this
module only moves their bytes, runs the timers (GCS heartbeat, command retries, TIMESYNC),
and turns :class:`CommandFinished` events into awaitables that raise :class:`CommandError`.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import CommandError, ControllerError, DiscoveryError, LinkError, ParamError
from . import fastparse
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, PeerCodec, mavlink2
from .commands import PendingCommand
from .demux import Demux, VehicleKey
from .discovery import check_discovery, discovery_complete, normalise_expected
from .endpoints import parse_endpoints
from .events import CommandFinished, Event, GpsGlobalOrigin, Heartbeat, LocalPosition
from .frames import CommonFrame
from .params import ParamFinished, ParamOp
from .session import VehicleSession, gcs_heartbeat, store_local_positions
from .setpoint import FRAME_LEN, AccelSetpointBatch
from .tlog import TlogWriter, TrafficMirror
from .transports import Link, UdpInLink, open_link

__all__ = ["FleetLink", "FleetState", "FleetVehicle"]

# A decoded LOCAL_POSITION_NED as a session keeps it, (time_boot_ms, x, y, z, vx, vy, vz, rx_s)
# (.tolist() gives those tuples), and the same bytes seen as blocks to fill it column-wise.
_RAW_LPN = np.dtype([("time_boot_ms", "<i8"), ("x", "<f8"), ("y", "<f8"), ("z", "<f8"),
                     ("vx", "<f8"), ("vy", "<f8"), ("vz", "<f8"), ("rx", "<f8")])
_RAW_LPN_BLOCKS = np.dtype({"names": ["time_boot_ms", "pos", "vel", "rx"],
                            "formats": ["<i8", ("<f8", (3,)), ("<f8", (3,)), "<f8"],
                            "offsets": [0, 8, 32, 56], "itemsize": 64})

# Below this many queued LOCAL_POSITION_NED frames, FleetLink._flush_rx takes them one by one
# (a NumPy batch costs ~25 us whatever its size, a frame one by one ~4 us more than batched).
_BATCH_MIN_FRAMES = 8

# Links or sessions served per event-loop pass by FleetLink._timers.
_TIMER_CHUNK = 64

_RETRYABLE_ARM = {"MAV_RESULT_FAILED", "MAV_RESULT_TEMPORARILY_REJECTED", "MAV_RESULT_DENIED", "TIMEOUT"}


@dataclass(frozen=True)
class FleetState:
    """The fleet at one instant, in the common local NED frame.

    Attributes
    ----------
    pos_ned_m, vel_ned_mps : ndarray, shape (N, 3)
        Latest LOCAL_POSITION_NED [m, m/s; common NED]; NaN until a vehicle's origin and
        position are known.
    age_s : ndarray, shape (N,)
        Age of that sample in *vehicle* time [s] (a simulator at speed-up K ages K times
        faster than the wall clock); NaN before the first sample.
    rx_age_s : ndarray, shape (N,)
        Ground-station seconds since it arrived.
    samples : ndarray of int64, shape (N,)
        LOCAL_POSITION_NED samples received from each vehicle since discovery (to measure the
        rate that really arrives, whatever the ground station's own scheduling delays).
    clock_rate : ndarray, shape (N,)
        Each vehicle's clock rate [vehicle s per ground-station s]: K for a simulator at
        speed-up K, ~1 for a real vehicle (1.0 until the clock fit has one).
    stamp_s : ndarray, shape (N,)
        Each latest sample's own time stamp (``time_boot_ms``) [s, that vehicle's clock];
        NaN before the first sample.
    mode : list of str
        Mode from the latest HEARTBEAT ("" before one).
    armed : ndarray of bool, shape (N,)
    time_s : float
        The ground-station time of this snapshot.
    """

    pos_ned_m: NDArray[np.float64]
    vel_ned_mps: NDArray[np.float64]
    age_s: NDArray[np.float64]
    rx_age_s: NDArray[np.float64]
    mode: list[str]
    armed: NDArray[np.bool_]
    time_s: float
    samples: NDArray[np.int64]
    clock_rate: NDArray[np.float64] | None = None
    stamp_s: NDArray[np.float64] | None = None


class FleetVehicle:
    """One discovered vehicle: awaitable commands that raise :class:`CommandError`."""

    def __init__(self, fleet: FleetLink, index: int, key: VehicleKey, link: Link,
                 session: VehicleSession) -> None:
        self.fleet = fleet
        self.index = index
        self.key = key
        self.link = link
        self.session = session
        self._changed = asyncio.Event()
        self.refusals: list[CommandFinished] = []  # arm attempts the autopilot refused

    def __repr__(self) -> str:
        return f"FleetVehicle({self.index}, {self.name})"

    @property
    def name(self) -> str:
        return self.session.name

    @property
    def sysid(self) -> int:
        return self.session.sysid

    @property
    def heartbeat(self) -> Heartbeat | None:
        return self.session.heartbeat

    async def _wait_change(self, timeout_s: float) -> None:
        self._changed.clear()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._changed.wait(), timeout_s)

    async def command(self, make: Callable[[float], PendingCommand], *, check: bool = True) -> CommandFinished:
        """Run one tracked command to its end; raise :class:`CommandError` unless accepted."""
        pending = make(self.fleet.now())
        fin = await self.fleet._register(self, pending)
        if check and not fin.ok:
            raise self.session.command_error(fin)
        return fin

    async def set_mode(self, mode: str, *, timeout_s: float = 15.0, confirm_s: float = 2.0) -> None:
        """Switch mode and wait until HEARTBEAT shows it.

        The command is resent while the heartbeat disagrees: an ArduPilot booting resets the
        mode to STABILIZE when it reports "ArduPilot Ready", after having acknowledged ours.
        """
        fleet = self.fleet
        deadline = fleet.now() + timeout_s
        spec = self.session.mode_spec(mode)
        last = "no ACK"
        while fleet.now() < deadline:
            fin = await self.command(lambda now: self.session.set_mode(mode, now)[0], check=False)
            last = fin.result
            if fin.ok or fin.result == "TIMEOUT":
                # Wait for HEARTBEATs sent after the ACK; two that disagree mean the mode
                # did not stick (or was reset): send the command again.
                acked_s = fleet.now()
                until = min(deadline, acked_s + confirm_s)
                disagree = 0
                seen: Heartbeat | None = None
                while fleet.now() < until and disagree < 2:
                    hb = self.session.heartbeat
                    if hb is not None and hb is not seen and hb.rx_time_s >= acked_s:
                        seen = hb
                        if hb.custom_mode == spec.custom_mode:
                            return
                        disagree += 1
                    await self._wait_change(until - fleet.now())
                hb = self.session.heartbeat
                if hb is not None and hb.custom_mode == spec.custom_mode and hb.rx_time_s >= acked_s:
                    return
                last = f"{fin.result}, heartbeat still shows {hb.mode if hb else '?'}"
            else:
                raise self.session.command_error(fin)
        raise CommandError(self.name, "MAV_CMD_DO_SET_MODE", "NOT_CONFIRMED",
                           f"mode {spec.name} not seen in HEARTBEAT within {timeout_s:g} s (last: {last})")

    async def ensure_mode(self, mode: str, **kwargs: float) -> None:
        """Set ``mode`` unless HEARTBEAT already shows it (a booting ArduPilot may have reset it)."""
        hb = self.session.heartbeat
        if hb is None or hb.custom_mode != self.session.mode_spec(mode).custom_mode:
            await self.set_mode(mode, **kwargs)

    async def arm(self, *, mode: str | None = None, timeout_s: float = 90.0, retry_s: float = 2.0,
                  force: bool = False) -> None:
        """Arm, retrying while the autopilot refuses (no position estimate yet) until ``timeout_s``.

        With ``mode``, the mode is checked in HEARTBEAT (and set again if needed) before every
        attempt. Confirmed by HEARTBEAT's armed flag.
        """
        fleet = self.fleet
        deadline = fleet.now() + timeout_s
        last: CommandFinished | None = None
        while True:
            if mode is not None:
                await self.ensure_mode(mode)
            fin = await self.command(lambda now: self.session.arm(now, force=force), check=False)
            last = fin
            if fin.ok:
                until = min(deadline, fleet.now() + 3.0)
                while fleet.now() < until:
                    hb = self.session.heartbeat
                    if hb is not None and hb.armed:
                        return
                    await self._wait_change(until - fleet.now())
                if self.session.heartbeat is not None and self.session.heartbeat.armed:
                    return
            elif fin.result not in _RETRYABLE_ARM:
                raise self.session.command_error(fin)
            else:
                self.refusals.append(fin)
            if fleet.now() + retry_s > deadline:
                break
            await fleet.sleep(retry_s)
        err = self.session.command_error(last)
        raise CommandError(self.name, last.command_name, last.result,
                           f"not armed after {timeout_s:g} s; {err}")

    async def disarm(self, *, force: bool = False) -> None:
        """Disarm (``force`` stops the motors even in flight)."""
        await self.command(lambda now: self.session.disarm(now, force=force))

    async def takeoff(self, alt_m: float, *, mode: str | None = None) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home (needs GUIDED on ArduPilot, armed).

        With ``mode``, first make sure HEARTBEAT shows it (see :meth:`ensure_mode`).
        """
        if mode is not None:
            await self.ensure_mode(mode)
        await self.command(lambda now: self.session.takeoff(alt_m, now))

    async def land(self) -> None:
        """MAV_CMD_NAV_LAND where it is."""
        await self.command(self.session.land)

    async def return_to_launch(self) -> None:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        await self.command(self.session.return_to_launch)

    async def read_param(self, name: str) -> float:
        """PARAM_REQUEST_READ ``name``, retried; its value. Raises :class:`ParamError`."""
        fin = await self._param(self.session.read_param(name, self.fleet.now()))
        if not fin.ok or fin.value is None:
            raise ParamError(self.name, name, None, fin.result, detail=f"after {fin.attempts} attempt(s)")
        return fin.value

    async def set_param(self, name: str, value: float) -> float:
        """PARAM_SET ``name`` = ``value``, confirmed by the vehicle's echo of that value
        (read first if its type is not known yet); returns it. Raises :class:`ParamError`
        when the vehicle keeps another value or does not answer."""
        if name not in self.session.params.values:
            await self.read_param(name)
        try:
            op = self.session.set_param(name, value, self.fleet.now())
        except ValueError as exc:
            raise ParamError(self.name, name, value, "BAD_VALUE", detail=str(exc)) from None
        fin = await self._param(op)
        if not fin.ok or fin.value is None:
            raise ParamError(self.name, name, value, fin.result, fin.value,
                             detail=f"after {fin.attempts} attempt(s)")
        return fin.value

    async def _param(self, op: ParamOp) -> ParamFinished:
        fin = await self.fleet._register(self, op)
        assert isinstance(fin, ParamFinished)
        return fin


class FleetLink:
    """Ground-station side of a fleet: links, sessions, timers. Use as an async context manager.

    Received LOCAL_POSITION_NED frames of known vehicles (the bulk of a fleet's downlink) are
    checked on arrival and decoded together at the end of the event-loop pass that read them
    (one NumPy batch instead of per-datagram Python): until then a session's
    ``local_position``, its codec's counters and the tlog lag by that one pass (each vehicle's
    own order is kept). :meth:`state` and :meth:`wait_ready` take everything received so far.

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
    """

    def __init__(self, links: Sequence[Link], *, expected: int | Iterable[int] | None = None,
                 origin: tuple[float, float, float] | None = None, tlog: str | None = None,
                 forward: str | None = None, clock: Callable[[], float] = time.monotonic,
                 heartbeat_period_s: float = 1.0, poll_period_s: float = 0.05,
                 timesync_period_s: float = 5.0, command_timeout_s: float = 1.0,
                 command_attempts: int = 3, command_backoff: float = 2.0, gcs_system: int = GCS_SYSTEM_ID,
                 gcs_component: int = GCS_COMPONENT_ID) -> None:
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
        self._origin = origin
        self._tlog_path = tlog
        self._forward = forward
        self.tlog: TlogWriter | None = None
        self.mirror: TrafficMirror | None = None
        self.demux = Demux(accept=self._accept, gcs_system=gcs_system, gcs_component=gcs_component,
                           session_kwargs={"command_timeout_s": command_timeout_s,
                                           "command_attempts": command_attempts,
                                           "command_backoff": command_backoff})
        self._link_by_name = {ln.name: ln for ln in self.links}
        self._link_codecs = {ln.name: PeerCodec(gcs_system, gcs_component) for ln in self.links}
        self._gcs = (gcs_system, gcs_component)
        self.vehicles: list[FleetVehicle] = []
        self._by_session: dict[int, FleetVehicle] = {}
        self._waiters: dict[tuple[int, int], asyncio.Future[Any]] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._failure: Exception | None = None
        self._found = asyncio.Event()
        self.events: list[tuple[VehicleSession | None, Event]] = []  # link-level events, for the log
        self.frame = CommonFrame(0)
        self._batch: AccelSetpointBatch | None = None
        self._pos = np.zeros((0, 3))
        self._vel = np.zeros((0, 3))
        self._stamp_s = np.zeros(0)
        self._rx_s = np.zeros(0)
        #: When each vehicle's latest setpoint left [s, :attr:`now`'s time base; NaN: none yet].
        self.setpoint_sent_s = np.zeros(0)
        self._samples = np.zeros(0, dtype=np.int64)
        # every vehicle's clock fit, (offset, rate, ref) per row (VehicleClock.bind), and its
        # latest HEARTBEAT's mode and armed flag: snapshots read them without a per-vehicle loop
        self._clock_tab = np.zeros((0, 3))
        self._mode: list[str] = []
        self._armed = np.zeros(0, dtype=bool)
        self._sample_waiter: asyncio.Future[None] | None = None
        self._shared_port: list[bool] = []  # per vehicle: behind a shared (udpin) port
        # LOCAL_POSITION_NED samples not yet in the arrays: index -> (t_ms, x, y, z, vx, vy, vz,
        # rx_s); applied in one vectorised assignment when the arrays are read (state()).
        self._pending: dict[int, tuple[float, ...]] = {}
        # (link, peer) -> the vehicle and parser behind it, for the LOCAL_POSITION_NED fast path
        self._hot: dict[tuple[str, object], tuple[FleetVehicle, PeerCodec]] = {}
        # Fast-path LOCAL_POSITION_NED frames waiting to be decoded together, once per pass of
        # the event loop (_flush_rx): the frames, one (vehicle, codec, link, peer, datagram,
        # frame end, rx_s) row each, and their vehicles' indices (one frame per vehicle).
        self._rx_frames: list[bytes] = []
        self._rx_rows: list[tuple[FleetVehicle, PeerCodec, Link, object, bytes, int, float]] = []
        self._rx_in: set[int] = set()
        # samples that no state() has taken yet: how many, and the first one's reception time
        self._fresh = 0
        self._fresh_first_s = math.inf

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
            if self._forward is not None:
                self.mirror = TrafficMirror(self._forward)
        except BaseException:
            for link in opened:
                await link.close()
            raise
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
        self._flush_rx_soon()  # the last pass's frames, into the tlog before it closes
        if self.tlog is not None:
            self.tlog.close()
        if self.mirror is not None:
            self.mirror.close()
        crashed = [r for r in results if isinstance(r, Exception) and not isinstance(r, asyncio.CancelledError)]
        if crashed and exc[0] is None:
            raise crashed[0]

    async def sleep(self, seconds: float) -> None:
        """Sleep (a seam for tests; the fleet's timers keep running)."""
        await asyncio.sleep(seconds)

    # ------------------------------------------------------------------ bytes in
    def _accept(self, link: str, sysid: int, compid: int) -> bool:
        if self.vehicles:
            return False  # after discovery the fleet is fixed; newcomers are reported
        if isinstance(self.expected, list):
            return sysid in self.expected
        return True

    def _receiver(self, link: Link) -> Callable[[bytes, object], None]:
        def receive(data: bytes, peer: object) -> None:
            try:
                self._on_data(link, data, peer)
            except Exception as exc:  # a bug here must not pass silently: state() raises it
                self._failure = exc
        return receive

    def _on_data(self, link: Link, data: bytes, peer: object) -> None:
        now = self.now()
        if self.mirror is not None:
            self.mirror.send(data)
        hot = self._hot.get((link.name, peer))
        if hot is not None:
            vehicle, codec = hot
            if vehicle.index in self._rx_in:
                self._flush_rx()  # its previous datagram first: each vehicle's order holds
            if not codec.codec.buf_len():  # else a partial frame is pending in pymavlink
                session = vehicle.session
                got = fastparse.local_position_frame(data, session.sysid, session.compid)
                if got is not None:
                    self._queue_rx(vehicle, codec, link, peer, data, got, now)
                    return
            data = self._hot_local_position(vehicle, codec, data, now)
            if not data:
                return
        self._general(link, data, peer, now)

    def _general(self, link: Link, data: bytes, peer: object, now: float) -> None:
        """Bytes from ``peer`` through pymavlink and the demux (every datagram off the fast path)."""
        msgs = self.demux.messages(link.name, peer, data)
        if self.tlog is not None:
            wall = time.time()
            for msg in msgs:
                self.tlog.write(msg.get_msgbuf(), wall)
        before = len(self.demux.sessions)
        touched: VehicleSession | None = None
        for session, ev in self.demux.route(link.name, peer, msgs, now):
            self._on_event(session, ev, flush=False)
            if session is not None and session is not touched:
                if touched is not None:
                    self._flush(touched)
                touched = session
        if touched is not None:
            self._flush(touched)  # once per datagram, not per event
            vehicle = self._by_session.get(id(touched))
            if vehicle is not None and self.demux.peer_of.get(vehicle.key) == peer:
                # this peer is a fleet vehicle's: its LOCAL_POSITION_NED may take the fast path
                self._hot[(link.name, peer)] = (vehicle, self.demux.codec_for(link.name, peer))
        if len(self.demux.sessions) != before or self.demux.duplicates:
            self._found.set()

    def _hot_local_position(self, vehicle: FleetVehicle, codec: PeerCodec, data: bytes, now: float,
                            *, counted: bool = False) -> bytes:
        """Take the LOCAL_POSITION_NED frames at the start of ``data`` from ``vehicle``'s peer
        without message objects or routing; return the rest for the general path.

        Same effects as the general path: the codec's counters and sequence gaps, the
        session's clock and ``local_position``, the fleet's arrays, the tlog. A frame that is
        not a whole, CRC-checked LOCAL_POSITION_NED of this vehicle goes the general way
        (where a bad CRC is counted and dropped). ``counted``: the first frame was counted as a
        new sample when :meth:`_queue_rx` queued it."""
        if codec.codec.buf_len():
            return data  # a partial frame is pending in pymavlink: keep the stream in order
        session = vehicle.session
        sysid, compid = session.sysid, session.compid
        tlog = self.tlog
        wall = time.time() if tlog is not None else 0.0
        taken = False
        while data:
            r = fastparse.local_position(data)
            if r is None or r[0] != sysid or r[1] != compid:
                break
            _, _, seq, f, end = r
            codec.count_fast(end, sysid, compid, seq)
            if tlog is not None:
                tlog.write(data[:end], wall)
            pos, vel = (f[1], f[2], f[3]), (f[4], f[5], f[6])
            for ev in session.take_local_position(f[0], pos, vel, now):
                self._on_event(session, ev, flush=False)  # a reboot, before the position
            # as _on_event, without the event (``counted``: the first one was, when it was queued)
            self._note_position(vehicle, f[0], pos, vel, now, fresh=not (counted and not taken))
            data = data[end:]
            taken = True
        if data:
            # the other hot telemetry coalesced behind it (GLOBAL_POSITION_INT, HEARTBEAT, ...):
            # decoded by fastparse.scan and given to the session without the demux's routing
            msgs, _ = fastparse.scan(data)
            used = 0
            for msg in msgs:
                if msg._sys != sysid or msg._comp != compid:
                    break
                n = len(msg._buf)
                codec.count_fast(n, sysid, compid, msg._seq)
                if tlog is not None:
                    tlog.write(msg._buf, wall)
                for ev in session.receive_message(msg, now):
                    self._on_event(session, ev, flush=False)
                used += n
            if used:
                data = data[used:]
                taken = True
        if taken:
            self.demux.heard(vehicle.key, now)
            self._flush(session)
        return data

    def _note_position(self, vehicle: FleetVehicle, time_boot_ms: int, pos: tuple[float, float, float],
                       vel: tuple[float, float, float], rx_s: float, *, fresh: bool = True) -> None:
        """A new LOCAL_POSITION_NED of ``vehicle``: pending for the arrays, counted, waiters woken
        (``fresh``: also counted as new for the setpoint loop, unless :meth:`_queue_rx` did)."""
        if vehicle.index in self._rx_in:
            self._flush_rx()  # its older sample waits in the batch: the newer one must win
        self._pending[vehicle.index] = (time_boot_ms * 1e-3, pos[0], pos[1], pos[2], vel[0], vel[1], vel[2], rx_s)
        self._samples[vehicle.index] += 1
        vehicle._changed.set()
        if fresh:
            self._fresh_sample(rx_s)

    def _fresh_sample(self, rx_s: float) -> None:
        if not self._fresh:
            self._fresh_first_s = rx_s
        self._fresh += 1
        waiter = self._sample_waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def _queue_rx(self, vehicle: FleetVehicle, codec: PeerCodec, link: Link, peer: object, data: bytes,
                  got: tuple[bytes, int], now: float) -> None:
        """Queue a checked fast-path LOCAL_POSITION_NED frame for :meth:`_flush_rx`: at the end
        of this event-loop pass (after the receive callbacks of the same wake-up), at once
        without a running loop, and in any case before :meth:`state` reads the arrays."""
        loop = asyncio._get_running_loop()
        if loop is not None and not self._rx_frames:
            loop.call_soon(self._flush_rx_soon)
        self._rx_frames.append(got[0])
        self._rx_rows.append((vehicle, codec, link, peer, data, got[1], now))
        self._rx_in.add(vehicle.index)
        self._fresh_sample(now)
        if loop is None:
            self._flush_rx()

    def _flush_rx_soon(self) -> None:
        try:
            self._flush_rx()
        except Exception as exc:  # as in the receive callback: state() raises it
            self._failure = exc

    def _flush_rx(self) -> None:
        """Decode the queued LOCAL_POSITION_NED frames in one NumPy batch, with the effects of
        :meth:`_hot_local_position` on each: the fleet's arrays, each session's
        ``local_position`` and clock, the codec's counters and sequence gaps, the tlog; then
        the rest of each datagram (GLOBAL_POSITION_INT, HEARTBEAT, ... coalesced behind it).

        One vehicle has at most one frame here (:meth:`_on_data` flushes before a second), and
        the general path's pending samples are applied first (they are older), so the newest
        sample of every vehicle wins as if each datagram had been handled on arrival.
        """
        frames, rows = self._rx_frames, self._rx_rows
        if not frames:
            return
        self._rx_frames, self._rx_rows = [], []
        self._rx_in.clear()
        n = len(frames)
        if n < _BATCH_MIN_FRAMES:  # a few frames: the per-datagram path is cheaper than NumPy
            for vehicle, codec, link, peer, data, _, now in rows:
                rest = self._hot_local_position(vehicle, codec, data, now, counted=True)
                if rest:
                    self._general(link, rest, peer, now)
            return
        self._apply_pending()
        a = np.frombuffer(b"".join(frames), dtype=fastparse.LPN_FRAME)
        vehicles = [r[0] for r in rows]
        idx = np.fromiter([v.index for v in vehicles], dtype=np.intp, count=n)
        rx = np.fromiter([r[6] for r in rows], dtype=np.float64, count=n)
        t_ms = a["time_boot_ms"]
        self._stamp_s[idx] = t_ms * 1e-3
        self._pos[idx] = a["pos"]
        self._vel[idx] = a["vel"]
        self._rx_s[idx] = rx
        self._samples[idx] += 1
        raw = np.empty(n, dtype=_RAW_LPN)
        flat = raw.view(_RAW_LPN_BLOCKS)
        flat["time_boot_ms"] = t_ms
        flat["pos"] = a["pos"]
        flat["vel"] = a["vel"]
        flat["rx"] = rx
        raws: list[tuple[Any, ...]] = raw.tolist()  # type: ignore[assignment]  # a structured array: tuples
        sessions = [v.session for v in vehicles]
        for j in store_local_positions(sessions, raws):
            self._on_clock_events(sessions[j], sessions[j].clock_sample(raws[j][0], raws[j][7]))
        for (vehicle, codec, _, _, _, end, _), seq in zip(rows, a["seq"].tolist(), strict=True):
            codec.count_fast(end, vehicle.session.sysid, vehicle.session.compid, seq)
            vehicle._changed.set()
        self.demux.heard_many([v.key for v in vehicles], rx.tolist())
        if self.tlog is not None:
            self.tlog.write_many([r[4] if r[5] == len(r[4]) else r[4][: r[5]] for r in rows], self._wall_times(rx))
        # behind the position: GLOBAL_POSITION_INT (due with one in four at 20 / 5 Hz) straight
        # to the session, then whatever follows the general way (each vehicle's order kept)
        rests = []
        gpi_frames: list[bytes] = []
        gpi_rx: list[float] = []
        for vehicle, codec, link, peer, data, end, now in rows:
            if end == len(data):
                continue
            session = vehicle.session
            got = fastparse.global_position_at(data, end, session.sysid, session.compid)
            if got is not None:
                fields, g_end = got
                codec.count_fast(g_end - end, session.sysid, session.compid, data[end + 4])
                gpi_frames.append(data[end:g_end])
                gpi_rx.append(now)
                self._on_clock_events(session, session.take_global_position(fields, now))
                end = g_end
            if end < len(data):
                rests.append((vehicle, codec, link, peer, data[end:], now))
        if gpi_frames and self.tlog is not None:
            self.tlog.write_many(gpi_frames, self._wall_times(np.asarray(gpi_rx)))
        for vehicle, codec, link, peer, rest, now in rests:
            rest = self._hot_local_position(vehicle, codec, rest, now)
            if rest:
                self._general(link, rest, peer, now)

    def _on_clock_events(self, session: VehicleSession, events: list[Event]) -> None:
        """What a session's clock found in a timestamp (a reboot, rarely anything)."""
        for ev in events:
            self._on_event(session, ev, flush=False)
        if events:
            self._flush(session)

    def _wall_times(self, gcs_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """UNIX times [s] of ground-station times [s, :attr:`now`'s time base] (for the tlog)."""
        return time.time() - (self.now() - gcs_s)

    def _on_event(self, session: VehicleSession | None, ev: Event, *, flush: bool = True) -> None:
        if session is None:
            self.events.append((None, ev))
            return
        vehicle = self._by_session.get(id(session))
        if type(ev) is LocalPosition:  # the bulk of the traffic first
            if vehicle is not None:
                self._note_position(vehicle, ev.time_boot_ms, ev.pos_ned_m, ev.vel_ned_mps, ev.rx_time_s)
        elif isinstance(ev, CommandFinished | ParamFinished):  # parameter tokens are negative
            fut = self._waiters.pop((id(session), ev.token), None)
            if fut is not None and not fut.done():
                fut.set_result(ev)
        elif vehicle is not None:
            i = vehicle.index
            if isinstance(ev, GpsGlobalOrigin):
                if self.frame.origin is None and i == 0:  # default: the leader's origin
                    self.frame.set_common_origin(ev.lat_deg, ev.lon_deg, ev.alt_m)
                self.frame.set_vehicle_origin(i, ev.lat_deg, ev.lon_deg, ev.alt_m)
            if isinstance(ev, Heartbeat):
                self._mode[i] = ev.mode
                self._armed[i] = ev.armed
            if isinstance(ev, Heartbeat | GpsGlobalOrigin):
                vehicle._changed.set()
        if flush:
            self._flush(session)

    # ------------------------------------------------------------------ bytes out
    @staticmethod
    def _behind_shared_port(link: Link) -> bool:
        """Whether ``link`` (or the link it wraps) is a shared ``udpin`` port, where a vehicle is
        reached at the peer it sends from rather than at the link's own remote."""
        return isinstance(getattr(link, "inner", link), UdpInLink)

    def _peer_for(self, key: VehicleKey, link: Link) -> object:
        return self.demux.peer_of.get(key) if self._behind_shared_port(link) else None

    def _flush(self, session: VehicleSession) -> None:
        if not session.has_data_to_send:
            return
        frames = session.data_to_send()
        key = self.demux.key_of(session)
        link = self._link_by_name[key[0]]
        peer = self._peer_for(key, link)
        data = b"".join(frames)
        link.send(data, peer)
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
                next_hb = now + self.heartbeat_period_s / self._clock_speed()
                for k, link in enumerate(self.links, 1):
                    frame = gcs_heartbeat(self._link_codecs[link.name])
                    link.send(frame)
                    if self.tlog is not None:
                        self.tlog.write(frame, time.time())
                    if k % _TIMER_CHUNK == 0:
                        await asyncio.sleep(0)
            do_sync = now >= next_sync
            if do_sync:
                next_sync = now + self.timesync_period_s
            for k, session in enumerate(list(self.demux.sessions.values()), 1):
                if k % _TIMER_CHUNK == 0:
                    await asyncio.sleep(0)
                    now = self.now()
                if do_sync and id(session) in self._by_session:
                    session.timesync(self.now())  # stamped when it leaves (a round trip's start)
                for ev in session.poll(now):
                    self._on_event(session, ev)
                self._flush(session)
            await asyncio.sleep(self.poll_period_s)

    def _clock_speed(self) -> float:
        """How much faster than ours the fastest vehicle clock runs (a simulator's speed-up;
        1 for real vehicles, within 1..100): our HEARTBEAT goes out once per
        :attr:`heartbeat_period_s` of *vehicle* time, so that a GCS-loss failsafe timeout (in
        vehicle seconds) never sees a gap the ground station did not make."""
        rates = self._clock_tab[:, 1] if len(self._clock_tab) else ()
        fast = max((r for r in rates if math.isfinite(r)), default=1.0)
        return min(max(fast, 1.0), 100.0)

    def _register(self, vehicle: FleetVehicle, pending: PendingCommand | ParamOp) -> asyncio.Future[Any]:
        session = vehicle.session
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._waiters[(id(session), pending.token)] = fut
        self._flush(session)
        return fut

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
        errors = {ln.name: getattr(ln, "inner", ln).last_error for ln in self.links
                  if getattr(ln, "inner", ln).last_error}
        check_discovery(keys, self.expected, self.demux.duplicates, timeout_s=timeout_s,
                        link_errors=errors)
        order = {ln.name: i for i, ln in enumerate(self.links)}
        keys.sort(key=lambda k: (order[k[0]], k[1], k[2]))
        if isinstance(self.expected, list):
            ranked: list[VehicleKey] = []
            for sysid in self.expected:
                k = next(k for k in keys if k[1] == sysid and k not in ranked)
                ranked.append(k)
            keys = ranked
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
        self._by_session.clear()
        self._set_vehicles([old[i] for i in idx])
        return self.vehicles

    def _set_vehicles(self, keys: list[VehicleKey]) -> None:
        n = len(keys)
        self.vehicles = []
        for i, key in enumerate(keys):
            session = self.demux.sessions[key]
            v = FleetVehicle(self, i, key, self._link_by_name[key[0]], session)
            self.vehicles.append(v)
            self._by_session[id(session)] = v
        self._shared_port = [self._behind_shared_port(v.link) for v in self.vehicles]  # for the send loop
        self.frame = CommonFrame(n)
        if self._origin is not None:
            self.frame.set_common_origin(*self._origin)
        self._pending.clear()
        self._hot.clear()
        self._rx_frames, self._rx_rows = [], []
        self._rx_in.clear()
        self._fresh, self._fresh_first_s = 0, math.inf
        self._pos = np.full((n, 3), np.nan)
        self._vel = np.full((n, 3), np.nan)
        self._stamp_s = np.full(n, np.nan)
        self._rx_s = np.full(n, np.nan)
        self.setpoint_sent_s = np.full(n, np.nan)
        self._samples = np.zeros(n, dtype=np.int64)
        self._clock_tab = np.full((n, 3), np.nan)
        self._mode = [""] * n
        self._armed = np.zeros(n, dtype=bool)
        for v in self.vehicles:
            s = v.session
            s.clock.bind(self._clock_tab, v.index)
            if s.heartbeat is not None:
                self._mode[v.index] = s.heartbeat.mode
                self._armed[v.index] = s.heartbeat.armed
            if s.origin is not None:
                self._on_event(s, s.origin)
            if s.local_position is not None:
                self._on_event(s, s.local_position)
        self._batch = AccelSetpointBatch([k[1] for k in keys], [k[2] for k in keys],
                                         gcs_system=self._gcs[0], gcs_component=self._gcs[1])
        for v in self.vehicles:
            v.session.timesync(self.now())
            self._flush(v.session)

    def _collect(self) -> None:
        """Bring every sample received so far into the arrays."""
        self._flush_rx()
        self._apply_pending()

    def _apply_pending(self) -> None:
        """Move the pending LOCAL_POSITION_NED samples into the arrays (one assignment each)."""
        if not self._pending:
            return
        idx = np.fromiter(self._pending.keys(), dtype=np.intp, count=len(self._pending))
        rows = np.array(list(self._pending.values()), dtype=np.float64)
        self._pending.clear()
        self._stamp_s[idx] = rows[:, 0]
        self._pos[idx] = rows[:, 1:4]
        self._vel[idx] = rows[:, 4:7]
        self._rx_s[idx] = rows[:, 7]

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
                jobs.append((v, pending, self._register(v, pending)))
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
            self._collect()
            missing = [v for v in self.vehicles
                       if v.session.origin is None or not np.isfinite(self._stamp_s[v.index])]
            if not missing:
                return
            left = deadline - self.now()
            if left <= 0:
                names = ", ".join(f"{v.name} ({'no origin' if v.session.origin is None else 'no position'})"
                                  for v in missing)
                raise DiscoveryError(f"not ready after {timeout_s:g} s: {names}")
            await missing[0]._wait_change(min(left, 0.5))

    async def for_each(self, action: Callable[[FleetVehicle], Awaitable[object]]) -> None:
        """Run an async action on every vehicle concurrently (``fleet.for_each(lambda v: v.arm())``)."""
        await asyncio.gather(*(action(v) for v in self.vehicles))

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
        local = self.frame.vectors_to_local(a)
        vel_local = None if vel is None else self.frame.vectors_to_local(vel)
        rows = np.flatnonzero(send)
        if not rows.size:
            return
        # the vehicles whose telemetry is oldest first: theirs has waited longest
        rows = rows[np.argsort(self._rx_s[rows], kind="stable")]
        t = self.vehicle_times_s(now)[rows]
        tms = np.where(np.isfinite(t), np.nan_to_num(t) * 1000.0, 0.0).astype(np.int64)
        vehicles = self.vehicles
        chosen = [vehicles[i] for i in rows.tolist()]
        codecs = [v.session.codec.codec for v in chosen]
        buf = self._batch.encode_buffer(local[rows], tms, [c.seq for c in codecs], rows=rows,
                                        vel_ned_mps=None if vel_local is None else vel_local[rows])
        peer_of = self.demux.peer_of
        shared = self._shared_port
        clock = self.now
        frames = [buf[j * FRAME_LEN : (j + 1) * FRAME_LEN] for j in range(len(chosen))]
        sent = []
        for v, frame, codec in zip(chosen, frames, codecs, strict=True):
            # a shared (udpin) port sends to the vehicle's peer, any other link to its own remote
            v.link.send(frame, peer_of.get(v.key) if shared[v.index] else None)
            sent.append(clock())
            codec.seq = (codec.seq + 1) % 256
        self.setpoint_sent_s[rows] = sent
        if self.tlog is not None:
            self.tlog.write_many(frames, self._wall_times(np.asarray(sent)))

    def check_alive(self) -> None:
        """Raise :class:`LinkError` if receiving or the timers failed (the fleet would fly blind)."""
        if self._failure is not None:
            raise LinkError(f"fleet receive failed: {self._failure!r}") from self._failure
        for task in self._tasks:
            if task.done() and not task.cancelled() and task.exception() is not None:
                raise LinkError(f"fleet task {task.get_name()!r} died: {task.exception()!r}") from task.exception()

    def state(self) -> FleetState:
        """Snapshot of positions, velocities and ages in the common frame (see :class:`FleetState`).

        Raises :class:`LinkError` if a reader or timer task died.
        """
        self.check_alive()
        self._collect()
        self._fresh, self._fresh_first_s = 0, math.inf
        now = self.now()
        tab = self._clock_tab
        return FleetState(
            pos_ned_m=self.frame.to_common(self._pos),
            vel_ned_mps=self.frame.vectors_to_common(self._vel.copy()),  # not a view: the arrays move on
            age_s=self.vehicle_times_s(now) - self._stamp_s,
            stamp_s=self._stamp_s.copy(),
            rx_age_s=now - self._rx_s,
            mode=list(self._mode),
            armed=self._armed.copy(),
            time_s=now,
            samples=self._samples.copy(),
            clock_rate=np.where(np.isfinite(tab[:, 1]) & (tab[:, 1] > 0), tab[:, 1], 1.0),
        )

    def vehicle_time_s(self, index: int) -> float:
        """Vehicle ``index``'s clock now [s since its boot], estimated (NaN before sync)."""
        t = self.vehicles[index].session.clock.vehicle_time_s(self.now())
        return t if math.isfinite(t) else math.nan

    def vehicle_times_s(self, now_s: float | None = None) -> NDArray[np.float64]:
        """Every vehicle's clock [s since its boot] at ground-station time ``now_s`` (default
        now), estimated from its clock fit; NaN where not synced yet. Shape (N,)."""
        tab = self._clock_tab
        now = self.now() if now_s is None else now_s
        return tab[:, 0] + tab[:, 1] * (now - tab[:, 2])

    def has_new_samples(self) -> bool:
        """True if a LOCAL_POSITION_NED arrived that no :meth:`state` has taken yet."""
        return self._fresh > 0

    @property
    def new_sample_count(self) -> int:
        """LOCAL_POSITION_NED samples received since the last :meth:`state`."""
        return self._fresh

    def oldest_new_sample_s(self) -> float:
        """Reception time [s, :attr:`now`'s time base] of the first LOCAL_POSITION_NED since
        the last :meth:`state` (inf if there is none)."""
        return self._fresh_first_s

    async def wait_samples(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s, ground-station time] for a LOCAL_POSITION_NED that no
        :meth:`state` has taken yet; True if there is one.

        The wake-up comes on the event loop's next pass after the receive callback that parsed
        the sample, so a burst of datagrams read in one pass wakes the waiter once.
        """
        if self._fresh:
            return True
        if timeout_s <= 0:
            return False
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._sample_waiter = fut
        timer = loop.call_later(timeout_s, _resolve, fut)
        try:
            await fut
        finally:
            timer.cancel()
            if self._sample_waiter is fut:
                self._sample_waiter = None
        return self._fresh > 0


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
