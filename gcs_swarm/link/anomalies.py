"""Link anomalies: what the ground station received and refused, summed over a fleet's links.

One frozen record for the three places an operator reads them: the status line
(:func:`gcs_swarm.live.status.format_status`), ``summary.json`` (``live.link_anomalies``) and
MQTT (``<prefix>swarm``, ``"link"``). Pure: built from the demux's counters
(:func:`link_anomalies`) and the position gate's; nothing here touches a socket.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from .demux import Demux

__all__ = ["LinkAnomalies", "link_anomalies"]


@dataclass(frozen=True, slots=True)
class LinkAnomalies:
    """Counters of refused or suspicious traffic since the fleet link opened.

    Attributes
    ----------
    bad_frames : int
        Chunks dropped as not MAVLink: garbage, bad CRC, truncated or malformed frames.
    unknown_ids : int
        Well-framed messages with an id outside the dialect (their CRC cannot be checked).
    invalid_messages : int
        A vehicle's messages with impossible values (a GPS_GLOBAL_ORIGIN off the globe): ignored.
    duplicate_messages : int
        Messages of a second vehicle answering to a taken system id (dropped).
    intruder_messages : int
        HEARTBEATs of vehicles the fleet does not accept (after discovery, or not in ``--sysids``).
    foreign_messages : int
        Messages of systems that are no fleet vehicle's (other ground stations, an intruder's
        other messages, a vehicle's traffic before its first HEARTBEAT).
    stale_dropped, position_jumps : int
        LOCAL_POSITION_NED samples dropped as older than the vehicle's newest, and flagged as
        out of reach of its speed limit (:mod:`gcs_swarm.link.ordering`).
    strays_evicted : int
        Parsers of peers that are no vehicle's, freed to bound their memory (:mod:`.demux`).
    stray_peers : int
        Such parsers alive now (not a count of events: at most the demux's ``max_stray_peers``).
    """

    bad_frames: int = 0
    unknown_ids: int = 0
    invalid_messages: int = 0
    duplicate_messages: int = 0
    intruder_messages: int = 0
    foreign_messages: int = 0
    stale_dropped: int = 0
    position_jumps: int = 0
    strays_evicted: int = 0
    stray_peers: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name (summary.json, MQTT)."""
        return asdict(self)

    def brief(self) -> str:
        """The status line's part: the non-zero counters an operator must see, or ''.

        ``37 late, 1 jump, 3 bad, 2 dup, 5 intruder, 20000 evicted``."""
        parts = []
        for n, one, many in ((self.stale_dropped, "late", "late"), (self.position_jumps, "jump", "jumps"),
                             (self.bad_frames + self.invalid_messages, "bad", "bad"),
                             (self.duplicate_messages, "dup", "dup"),
                             (self.intruder_messages, "intruder", "intruder"),
                             (self.strays_evicted, "evicted", "evicted")):
            if n:
                parts.append(f"{n} {one if n == 1 else many}")
        return ", ".join(parts)


def link_anomalies(demux: Demux, *, stale_dropped: int = 0, position_jumps: int = 0) -> LinkAnomalies:
    """The anomalies ``demux`` counted on every link (peer parsers alive and evicted), with
    the position gate's two counters."""
    bad = unknown = dup = intruder = foreign = evicted = 0
    for codec in demux.codecs().values():
        bad += codec.stats.bad_data
        unknown += codec.stats.unknown_ids
    for st in demux.link_stats.values():
        bad += st.retired.bad_data
        unknown += st.retired.unknown_ids
        dup += st.duplicate_messages
        intruder += st.unknown_system_messages
        foreign += st.non_vehicle_messages
        evicted += st.strays_evicted
    invalid = sum(s.invalid_messages for s in demux.sessions.values())
    return LinkAnomalies(bad_frames=bad, unknown_ids=unknown, invalid_messages=invalid, duplicate_messages=dup,
                         intruder_messages=intruder, foreign_messages=foreign,
                         stale_dropped=int(stale_dropped), position_jumps=int(position_jumps),
                         strays_evicted=evicted, stray_peers=demux.stray_peers)
