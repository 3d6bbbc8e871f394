"""Many vehicles on shared links: route messages to sessions by (link, sysid, compid).

One parser per (link, peer address), so partial frames and sequence numbers never mix
between senders. A vehicle is a (link, sysid, compid) that sends HEARTBEATs as an autopilot
(not a GCS, not MAV_AUTOPILOT_INVALID). When ``accept`` allows it, the first such heartbeat
creates its :class:`VehicleSession`; otherwise the system is reported once as
:class:`UnknownSystem` (and counted), never crashed on.

Two vehicles answering to one system id on one link are detected, reported as
:class:`DuplicateSystem`, and kept apart: by their peer addresses (the second address's
messages are not routed into the first vehicle's session) or, behind one address (a router),
by differing AUTOPILOT_VERSION uids.

What a peer that is no vehicle's costs is bounded (anyone can send a datagram from any source
port: 20,000 of them once kept 20,000 parsers, +55 MB). A *stray* peer's parser lives in an
LRU of at most ``max_stray_peers``, and is freed once it has been silent ``stray_idle_s``; its
counters are folded into :attr:`LinkStats.retired` first, so totals add up, and each eviction
is counted (:attr:`LinkStats.strays_evicted`). The parser of a vehicle's peer is never evicted.
Reports are bounded too: at most :data:`MAX_UNKNOWN_REPORTED` unknown systems per link and
:data:`MAX_DUPLICATE_REPORTS` duplicate reports per vehicle; beyond, they are only counted.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field

from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, CodecStats, PeerCodec, mavlink2
from .events import AutopilotVersion, DuplicateSystem, Event, UnknownSystem
from .session import VehicleSession
from .signing import LinkSigning

__all__ = ["MAX_DUPLICATE_REPORTS", "MAX_UNKNOWN_REPORTED", "Demux", "LinkStats", "VehicleKey"]

VehicleKey = tuple[str, int, int]  # (link name, sysid, compid)
Peer = Hashable

#: Unknown systems reported (:class:`UnknownSystem`) per link; more are only counted.
MAX_UNKNOWN_REPORTED = 256
#: :class:`DuplicateSystem` reports per vehicle (one per second address); more are only counted.
MAX_DUPLICATE_REPORTS = 8


@dataclass(slots=True)
class LinkStats:
    """Counters of one link over all its peers.

    Attributes
    ----------
    peers : int
        Peer parsers created (a stray peer evicted and heard again counts again).
    unknown_system_messages : int
        HEARTBEATs of vehicles the fleet does not accept (intruders after discovery): dropped.
    non_vehicle_messages : int
        Messages of systems that are no session's (other GCSs, cameras, an intruder's other
        messages): not routed.
    duplicate_messages : int
        From a second vehicle with a taken id: dropped.
    unknown_systems : set of (sysid, compid)
        The unknown systems reported (at most :data:`MAX_UNKNOWN_REPORTED`).
    strays_evicted : int
        Parsers of stray peers freed (LRU full or idle), see the module docstring.
    retired : CodecStats
        The counters of the evicted parsers, summed.
    """

    peers: int = 0
    unknown_system_messages: int = 0
    non_vehicle_messages: int = 0
    duplicate_messages: int = 0
    unknown_systems: set[tuple[int, int]] = field(default_factory=set)
    strays_evicted: int = 0
    retired: CodecStats = field(default_factory=CodecStats)


class Demux:
    """Route decoded messages from shared links to per-vehicle sessions.

    Parameters
    ----------
    accept : callable (link, sysid, compid) -> bool, optional
        Whether an unregistered vehicle seen on a link becomes a session (default: yes).
    gcs_system, gcs_component : int
        Our ids (passed to new sessions; our own echoes are dropped).
    peer_timeout_s : float
        A vehicle's peer address may change (a restarted SITL binds a new port) once the old
        address has been silent this long; before that a second address is a duplicate.
    session_kwargs : dict
        Extra arguments for new :class:`VehicleSession` s (timeouts, attempts).
    signing : LinkSigning, optional
        MAVLink 2 signing: every peer parser applies its rule, every session's frames are
        signed with its vehicle's key.
    max_stray_peers : int
        Parsers kept for peers that are no vehicle's (an LRU; see the module docstring).
    stray_idle_s : float
        A stray peer's parser is freed once the peer has been silent this long [s].
    """

    def __init__(self, *, accept: Callable[[str, int, int], bool] | None = None,
                 gcs_system: int = GCS_SYSTEM_ID, gcs_component: int = GCS_COMPONENT_ID,
                 peer_timeout_s: float = 3.0, session_kwargs: dict | None = None,
                 signing: LinkSigning | None = None,
                 max_stray_peers: int = 1024, stray_idle_s: float = 30.0) -> None:
        if max_stray_peers < 1:
            raise ValueError(f"Demux: max_stray_peers must be >= 1, got {max_stray_peers!r}")
        if not stray_idle_s > 0:
            raise ValueError(f"Demux: stray_idle_s must be > 0 s, got {stray_idle_s!r}")
        self.max_stray_peers = max_stray_peers
        self.stray_idle_s = stray_idle_s
        self.accept = accept or (lambda link, sysid, compid: True)
        self.signing = signing
        self.gcs_system = gcs_system
        self.gcs_component = gcs_component
        self.peer_timeout_s = peer_timeout_s
        self.session_kwargs = dict(session_kwargs or {})
        self.sessions: dict[VehicleKey, VehicleSession] = {}
        self.peer_of: dict[VehicleKey, Peer] = {}
        self.link_stats: dict[str, LinkStats] = {}
        self.duplicates: list[DuplicateSystem] = []
        self._codecs: dict[tuple[str, Peer], PeerCodec] = {}  # vehicles' peers: kept
        self._bound: set[tuple[str, Peer]] = set()  # (link, peer) that some vehicle sends from
        self._stray: OrderedDict[tuple[str, Peer], tuple[PeerCodec, float]] = OrderedDict()
        self._key_of: dict[int, VehicleKey] = {}
        self._last_heard: dict[VehicleKey, float] = {}
        self._dup_reported: dict[VehicleKey, set[str]] = {}

    def codec_for(self, link: str, peer: Peer, now_s: float | None = None) -> PeerCodec:
        """The parser of one (link, peer), created on first use.

        A peer no vehicle sends from is a stray: its parser goes into the bounded LRU, which
        ``now_s`` [s] (the arrival of the bytes about to be fed) also expires."""
        key = (link, peer)
        codec = self._codecs.get(key)
        if codec is not None:
            return codec
        stray = self._stray
        got = stray.pop(key, None)
        if got is not None:
            codec = got[0]
            last_s = got[1] if now_s is None else now_s
        else:
            codec = PeerCodec(self.gcs_system, self.gcs_component, signing=self.signing)
            codec.where = f"{link} (from {peer!r})" if peer is not None else link
            codec.channel = link
            self._stats(link).peers += 1
            if key in self._bound:
                self._codecs[key] = codec
                return codec
            last_s = -math.inf if now_s is None else now_s
        stray[key] = (codec, last_s)  # most recently used last
        self._trim_strays(now_s)
        return codec

    def _trim_strays(self, now_s: float | None) -> None:
        """Evict the least recently used stray parsers beyond the cap, and the idle ones."""
        stray = self._stray
        while stray:
            key, (codec, last_s) = next(iter(stray.items()))
            idle = now_s is not None and now_s - last_s > self.stray_idle_s
            if len(stray) <= self.max_stray_peers and not idle:
                break
            del stray[key]
            st = self._stats(key[0])
            st.strays_evicted += 1
            st.retired.add(codec.stats)

    def expire(self, now_s: float) -> None:
        """Free the parsers of stray peers silent for ``stray_idle_s`` (also done on arrival)."""
        self._trim_strays(now_s)

    def _bind(self, link: str, peer: Peer) -> None:
        """``peer`` is a vehicle's on ``link``: its parser leaves the strays and is kept."""
        key = (link, peer)
        self._bound.add(key)
        got = self._stray.pop(key, None)
        if got is not None:
            self._codecs[key] = got[0]

    def codecs(self) -> dict[tuple[str, Peer], PeerCodec]:
        """Every peer parser alive, keyed by (link, peer): their ``stats`` count bad bytes and
        loss (those of evicted stray parsers are in :attr:`LinkStats.retired`)."""
        out = dict(self._codecs)
        out.update((k, c) for k, (c, _) in self._stray.items())
        return out

    def rx_stats(self, key: VehicleKey) -> CodecStats:
        """The counters of the parser that receives vehicle ``key`` (its current peer's: the
        session's own ``codec`` only frames what we send). Zeros before it was heard."""
        peer = self.peer_of.get(key)
        if peer is None:
            return CodecStats()
        return self.codec_for(key[0], peer).stats

    @property
    def stray_peers(self) -> int:
        """Parsers alive for peers that are no vehicle's (at most ``max_stray_peers``)."""
        return len(self._stray)

    def _stats(self, link: str) -> LinkStats:
        st = self.link_stats.get(link)
        if st is None:
            st = self.link_stats[link] = LinkStats()
        return st

    def add_session(self, link: str, session: VehicleSession, peer: Peer | None = None) -> None:
        """Register a vehicle known in advance (its traffic is then routed to ``session``)."""
        key = (link, session.sysid, session.compid)
        self.sessions[key] = session
        self._key_of[id(session)] = key
        if self.signing is not None:
            session.codec.signer = self.signing.signer(session.sysid, link)
        if peer is not None:
            self.peer_of[key] = peer
            self._bind(link, peer)

    def heard(self, key: VehicleKey, now_s: float) -> None:
        """Note a message of ``key`` routed outside :meth:`route` (the fleet's hot path, which
        only takes frames from the vehicle's known peer)."""
        self._last_heard[key] = now_s

    def heard_many(self, keys: Sequence[VehicleKey], times_s: Sequence[float]) -> None:
        """:meth:`heard` for many at once."""
        self._last_heard.update(zip(keys, times_s, strict=True))

    def key_of(self, session: VehicleSession) -> VehicleKey:
        """The (link, sysid, compid) a session was registered under."""
        return self._key_of[id(session)]

    def receive_data(self, link: str, peer: Peer, data: bytes,
                     now_s: float) -> list[tuple[VehicleSession | None, Event]]:
        """Feed bytes that arrived on ``link`` from ``peer``.

        Returns
        -------
        list of (session, event)
            Vehicle events with their session; link-level events (:class:`UnknownSystem`,
            :class:`DuplicateSystem`) with ``None``.
        """
        out: list[tuple[VehicleSession | None, Event]] = []
        for msg in self.codec_for(link, peer, now_s).feed(data):
            self._route(link, peer, msg, now_s, out)
        return out

    def messages(self, link: str, peer: Peer, data: bytes,
                 now_s: float | None = None) -> list[mavlink2.MAVLink_message]:
        """Only parse (for callers that log every message before routing it)."""
        return self.codec_for(link, peer, now_s).feed(data)

    def route(self, link: str, peer: Peer, msgs: list[mavlink2.MAVLink_message],
              now_s: float) -> list[tuple[VehicleSession | None, Event]]:
        """Route messages already parsed by :meth:`messages`."""
        out: list[tuple[VehicleSession | None, Event]] = []
        for msg in msgs:
            self._route(link, peer, msg, now_s, out)
        return out

    def _route(self, link: str, peer: Peer, msg: mavlink2.MAVLink_message, now_s: float,
               out: list[tuple[VehicleSession | None, Event]]) -> None:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        key = (link, sysid, compid)
        session = self.sessions.get(key)
        if session is None:
            session = self._new_vehicle(link, peer, msg, key, now_s, out)
            if session is None:
                return
        known_peer = self.peer_of.get(key)
        if known_peer is None:
            self.peer_of[key] = peer
            self._bind(link, peer)
        elif known_peer != peer:
            if now_s - self._last_heard.get(key, now_s) > self.peer_timeout_s:
                self.peer_of[key] = peer  # the vehicle moved (restart): follow it
                self._bind(link, peer)
            else:
                self._stats(link).duplicate_messages += 1
                self._report_duplicate(key, f"peer {known_peer!r}", f"peer {peer!r}", now_s, out)
                return
        self._last_heard[key] = now_s
        if session.version is not None and msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            old = session.version.hardware_id
            new = AutopilotVersion(int(msg.uid), bytes(msg.uid2), 0, 0, now_s).hardware_id
            if old and new and old != new:
                self._report_duplicate(key, f"uid {old}", f"uid {new}", now_s, out)
                return
        for ev in session.receive_message(msg, now_s):
            out.append((session, ev))

    def _new_vehicle(self, link: str, peer: Peer, msg: mavlink2.MAVLink_message, key: VehicleKey,
                     now_s: float, out: list) -> VehicleSession | None:
        sysid, compid = key[1], key[2]
        if sysid == self.gcs_system and compid == self.gcs_component:
            return None  # our own echo (a forwarded or looped-back link)
        is_vehicle_heartbeat = (msg.get_type() == "HEARTBEAT" and msg.type != mavlink2.MAV_TYPE_GCS
                                and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID)
        stats = self._stats(link)
        if not is_vehicle_heartbeat:
            stats.non_vehicle_messages += 1
            return None
        if not self.accept(link, sysid, compid):
            stats.unknown_system_messages += 1
            if (sysid, compid) not in stats.unknown_systems and len(stats.unknown_systems) < MAX_UNKNOWN_REPORTED:
                stats.unknown_systems.add((sysid, compid))
                out.append((None, UnknownSystem(link, peer, sysid, compid, msg.get_type(), now_s)))
            return None
        session = VehicleSession(sysid=sysid, compid=compid, name=f"{link}/{sysid}",
                                 gcs_system=self.gcs_system, **self.session_kwargs)
        if self.signing is not None:
            session.codec.signer = self.signing.signer(sysid, link)
        self.sessions[key] = session
        self._key_of[id(session)] = key
        self.peer_of[key] = peer
        self._bind(link, peer)
        return session

    def _report_duplicate(self, key: VehicleKey, first: str, second: str, now_s: float,
                          out: list) -> None:
        reported = self._dup_reported.setdefault(key, set())
        if second in reported or len(reported) >= MAX_DUPLICATE_REPORTS:
            return
        reported.add(second)
        ev = DuplicateSystem(key[0], key[1], key[2], first, second, now_s)
        self.duplicates.append(ev)
        out.append((None, ev))
