"""The fleet protocol's intake: datagrams in -> the sessions, the telemetry table, events.

One intake, signed or not: bytes -> frames -> the table.

* bytes -> frames: the peer's :class:`~.codec.PeerCodec`, for every datagram.
  :meth:`~.codec.PeerCodec.frames` takes the whole frames of the hot telemetry at its start
  (CRC checked; a signed one checked against its sender's key and comes back as its unsigned
  twin), pymavlink the rest; the same messages and counters either way.
* frames -> the table, one route per message kind. A LOCAL_POSITION_NED that starts a datagram
  of a fleet vehicle from its known peer (the bulk of a fleet's downlink) is queued;
  :meth:`FleetIntake.flush` takes the queue (every reader of the table flushes first) through
  :meth:`~FleetIntake._take_positions`: many in one NumPy batch (with the GLOBAL_POSITION_INT
  that rides behind them), a few one by one as the sessions' handlers take them (its general
  twin, ``tests/test_link_fastpath.py``: the same effects). Every other frame is a message
  for its vehicle's session
  (:meth:`~.session.VehicleSession.receive_message`), routed by the :class:`~.demux.Demux`, or
  straight when it comes from a fleet vehicle's known peer.

Every LOCAL_POSITION_NED meets one rule before it reaches the table
(:mod:`gcs_swarm.link.ordering`): the vehicle's clock sees its timestamp first (a reboot), then
the fleet's :class:`~.ordering.PositionGate` drops a sample older than the vehicle's newest and
flags one out of reach of its speed limit; neither reaches the table nor the session's
``local_position``, both are counted per vehicle (:attr:`~.table.FleetTelemetry.stale_dropped`,
:attr:`~.table.FleetTelemetry.position_jumps`). The batch runs the gate on its arrays at once.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..wire import LPN_FRAME, lpn_record
from ..wire.hot import GLOBAL_POSITION_INT, LOCAL_POSITION_NED
from .codec import PeerCodec, message
from .demux import Demux, VehicleKey
from .events import Event, GlobalPosition, GpsGlobalOrigin, Heartbeat, LocalPosition
from .ordering import GateLimits
from .session import VehicleSession
from .table import TelemetryTable

__all__ = ["FleetIntake"]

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
_GPI_ID = GLOBAL_POSITION_INT.msgid
_GPI_FIELDS = GLOBAL_POSITION_INT.fields
_LPN_LEN = LPN_FRAME.itemsize  # a whole LOCAL_POSITION_NED frame, its payload untrimmed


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


class FleetIntake:
    """Datagrams in, sans-IO: what they do to the sessions, the table and the events out.

    :class:`~.protocol.FleetProtocol` owns one and reads what it produced (:attr:`events`,
    :attr:`outgoing`, :attr:`rx_log`, :attr:`changed`, :attr:`found`).

    Parameters
    ----------
    demux : Demux
        The sessions and peer parsers (the general path).
    record_frames : bool
        Keep every frame taken in :attr:`rx_log` (a tlog, a mirror).
    hot_path : bool
        Take the frames of fleet vehicles from their known peers without the demux (see
        :class:`~.protocol.FleetProtocol`).
    stream_links : iterable of str
        The links whose bytes are a stream (TCP, serial); on every other link each
        :meth:`receive_data` is a datagram that ends every frame.
    """

    def __init__(self, demux: Demux, *, record_frames: bool = False, hot_path: bool = True,
                 stream_links: Iterable[str] = ()) -> None:
        self.demux = demux
        self.record_frames = record_frames
        self._hot_path = hot_path
        self._stream_links = frozenset(stream_links)
        #: Link-level events so far (unknown systems, duplicates), for the flight log.
        self.link_events: list[Event] = []
        #: Events not yet taken, with their session (None: link-level).
        self.events: list[tuple[VehicleSession | None, Event]] = []
        #: Sessions touched by received data that may have something to send.
        self.outgoing: list[VehicleSession] = []
        #: Frames taken, with their arrival times [s] (``record_frames``).
        self.rx_log: list[tuple[bytes, float]] = []
        #: Fleet vehicles whose heartbeat, origin or position changed.
        self.changed: set[int] = set()
        #: A new vehicle or a duplicate appeared.
        self.found = False
        self.table = TelemetryTable(0, GateLimits())
        self._keys: list[VehicleKey] = []
        self._index: dict[int, int] = {}  # id(session) -> fleet index
        self._hot: dict[tuple[str, Peer], _Hot] = {}
        self._hot_at: dict[int, tuple[str, Peer]] = {}  # fleet index -> its one hot (link, peer)
        self._queue: list[_Queued] = []
        self._queued: set[int] = set()

    def set_fleet(self, keys: Sequence[VehicleKey], sessions: Sequence[VehicleSession],
                  table: TelemetryTable) -> None:
        """The fleet is fixed: vehicle ``i`` is ``sessions[i]`` (registered as ``keys[i]``),
        its row of ``table``. What is queued goes into the old table first."""
        self.flush()
        self._keys = list(keys)
        self._index = {id(s): i for i, s in enumerate(sessions)}
        self._hot.clear()
        self._hot_at.clear()
        self.table = table
        self.changed.clear()

    @property
    def hot_path(self) -> bool:
        """Whether fleet vehicles' frames may skip the demux (see :meth:`set_hot_path`)."""
        return self._hot_path

    def set_hot_path(self, enabled: bool) -> None:
        """Take the hot path or not from now on (off: every datagram goes the general way)."""
        self.flush()
        self._hot_path = enabled
        if not enabled:
            self._hot.clear()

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
                self.table.fresh_sample(now_s)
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
        taken = self._take_positions(rows)
        for (hot, link, peer, frames, rest, now_s), k in zip(rows, taken, strict=True):
            if len(frames) > k:
                self._take_messages(hot, frames[k:], now_s)
            if rest:
                self._general(link, peer, rest, now_s)

    def _general(self, link: str, peer: Peer, data: bytes, now_s: float) -> None:
        """Bytes through the peer's parser and the demux (every datagram off the hot path)."""
        demux = self.demux
        msgs = demux.messages(link, peer, data, now_s)
        if link not in self._stream_links:
            demux.codec_for(link, peer).end_datagram()  # a datagram ends every frame
        if self.record_frames:
            self.rx_log.extend((bytes(m.get_msgbuf()), now_s) for m in msgs)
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
            self.found = True

    def _take_messages(self, hot: _Hot, frames: list[bytes], now_s: float) -> None:
        """Frames of ``hot``'s vehicle from its known peer (:meth:`PeerCodec.frames`) into its
        session, as messages decoded by their layouts: what the general path does with them
        after the demux routed them here (the peer is the vehicle's, so there is nothing to
        route), the one route of every message kind but the queued positions'."""
        session = hot.session
        if self.record_frames:
            self.rx_log.extend((f, now_s) for f in frames)
        on_event = self._on_event
        for f in frames:
            for ev in session.receive_message(message(f), now_s):
                on_event(session, ev)
        self.demux.heard(hot.key, now_s)
        self._note_outgoing(session)

    def _take_positions(self, rows: list[_Queued]) -> list[int]:
        """The positions at the start of each queued datagram (its LOCAL_POSITION_NED, and the
        GLOBAL_POSITION_INT that rides right behind it when both are due), into the sessions and
        the table: many in one NumPy batch (:meth:`_take_positions_batch`, the fast path), a
        few one by one (:meth:`_take_position`, its general twin: the GLOBAL_POSITION_INT is
        then taken as every other frame). Both have the effects of the general path on each
        datagram as it arrived (``tests/test_link_fastpath.py``). Returns how many leading
        frames of each datagram were taken."""
        if len(rows) >= _BATCH_MIN_FRAMES:
            return self._take_positions_batch(rows)
        for hot, _, _, frames, _, now_s in rows:
            self._take_position(hot, frames[0], now_s)
        return [1] * len(rows)

    def _take_position(self, hot: _Hot, frame: bytes, now_s: float) -> None:
        """One LOCAL_POSITION_NED frame of ``hot``'s vehicle, as its session's handler takes it
        (:meth:`~.session.VehicleSession.take_local_position`: the clock, then the gate), then
        into the table; counted as fresh when it was queued."""
        f = _LPN_FIELDS(frame, 0, len(frame))
        pos, vel = (f[1], f[2], f[3]), (f[4], f[5], f[6])
        session = hot.session
        if self.record_frames:
            self.rx_log.append((frame, now_s))
        took, events = session.take_local_position(f[0], pos, vel, now_s)
        for ev in events:
            self._on_event(session, ev)  # a reboot, before the position
        if took:  # else late or out of reach: the gate counted it
            self._note_position(hot.index, f[0], pos, vel, now_s, fresh=False)
        self.demux.heard(hot.key, now_s)
        self._note_outgoing(session)

    def _take_positions_batch(self, rows: list[_Queued]) -> list[int]:
        """:meth:`_take_positions` for many: the LOCAL_POSITION_NED frames decoded together,
        with the effects of :meth:`_take_position` on each (the table, each session's
        ``local_position`` and clock, the frames kept), then each GLOBAL_POSITION_INT right
        behind one, decoded by its layout straight into the session
        (:meth:`~.session.VehicleSession.take_global_position`, what its handler does).

        One vehicle has at most one frame here (:meth:`receive_data` flushes before a second),
        and the general path's pending samples are applied first (they are older), so the
        newest sample of every vehicle wins as if each datagram had been handled on arrival.
        As there, each clock sees its timestamp first (a reboot restarts the gate's order),
        then the gate takes or drops the samples, all at once (:meth:`PositionGate.admit_many`).
        """
        table = self.table
        table.apply_pending()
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
        ok = table.gate.admit_many(idx, t_ms, flat["pos"], np.array(epochs, dtype=np.int64))
        taken, a_pos, a_vel = idx, a["pos"], a["vel"]
        if ok.all():
            for hot, row in zip(hots, raws, strict=True):
                hot.session.store_local_position(row)
        else:  # late or out of reach: counted by the gate, neither in the table nor the session
            for j in np.flatnonzero(ok).tolist():
                hots[j].session.store_local_position(raws[j])
            taken, t_ms, rx, a_pos, a_vel = idx[ok], t_ms[ok], rx[ok], a_pos[ok], a_vel[ok]
        table.write(taken, t_ms, rx, a_pos, a_vel)
        self.changed.update(taken.tolist())
        self.demux.heard_many([h.key for h in hots], [r[5] for r in rows])
        record = self.record_frames
        if record:
            self.rx_log.extend((f, r[5]) for f, r in zip(firsts, rows, strict=True))
        # behind the position: GLOBAL_POSITION_INT (due with one in four at 20 / 5 Hz)
        taken_frames = []
        for hot, _, _, frames, _, now_s in rows:
            if len(frames) > 1 and frames[1][7] == _GPI_ID and not frames[1][8] and not frames[1][9]:
                g = frames[1]
                if record:
                    self.rx_log.append((g, now_s))
                session = hot.session
                self._on_clock_events(session, session.take_global_position(_GPI_FIELDS(g, 0, len(g)), now_s))
                taken_frames.append(2)
            else:
                taken_frames.append(1)
        return taken_frames

    def _on_clock_events(self, session: VehicleSession, events: list[Event]) -> None:
        """What a session's clock found in a timestamp (a reboot, rarely anything)."""
        for ev in events:
            self._on_event(session, ev)
        if events:
            self._note_outgoing(session)

    def _on_event(self, session: VehicleSession | None, ev: Event) -> None:
        if session is None:
            self.link_events.append(ev)
            self.events.append((None, ev))
            return
        i = self._index.get(id(session))
        if type(ev) is LocalPosition:  # the bulk of the traffic first
            if i is not None:
                self._note_position(i, ev.time_boot_ms, ev.pos_ned_m, ev.vel_ned_mps, ev.rx_time_s)
            return
        if type(ev) is GlobalPosition:
            return  # the session keeps it (global_position); the batch makes none
        self.events.append((session, ev))
        if i is None:
            return
        if isinstance(ev, GpsGlobalOrigin):
            self.table.set_origin(i, ev)
            self.changed.add(i)
        elif isinstance(ev, Heartbeat):
            self.table.set_heartbeat(i, ev)
            self.changed.add(i)

    def _note_position(self, i: int, time_boot_ms: int, pos: tuple[float, float, float],
                       vel: tuple[float, float, float], rx_s: float, *, fresh: bool = True) -> None:
        """A new LOCAL_POSITION_NED of vehicle ``i``: pending for the table, counted, changed
        (``fresh``: also counted as new for the setpoint loop, unless the queue did)."""
        if i in self._queued:
            self.flush()  # its older sample waits in the queue: the newer one must win
        self.table.note(i, time_boot_ms, pos, vel, rx_s, fresh=fresh)
        self.changed.add(i)

    def _note_outgoing(self, session: VehicleSession) -> None:
        if session.has_data_to_send:
            self.outgoing.append(session)
