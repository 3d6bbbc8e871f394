"""The sans-IO fleet protocol: datagrams in, a telemetry table and events out (h11's shape).

    proto = FleetProtocol(expected=[1, 2, 3])
    proto.receive_data("udp://127.0.0.1:14540", peer, datagram, now_s)   # bytes in
    proto.flush()                                    # once per event-loop pass (see below)
    for session, event in proto.next_events(): ...   # commands finished, vehicles found, ...
    for key, data in proto.data_to_send(): ...       # replies the sessions queued
    snapshot = proto.telemetry(now_s)                # (N, 3) arrays in the common NED frame

No socket, no clock, no event loop: every call takes the ground-station time ``now_s`` [s].
:class:`~gcs_swarm.link.FleetLink` is the asyncio pump around it.

One intake, signed or not: bytes -> frames -> the telemetry table.

* bytes -> frames: the peer's :class:`~.codec.PeerCodec`, for every datagram.
  :meth:`~.codec.PeerCodec.frames` takes the whole frames of the hot telemetry at its start
  (CRC checked; a signed one checked against its sender's key and comes back as its unsigned
  twin), pymavlink the rest; the same messages and counters either way.
* frames -> the table, one route per message kind. A LOCAL_POSITION_NED that starts a datagram
  of a fleet vehicle from its known peer (the bulk of a fleet's downlink) is queued;
  :meth:`FleetProtocol.flush` takes the queue (every reader of the table flushes first) through
  :meth:`~FleetProtocol._take_positions`: many in one NumPy batch, a few one by one as the
  session's handler takes a position (its general twin, ``tests/test_link_fastpath.py``: the
  same effects). Every other frame is
  a message for its vehicle's session (:meth:`~.session.VehicleSession.receive_message`), routed
  by the :class:`~.demux.Demux`, or straight when it comes from a fleet vehicle's known peer.

Every LOCAL_POSITION_NED meets one rule before it reaches the table
(:mod:`gcs_swarm.link.ordering`): the vehicle's clock sees its timestamp first (a reboot), then
the fleet's :class:`~.ordering.PositionGate` drops a sample older than the vehicle's newest and
flags one out of reach of its speed limit; neither reaches the table nor the session's
``local_position``, both are counted per vehicle (:attr:`FleetTelemetry.stale_dropped`,
:attr:`FleetTelemetry.position_jumps`). The batch runs the gate on its arrays at once.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..wire import LPN_FRAME, lpn_record
from ..wire.hot import LOCAL_POSITION_NED
from .anomalies import LinkAnomalies, link_anomalies
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, PeerCodec, message
from .demux import Demux, VehicleKey
from .events import Event, GlobalPosition, GpsGlobalOrigin, Heartbeat, LocalPosition
from .frames import CommonFrame
from .ordering import GateLimits, PositionGate
from .session import VehicleSession
from .signing import LinkSigning

__all__ = ["FleetProtocol", "FleetTelemetry"]

Peer = Hashable

# A decoded LOCAL_POSITION_NED as a session keeps it, (time_boot_ms, x, y, z, vx, vy, vz, rx_s)
# (.tolist() gives those tuples), and the same bytes seen as blocks to fill it column-wise.
_RAW_LPN = np.dtype([("time_boot_ms", "<i8"), ("x", "<f8"), ("y", "<f8"), ("z", "<f8"),
                     ("vx", "<f8"), ("vy", "<f8"), ("vz", "<f8"), ("rx", "<f8")])
_RAW_LPN_BLOCKS = np.dtype({"names": ["time_boot_ms", "pos", "vel", "rx"],
                            "formats": ["<i8", ("<f8", (3,)), ("<f8", (3,)), "<f8"],
                            "offsets": [0, 8, 32, 56], "itemsize": 64})

# Below this many queued LOCAL_POSITION_NED frames, _take_positions takes them one by one (a
# NumPy batch costs ~25 us whatever its size, a frame one by one ~4 us more than batched).
_BATCH_MIN_FRAMES = 8
_LPN_ID = LOCAL_POSITION_NED.msgid
_LPN_FIELDS = LOCAL_POSITION_NED.fields
_LPN_LEN = LPN_FRAME.itemsize  # a whole LOCAL_POSITION_NED frame, its payload untrimmed


@dataclass(frozen=True)
class FleetTelemetry:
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
    stale_dropped : ndarray of int64, shape (N,)
        LOCAL_POSITION_NED samples dropped so far as older than the vehicle's newest (late,
        reordered or duplicated datagrams; :mod:`gcs_swarm.link.ordering`).
    position_jumps : ndarray of int64, shape (N,)
        Samples flagged so far as out of reach of the vehicle's speed limit, not flown on.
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
    stale_dropped: NDArray[np.int64] | None = None
    position_jumps: NDArray[np.int64] | None = None


@dataclass(slots=True)
class _Hot:
    """A fleet vehicle's known peer: where its LOCAL_POSITION_NED may skip the demux."""

    index: int
    key: VehicleKey
    session: VehicleSession
    codec: PeerCodec


# A queued datagram: (its vehicle, link, peer, its frames (PeerCodec.frames: a LOCAL_POSITION_NED
# first), the bytes after them (for the general path), when it arrived [s])
_Queued = tuple[_Hot, str, Peer, list[bytes], bytes, float]


class FleetProtocol:
    """A fleet's MAVLink traffic, sans-IO: sessions, discovery, the telemetry table.

    Parameters
    ----------
    expected : list of int, optional
        The system ids to accept before :meth:`set_vehicles` (default: any vehicle).
    origin : (lat_deg, lon_deg, alt_m), optional
        The common NED frame's origin; default vehicle 0's (the leader's) GPS_GLOBAL_ORIGIN.
    record_frames : bool
        Keep every frame received, for :meth:`received_frames` (a tlog, a mirror).
    hot_path : bool
        Take the frames of fleet vehicles from their known peers without the demux, their
        positions queued for the batch (the default); False sends every datagram through the
        demux, the reference that path must agree with (tests, benchmarks).
    gate : GateLimits, optional
        What a LOCAL_POSITION_NED may move from the last one taken (:mod:`.ordering`; default:
        the order only, no speed limit).
    gcs_system, gcs_component : int
        Our ids.
    session_kwargs : dict, optional
        Extra arguments for new :class:`VehicleSession` s (timeouts, attempts).
    signing : LinkSigning, optional
        MAVLink 2 signing (:mod:`.signing`): every peer's codec checks what it receives before
        any decoder sees it (:meth:`~.codec.PeerCodec.frames`).
    stream_links : iterable of str
        The links whose bytes are a stream (TCP, serial): a frame may continue in the next
        chunk. On every other link each :meth:`receive_data` is a datagram that ends every
        frame: one cut short is dropped and counted, and cannot swallow the next datagram.
    """

    def __init__(self, *, expected: Iterable[int] | None = None,
                 origin: tuple[float, float, float] | None = None, record_frames: bool = False,
                 hot_path: bool = True, gate: GateLimits | None = None, gcs_system: int = GCS_SYSTEM_ID,
                 gcs_component: int = GCS_COMPONENT_ID, session_kwargs: dict[str, Any] | None = None,
                 signing: LinkSigning | None = None, stream_links: Iterable[str] = ()) -> None:
        self._expected = None if expected is None else set(expected)
        self._stream_links = frozenset(stream_links)
        self.gate_limits = gate or GateLimits()
        self._origin = origin
        self.record_frames = record_frames
        self._hot_path = hot_path
        self.signing = signing
        self.demux = Demux(accept=self._accept, gcs_system=gcs_system, gcs_component=gcs_component,
                           session_kwargs=session_kwargs, signing=signing)
        #: Link-level events so far (unknown systems, duplicates), for the flight log.
        self.link_events: list[Event] = []
        self._events: list[tuple[VehicleSession | None, Event]] = []
        self._outgoing: list[VehicleSession] = []
        self._rx_log: list[tuple[bytes, float]] = []
        self._changed: set[int] = set()
        self._found = False
        self._keys: list[VehicleKey] = []
        self._sessions: list[VehicleSession] = []
        self._index: dict[int, int] = {}  # id(session) -> fleet index
        self._hot: dict[tuple[str, Peer], _Hot] = {}
        self._hot_at: dict[int, tuple[str, Peer]] = {}  # fleet index -> its one hot (link, peer)
        self._queue: list[_Queued] = []
        self._queued: set[int] = set()
        self.set_vehicles([])

    # ------------------------------------------------------------------ the fleet
    def _accept(self, link: str, sysid: int, compid: int) -> bool:
        if self._keys:
            return False  # after discovery the fleet is fixed; newcomers are reported
        return self._expected is None or sysid in self._expected

    @property
    def vehicles(self) -> list[VehicleKey]:
        """The fleet's vehicles in order (empty before :meth:`set_vehicles`)."""
        return list(self._keys)

    def session(self, index: int) -> VehicleSession:
        """Vehicle ``index``'s session."""
        return self._sessions[index]

    def set_vehicles(self, keys: Sequence[VehicleKey]) -> None:
        """Fix the fleet: vehicle ``i`` is the session registered as ``keys[i]``. The table
        starts again from what each session already knows (origin, latest position)."""
        self.flush()
        sessions = [self.demux.sessions[k] for k in keys]
        n = len(sessions)
        self._keys = list(keys)
        self._sessions = sessions
        self._index = {id(s): i for i, s in enumerate(sessions)}
        self._hot.clear()
        self._hot_at.clear()
        self.frame = CommonFrame(n)
        if self._origin is not None:
            self.frame.set_common_origin(*self._origin)
        self._pending: dict[int, tuple[float, ...]] = {}
        self._pos = np.full((n, 3), np.nan)
        self._vel = np.full((n, 3), np.nan)
        self._stamp_s = np.full(n, np.nan)
        self._rx_s = np.full(n, np.nan)
        self._samples = np.zeros(n, dtype=np.int64)
        # every vehicle's clock fit, (offset, rate, ref) per row (VehicleClock.bind), and its
        # latest HEARTBEAT's mode and armed flag: snapshots read them without a per-vehicle loop
        self._clock_tab = np.full((n, 3), np.nan)
        self._mode = [""] * n
        self._armed = np.zeros(n, dtype=bool)
        self._fresh = 0
        self._fresh_first_s = math.inf
        self._gate = PositionGate(n, self.gate_limits)
        for i, s in enumerate(sessions):
            s.clock.bind(self._clock_tab, i)
            s.bind_gate(self._gate, i)  # its order and counters so far come along
            if s.heartbeat is not None:
                self._mode[i] = s.heartbeat.mode
                self._armed[i] = s.heartbeat.armed
            if s.origin is not None:
                self._set_origin(i, s.origin)
            lpn = s.local_position
            if lpn is not None:
                self._note_position(i, lpn.time_boot_ms, lpn.pos_ned_m, lpn.vel_ned_mps, lpn.rx_time_s)
        self._changed.clear()

    @property
    def hot_path(self) -> bool:
        """Whether fleet vehicles' telemetry may take the hot path (see :meth:`set_hot_path`)."""
        return self._hot_path

    def set_hot_path(self, enabled: bool) -> None:
        """Take the hot path or not from now on (off: every datagram goes the general way, where
        each frame's signature, or its absence, is seen: provisioning confirms with it)."""
        self.flush()
        self._hot_path = enabled
        if not enabled:
            self._hot.clear()

    # ------------------------------------------------------------------ bytes in
    def receive_data(self, link: str, peer: Peer, data: bytes, now_s: float) -> bool:
        """Take one datagram that arrived on ``link`` from ``peer`` at ``now_s``.

        Returns True when it was queued (its LOCAL_POSITION_NED waits for :meth:`flush`, which
        the caller should run once it has read everything that arrived together).
        """
        hot = self._hot.get((link, peer))
        if hot is None:
            self._general(link, peer, data, now_s)
            return False
        if hot.index in self._queued:
            self.flush()  # its previous datagram first: each vehicle's order holds
        session = hot.session
        frames, off = hot.codec.frames(data, (session.sysid, session.compid))
        rest = data[off:] if off else data
        if frames:
            first = frames[0]
            if first[7] == _LPN_ID and not first[8] and not first[9] and len(first) <= _LPN_LEN:
                # its position first, the bulk of a fleet's downlink: decoded with the others
                # of this event-loop pass (flush), the rest of the datagram after it
                self._queue.append((hot, link, peer, frames, rest, now_s))
                self._queued.add(hot.index)
                self._fresh_sample(now_s)
                return True
            self._take_messages(hot, frames, now_s)
        if rest:
            self._general(link, peer, rest, now_s)
        return False

    def flush(self) -> None:
        """Decode the queued datagrams (:meth:`receive_data` returned True for them): their
        positions together (:meth:`_take_positions`), then the rest of each, in its order."""
        if not self._queue:
            return
        rows, self._queue = self._queue, []
        self._queued.clear()
        self._take_positions(rows)
        for hot, link, peer, frames, rest, now_s in rows:
            if len(frames) > 1:
                self._take_messages(hot, frames[1:], now_s)
            if rest:
                self._general(link, peer, rest, now_s)

    def _general(self, link: str, peer: Peer, data: bytes, now_s: float) -> None:
        """Bytes through the peer's parser and the demux (every datagram off the hot path)."""
        demux = self.demux
        msgs = demux.messages(link, peer, data, now_s)
        if link not in self._stream_links:
            demux.codec_for(link, peer).end_datagram()  # a datagram ends every frame
        if self.record_frames:
            self._rx_log.extend((bytes(m.get_msgbuf()), now_s) for m in msgs)
        before = len(demux.sessions)
        touched: VehicleSession | None = None
        for session, ev in demux.route(link, peer, msgs, now_s):
            self._on_event(session, ev)
            if session is not None and session is not touched:
                if touched is not None:
                    self._note_outgoing(touched)
                touched = session
        if touched is not None:
            self._note_outgoing(touched)  # once per datagram, not per event
            i = self._index.get(id(touched))
            if i is not None and self._hot_path and demux.peer_of.get(self._keys[i]) == peer:
                # this peer is a fleet vehicle's: its LOCAL_POSITION_NED may take the hot path,
                # and only from here (a vehicle that moved must not stay hot at its old address,
                # where anyone could then feed it positions past the demux's duplicate check)
                where = (link, peer)
                old = self._hot_at.get(i)
                if old is not None and old != where:
                    self._hot.pop(old, None)
                self._hot_at[i] = where
                self._hot[where] = _Hot(i, self._keys[i], touched, demux.codec_for(link, peer))
        if len(demux.sessions) != before or demux.duplicates:
            self._found = True

    def _take_messages(self, hot: _Hot, frames: list[bytes], now_s: float) -> None:
        """Frames of ``hot``'s vehicle from its known peer (:meth:`PeerCodec.frames`) into its
        session, as messages decoded by their layouts: what the general path does with them
        after the demux routed them here (the peer is the vehicle's, so there is nothing to
        route), the one route of every message kind but the queued positions'."""
        session = hot.session
        if self.record_frames:
            self._rx_log.extend((f, now_s) for f in frames)
        on_event = self._on_event
        for f in frames:
            for ev in session.receive_message(message(f), now_s):
                on_event(session, ev)
        self.demux.heard(hot.key, now_s)
        self._note_outgoing(session)

    def _take_positions(self, rows: list[_Queued]) -> None:
        """The LOCAL_POSITION_NED at the start of each queued datagram, into the sessions and
        the table: many in one NumPy batch (:meth:`_take_positions_batch`, the fast path), a
        few one by one (:meth:`_take_position`, its general twin). Both have the effects of the
        general path on each datagram as it arrived (``tests/test_link_fastpath.py``)."""
        if len(rows) >= _BATCH_MIN_FRAMES:
            self._take_positions_batch(rows)
            return
        for hot, _, _, frames, _, now_s in rows:
            self._take_position(hot, frames[0], now_s)

    def _take_position(self, hot: _Hot, frame: bytes, now_s: float) -> None:
        """One LOCAL_POSITION_NED frame of ``hot``'s vehicle, as its session's handler takes it
        (:meth:`~.session.VehicleSession.take_local_position`: the clock, then the gate), then
        into the table; counted as fresh when it was queued."""
        f = _LPN_FIELDS(frame, 0, len(frame))
        pos, vel = (f[1], f[2], f[3]), (f[4], f[5], f[6])
        session = hot.session
        if self.record_frames:
            self._rx_log.append((frame, now_s))
        took, events = session.take_local_position(f[0], pos, vel, now_s)
        for ev in events:
            self._on_event(session, ev)  # a reboot, before the position
        if took:  # else late or out of reach: the gate counted it
            self._note_position(hot.index, f[0], pos, vel, now_s, fresh=False)
        self.demux.heard(hot.key, now_s)
        self._note_outgoing(session)

    def _take_positions_batch(self, rows: list[_Queued]) -> None:
        """:meth:`_take_positions` for many: the frames decoded together, with the effects of
        :meth:`_take_messages` on each (the table, each session's ``local_position`` and
        clock, the frames kept).

        One vehicle has at most one frame here (:meth:`receive_data` flushes before a second),
        and the general path's pending samples are applied first (they are older), so the
        newest sample of every vehicle wins as if each datagram had been handled on arrival.
        As there, each clock sees its timestamp first (a reboot restarts the gate's order),
        then the gate takes or drops the samples, all at once (:meth:`PositionGate.admit_many`).
        """
        self._apply_pending()
        n = len(rows)
        firsts = [r[3][0] for r in rows]
        a = np.frombuffer(b"".join(map(lpn_record, firsts)), dtype=LPN_FRAME)
        hots = [r[0] for r in rows]
        idx = np.fromiter([h.index for h in hots], dtype=np.intp, count=n)
        rx = np.fromiter([r[5] for r in rows], dtype=np.float64, count=n)
        t_ms = a["time_boot_ms"]
        raw = np.empty(n, dtype=_RAW_LPN)
        flat = raw.view(_RAW_LPN_BLOCKS)
        flat["time_boot_ms"] = t_ms
        flat["pos"] = a["pos"]
        flat["vel"] = a["vel"]
        flat["rx"] = rx
        raws: list[tuple[Any, ...]] = raw.tolist()  # type: ignore[assignment]  # a structured array: tuples
        epochs = []
        for hot, row in zip(hots, raws, strict=True):
            session = hot.session
            if session.clock_due(row[0], row[7]):
                self._on_clock_events(session, session.clock_sample(row[0], row[7]))
            epochs.append(session.clock.reboots)
        ok = self._gate.admit_many(idx, t_ms, flat["pos"], np.array(epochs, dtype=np.int64))
        taken, a_pos, a_vel = idx, a["pos"], a["vel"]
        if ok.all():
            for hot, row in zip(hots, raws, strict=True):
                hot.session.store_local_position(row)
        else:  # late or out of reach: counted by the gate, neither in the table nor the session
            for j in np.flatnonzero(ok).tolist():
                hots[j].session.store_local_position(raws[j])
            taken, t_ms, rx, a_pos, a_vel = idx[ok], t_ms[ok], rx[ok], a_pos[ok], a_vel[ok]
        self._stamp_s[taken] = t_ms * 1e-3
        self._pos[taken] = a_pos
        self._vel[taken] = a_vel
        self._rx_s[taken] = rx
        self._samples[taken] += 1
        self._changed.update(taken.tolist())
        self.demux.heard_many([h.key for h in hots], [r[5] for r in rows])
        if self.record_frames:
            self._rx_log.extend((f, r[5]) for f, r in zip(firsts, rows, strict=True))

    def _on_clock_events(self, session: VehicleSession, events: list[Event]) -> None:
        """What a session's clock found in a timestamp (a reboot, rarely anything)."""
        for ev in events:
            self._on_event(session, ev)
        if events:
            self._note_outgoing(session)

    def _on_event(self, session: VehicleSession | None, ev: Event) -> None:
        if session is None:
            self.link_events.append(ev)
            self._events.append((None, ev))
            return
        i = self._index.get(id(session))
        if type(ev) is LocalPosition:  # the bulk of the traffic first
            if i is not None:
                self._note_position(i, ev.time_boot_ms, ev.pos_ned_m, ev.vel_ned_mps, ev.rx_time_s)
            return
        if type(ev) is GlobalPosition:
            return  # the session keeps it (global_position); the batch makes none
        self._events.append((session, ev))
        if i is None:
            return
        if isinstance(ev, GpsGlobalOrigin):
            self._set_origin(i, ev)
            self._changed.add(i)
        elif isinstance(ev, Heartbeat):
            self._mode[i] = ev.mode
            self._armed[i] = ev.armed
            self._changed.add(i)

    def _set_origin(self, i: int, ev: GpsGlobalOrigin) -> None:
        if self.frame.origin is None and i == 0:  # default: the leader's origin
            self.frame.set_common_origin(ev.lat_deg, ev.lon_deg, ev.alt_m)
        self.frame.set_vehicle_origin(i, ev.lat_deg, ev.lon_deg, ev.alt_m)

    def _note_position(self, i: int, time_boot_ms: int, pos: tuple[float, float, float],
                       vel: tuple[float, float, float], rx_s: float, *, fresh: bool = True) -> None:
        """A new LOCAL_POSITION_NED of vehicle ``i``: pending for the table, counted, changed
        (``fresh``: also counted as new for the setpoint loop, unless the queue did)."""
        if i in self._queued:
            self.flush()  # its older sample waits in the queue: the newer one must win
        self._pending[i] = (time_boot_ms * 1e-3, pos[0], pos[1], pos[2], vel[0], vel[1], vel[2], rx_s)
        self._samples[i] += 1
        self._changed.add(i)
        if fresh:
            self._fresh_sample(rx_s)

    def _fresh_sample(self, rx_s: float) -> None:
        if not self._fresh:
            self._fresh_first_s = rx_s
        self._fresh += 1

    def _note_outgoing(self, session: VehicleSession) -> None:
        if session.has_data_to_send:
            self._outgoing.append(session)

    def _apply_pending(self) -> None:
        """Move the pending LOCAL_POSITION_NED samples into the table (one assignment each)."""
        if not self._pending:
            return
        idx = np.fromiter(self._pending.keys(), dtype=np.intp, count=len(self._pending))
        rows = np.array(list(self._pending.values()), dtype=np.float64)
        self._pending.clear()
        self._stamp_s[idx] = rows[:, 0]
        self._pos[idx] = rows[:, 1:4]
        self._vel[idx] = rows[:, 4:7]
        self._rx_s[idx] = rows[:, 7]

    # ------------------------------------------------------------------ what comes out
    def next_events(self) -> list[tuple[VehicleSession | None, Event]]:
        """The events since the last call, in order, with their session (None: link-level),
        except the positions (LocalPosition is in the table, GlobalPosition in the session)."""
        out = self._events
        if out:
            self._events = []
        return out

    @property
    def has_output(self) -> bool:
        """Whether any of :meth:`next_events`, :meth:`data_to_send`, :meth:`received_frames`,
        :meth:`take_changed` or :meth:`take_found` has something."""
        return bool(self._events or self._outgoing or self._changed or self._found or self._rx_log)

    def data_to_send(self) -> list[tuple[VehicleKey, list[bytes]]]:
        """The frames the sessions touched by received data want to send, per vehicle key."""
        sessions = self._outgoing
        if not sessions:
            return []
        self._outgoing = []
        out = []
        for session in sessions:
            if session.has_data_to_send:
                out.append((self.demux.key_of(session), session.data_to_send()))
        return out

    def received_frames(self) -> list[tuple[bytes, float]]:
        """The frames taken since the last call with their arrival times [s], when
        ``record_frames`` (each vehicle's in order; queued ones once :meth:`flush` took them)."""
        out, self._rx_log = self._rx_log, []
        return out

    def take_changed(self) -> set[int]:
        """The vehicles whose heartbeat, origin or position changed since the last call."""
        out, self._changed = self._changed, set()
        return out

    def take_found(self) -> bool:
        """Whether a new vehicle or a duplicate appeared since the last call."""
        found, self._found = self._found, False
        return found

    # ------------------------------------------------------------------ the table
    @property
    def fresh_samples(self) -> int:
        """LOCAL_POSITION_NED samples received since the last :meth:`telemetry` (a queued one
        counts on arrival, before the gate saw it: at worst one wake-up too many)."""
        return self._fresh

    @property
    def oldest_fresh_s(self) -> float:
        """Arrival [s] of the first LOCAL_POSITION_NED since the last :meth:`telemetry` (inf: none)."""
        return self._fresh_first_s

    @property
    def rx_time_s(self) -> NDArray[np.float64]:
        """When each vehicle's latest LOCAL_POSITION_NED arrived [s] (NaN: none yet). A copy."""
        self.flush()
        self._apply_pending()
        return self._rx_s.copy()

    @property
    def stale_dropped(self) -> NDArray[np.int64]:
        """Per vehicle, LOCAL_POSITION_NED samples dropped as older than its newest. A copy."""
        self.flush()
        return self._gate.stale_dropped.copy()

    @property
    def position_jumps(self) -> NDArray[np.int64]:
        """Per vehicle, samples flagged as out of reach of its speed limit (not taken). A copy."""
        self.flush()
        return self._gate.jumps.copy()

    def link_anomalies(self) -> LinkAnomalies:
        """What was refused or suspicious so far, over every link and vehicle (O(peers): for
        the status line and the summary, not for every packet)."""
        self.flush()
        return link_anomalies(self.demux, stale_dropped=int(self._gate.stale_dropped.sum()),
                              position_jumps=int(self._gate.jumps.sum()))

    def has_position(self) -> NDArray[np.bool_]:
        """Bool (N,): a LOCAL_POSITION_NED has arrived from the vehicle."""
        self.flush()
        self._apply_pending()
        return np.isfinite(self._stamp_s)

    def clock_speed(self) -> float:
        """How much faster than ours the fastest vehicle clock runs (a simulator's speed-up;
        ~1 for real vehicles), within 1..100 (1 before any clock fit)."""
        rates = self._clock_tab[:, 1]
        ok = rates[np.isfinite(rates)]
        return float(min(max(float(ok.max()) if ok.size else 1.0, 1.0), 100.0))

    def vehicle_times_s(self, now_s: float) -> NDArray[np.float64]:
        """Every vehicle's clock [s since its boot] at ground-station time ``now_s``, from its
        clock fit; NaN where not synced yet. Shape (N,)."""
        tab = self._clock_tab
        return tab[:, 0] + tab[:, 1] * (now_s - tab[:, 2])

    def telemetry(self, now_s: float) -> FleetTelemetry:
        """The table at ``now_s`` in the common frame; the samples in it stop being fresh."""
        self.flush()
        self._apply_pending()
        self._fresh, self._fresh_first_s = 0, math.inf
        tab = self._clock_tab
        return FleetTelemetry(
            pos_ned_m=self.frame.to_common(self._pos),
            vel_ned_mps=self.frame.vectors_to_common(self._vel.copy()),  # not a view: the table moves on
            age_s=self.vehicle_times_s(now_s) - self._stamp_s,
            stamp_s=self._stamp_s.copy(),
            rx_age_s=now_s - self._rx_s,
            mode=list(self._mode),
            armed=self._armed.copy(),
            time_s=now_s,
            samples=self._samples.copy(),
            clock_rate=np.where(np.isfinite(tab[:, 1]) & (tab[:, 1] > 0), tab[:, 1], 1.0),
            stale_dropped=self._gate.stale_dropped.copy(),
            position_jumps=self._gate.jumps.copy(),
        )
