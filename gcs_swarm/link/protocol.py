"""The sans-IO fleet protocol: datagrams in, a telemetry table and events out (h11's shape).

    proto = FleetProtocol(expected=[1, 2, 3])
    proto.receive_data("udp://127.0.0.1:14540", peer, datagram, now_s)   # bytes in
    proto.flush()                                    # once per event-loop pass (see below)
    for session, event in proto.next_events(): ...   # commands finished, vehicles found, ...
    for key, data in proto.data_to_send(): ...       # replies the sessions queued
    snapshot = proto.telemetry(now_s)                # (N, 3) arrays in the common NED frame

No socket, no clock, no event loop: every call takes the ground-station time ``now_s`` [s].
:class:`~gcs_swarm.link.FleetLink` is the asyncio pump around it. What the bytes do is
:mod:`.intake`'s (one intake, signed or not: bytes -> frames -> the table); the table and its
snapshots are :mod:`.table`'s; this module holds the fleet (who is in it), what comes out, and
the readers of the table.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .anomalies import LinkAnomalies, link_anomalies
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from .demux import Demux, VehicleKey
from .events import Event
from .frames import CommonFrame
from .intake import FleetIntake
from .ordering import GateLimits
from .session import VehicleSession
from .signing import LinkSigning
from .table import FleetTelemetry, TelemetryTable

__all__ = ["FleetProtocol", "FleetTelemetry"]

Peer = Hashable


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
        self.gate_limits = gate or GateLimits()
        self._origin = origin
        self.signing = signing
        self.demux = Demux(accept=self._accept, gcs_system=gcs_system, gcs_component=gcs_component,
                           session_kwargs=session_kwargs, signing=signing)
        self.intake = FleetIntake(self.demux, record_frames=record_frames, hot_path=hot_path,
                                  stream_links=stream_links)
        self._keys: list[VehicleKey] = []
        self._sessions: list[VehicleSession] = []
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
        self._keys = list(keys)
        self._sessions = sessions
        table = TelemetryTable(len(sessions), self.gate_limits, self._origin)
        table.bind(sessions)
        self.intake.set_fleet(keys, sessions, table)

    @property
    def table(self) -> TelemetryTable:
        """The fleet's telemetry table (read through :meth:`telemetry`, which flushes first)."""
        return self.intake.table

    @property
    def hot_path(self) -> bool:
        """Whether fleet vehicles' telemetry may take the hot path (see :meth:`set_hot_path`)."""
        return self.intake.hot_path

    def set_hot_path(self, enabled: bool) -> None:
        """Take the hot path or not from now on (off: every datagram goes the general way, where
        each frame's signature, or its absence, is seen: provisioning confirms with it)."""
        self.intake.set_hot_path(enabled)

    @property
    def record_frames(self) -> bool:
        """Keep every frame received, for :meth:`received_frames`."""
        return self.intake.record_frames

    @record_frames.setter
    def record_frames(self, on: bool) -> None:
        self.intake.record_frames = on

    @property
    def link_events(self) -> list[Event]:
        """Link-level events so far (unknown systems, duplicates), for the flight log."""
        return self.intake.link_events

    # ------------------------------------------------------------------ bytes in
    def receive_data(self, link: str, peer: Peer, data: bytes, now_s: float) -> bool:
        """Take one datagram that arrived on ``link`` from ``peer`` at ``now_s``
        (:meth:`.intake.FleetIntake.receive_data`).

        Returns True when it was queued (its LOCAL_POSITION_NED waits for :meth:`flush`, which
        the caller should run once it has read everything that arrived together).
        """
        return self.intake.receive_data(link, peer, data, now_s)

    def flush(self) -> None:
        """Decode the queued datagrams (:meth:`receive_data` returned True for them)."""
        self.intake.flush()

    # ------------------------------------------------------------------ what comes out
    def next_events(self) -> list[tuple[VehicleSession | None, Event]]:
        """The events since the last call, in order, with their session (None: link-level),
        except the positions (LocalPosition is in the table, GlobalPosition in the session)."""
        intake = self.intake
        out = intake.events
        if out:
            intake.events = []
        return out

    @property
    def has_output(self) -> bool:
        """Whether any of :meth:`next_events`, :meth:`data_to_send`, :meth:`received_frames`,
        :meth:`take_changed` or :meth:`take_found` has something."""
        i = self.intake
        return bool(i.events or i.outgoing or i.changed or i.found or i.rx_log)

    def data_to_send(self) -> list[tuple[VehicleKey, list[bytes]]]:
        """The frames the sessions touched by received data want to send, per vehicle key."""
        intake = self.intake
        sessions = intake.outgoing
        if not sessions:
            return []
        intake.outgoing = []
        out = []
        for session in sessions:
            if session.has_data_to_send:
                out.append((self.demux.key_of(session), session.data_to_send()))
        return out

    def received_frames(self) -> list[tuple[bytes, float]]:
        """The frames taken since the last call with their arrival times [s], when
        ``record_frames`` (each vehicle's in order; queued ones once :meth:`flush` took them)."""
        out, self.intake.rx_log = self.intake.rx_log, []
        return out

    def take_changed(self) -> set[int]:
        """The vehicles whose heartbeat, origin or position changed since the last call."""
        out, self.intake.changed = self.intake.changed, set()
        return out

    def take_found(self) -> bool:
        """Whether a new vehicle or a duplicate appeared since the last call."""
        found, self.intake.found = self.intake.found, False
        return found

    # ------------------------------------------------------------------ the table
    @property
    def frame(self) -> CommonFrame:
        """The common NED frame of the table."""
        return self.table.frame

    @property
    def fresh_samples(self) -> int:
        """LOCAL_POSITION_NED samples received since the last :meth:`telemetry` (a queued one
        counts on arrival, before the gate saw it: at worst one wake-up too many)."""
        return self.table.fresh

    @property
    def oldest_fresh_s(self) -> float:
        """Arrival [s] of the first LOCAL_POSITION_NED since the last :meth:`telemetry` (inf: none)."""
        return self.table.fresh_first_s

    @property
    def rx_time_s(self) -> NDArray[np.float64]:
        """When each vehicle's latest LOCAL_POSITION_NED arrived [s] (NaN: none yet). A copy."""
        self.flush()
        self.table.apply_pending()
        return self.table.rx_s.copy()

    @property
    def stale_dropped(self) -> NDArray[np.int64]:
        """Per vehicle, LOCAL_POSITION_NED samples dropped as older than its newest. A copy."""
        self.flush()
        return self.table.gate.stale_dropped.copy()

    @property
    def position_jumps(self) -> NDArray[np.int64]:
        """Per vehicle, samples flagged as out of reach of its speed limit (not taken). A copy."""
        self.flush()
        return self.table.gate.jumps.copy()

    def link_anomalies(self) -> LinkAnomalies:
        """What was refused or suspicious so far, over every link and vehicle (O(peers): for
        the status line and the summary, not for every packet)."""
        self.flush()
        gate = self.table.gate
        return link_anomalies(self.demux, stale_dropped=int(gate.stale_dropped.sum()),
                              position_jumps=int(gate.jumps.sum()))

    def has_position(self) -> NDArray[np.bool_]:
        """Bool (N,): a LOCAL_POSITION_NED has arrived from the vehicle."""
        self.flush()
        return self.table.has_position()

    def clock_speed(self) -> float:
        """How much faster than ours the fastest vehicle clock runs (a simulator's speed-up;
        ~1 for real vehicles), within 1..100 (1 before any clock fit)."""
        return self.table.clock_speed()

    def vehicle_times_s(self, now_s: float) -> NDArray[np.float64]:
        """Every vehicle's clock [s since its boot] at ground-station time ``now_s``, from its
        clock fit; NaN where not synced yet. Shape (N,)."""
        return self.table.vehicle_times_s(now_s)

    def telemetry(self, now_s: float) -> FleetTelemetry:
        """The table at ``now_s`` in the common frame; the samples in it stop being fresh."""
        self.flush()
        return self.table.snapshot(now_s)
