"""Our HEARTBEAT on every link: vehicles need it to accept a ground station, and their GCS-loss
failsafes time it.

:class:`GcsHeartbeats` frames it per link: unsigned without signing, else once signed with each
key of the vehicles on the link (the fleet key before any is known). While the setpoints
stream, a link's HEARTBEAT rides in the datagram of its next setpoint (one ``sendto``, not two:
at 1,000 links and 4 Hz that is 4,000 datagrams a second fewer) and goes alone only after a
quarter period without one: the fleet's timers mark it due (:meth:`GcsHeartbeats.mark_due`),
the setpoint stream takes it along (:meth:`GcsHeartbeats.rider`), the timers send what none
took (:meth:`GcsHeartbeats.take_late`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..clock import wall_s
from ..wire.signing import all_keys, fixed_signer
from .codec import PeerCodec
from .demux import Demux
from .interface import Link
from .session import gcs_heartbeat
from .signing import LinkSigning, SigningMode
from .tlog import TlogWriter

__all__ = ["GcsHeartbeats"]


class GcsHeartbeats:
    """Our HEARTBEAT for each of ``links`` (see the module).

    Parameters
    ----------
    links : sequence of Link
    demux : Demux
        Which vehicles are on which link (the keys to sign with).
    signing : LinkSigning, optional
    gcs_system, gcs_component : int
        Our ids.
    """

    def __init__(self, links: Sequence[Link], demux: Demux, signing: LinkSigning | None, *,
                 gcs_system: int, gcs_component: int) -> None:
        self._codecs = {ln.name: PeerCodec(gcs_system, gcs_component) for ln in links}
        self.demux = demux
        self.signing = signing
        #: Where what is sent is logged (set while the fleet runs).
        self.tlog: TlogWriter | None = None
        #: Links whose HEARTBEAT is due [link name -> when, ground-station time s].
        self.due: dict[str, float] = {}
        # how long one may wait for a setpoint to ride on [s]
        self._wait_s = 0.0
        #: When the setpoint stream last sent a batch [s, ground-station time].
        self.last_batch_s = -math.inf

    def frames(self, link: Link, sysid: int | None = None) -> list[bytes]:
        """Our HEARTBEAT for ``link``: unsigned without signing; else one signed with each key
        of the vehicles on it (``sysid``: that vehicle's), the fleet key before any is known."""
        codec = self._codecs[link.name]
        signing = self.signing
        if signing is None or signing.mode is SigningMode.OFF:
            codec.signer = None
            return [gcs_heartbeat(codec)]
        if sysid is not None:
            keys = all_keys([signing.key_for(sysid)])
        else:
            sessions = self.demux.sessions
            keys = all_keys(signing.key_for(k[1]) for k in sessions if k[0] == link.name)
            if not keys and not any(k[0] == link.name for k in sessions):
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

    def send(self, link: Link) -> None:
        """Send ``link`` its HEARTBEAT now (to every peer of a shared port)."""
        frames = self.frames(link)
        link.send(b"".join(frames))
        tlog = self.tlog
        if tlog is not None:
            wall = wall_s()
            for frame in frames:
                tlog.write(frame, wall)

    def start_round(self, now_s: float, period_s: float) -> bool:
        """A round of heartbeats starts at ``now_s``, every ``period_s`` [s]: True while the
        setpoints stream (then a link's may ride along, :meth:`mark_due`)."""
        self._wait_s = period_s / 4.0
        return now_s - self.last_batch_s < self._wait_s

    def mark_due(self, link: Link, now_s: float) -> None:
        """``link``'s HEARTBEAT goes with its next setpoint (or alone, late: :meth:`take_late`)."""
        self.due.setdefault(link.name, now_s)

    def rider(self, link: Link, sysid: int) -> bytes:
        """``link``'s HEARTBEAT if it is due, signed for vehicle ``sysid``, to ride in the
        datagram of that vehicle's setpoint (taken: not due any more); else b""."""
        due = self.due
        if not due or link.name not in due:
            return b""
        del due[link.name]
        return b"".join(self.frames(link, sysid))

    def take_late(self, now_s: float) -> list[str]:
        """The links whose HEARTBEAT no setpoint took within a quarter period (the stream
        paused): no longer due, for the caller to send alone."""
        if not self.due:
            return []
        late = [name for name, due in self.due.items() if now_s - due >= self._wait_s]
        for name in late:  # taken before the caller yields: no setpoint sends them twice
            del self.due[name]
        return late
