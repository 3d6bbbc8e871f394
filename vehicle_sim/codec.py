"""What a simulated vehicle makes of its input: parsing per peer, with bad-input counters.

:class:`PeerParser` is one pymavlink codec (``robust_parsing=True``) per remote address, so
partial frames never mix between peers. A datagram is a whole unit: a frame cut short at the
end of a datagram is counted as truncated and dropped, so it cannot swallow the start of the
next datagram. The ground station's setpoints at the start of a datagram are decoded by
:mod:`gcs_swarm.wire` (the same messages, without pymavlink's per-byte parser); framing of
what the vehicle sends is :class:`gcs_swarm.wire.FrameEncoder`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire import SETPOINT, scan

__all__ = ["BadInputCounters", "PeerParser"]


@dataclass(slots=True)
class BadInputCounters:
    """Counts of input the vehicle ignored (and of what it accepted).

    Attributes
    ----------
    packets : int
        Valid MAVLink messages received.
    garbage_bytes : int
        Bytes that were not MAVLink at all (skipped, as a real autopilot does).
    bad_crc : int
        Frames whose checksum did not match.
    truncated : int
        Frames cut short at the end of a datagram.
    malformed : int
        Frames with a bad length, bad flags or an undecodable payload.
    unknown_id : int
        Frames with a message id the dialect does not know.
    other_sysid : int
        Messages addressed to another system.
    unsigned : int
        Unsigned frames refused while signing is on (vehicle_sim.signing).
    bad_signature : int
        Signed frames refused: wrong key, replayed or too old a timestamp.
    """

    packets: int = 0
    garbage_bytes: int = 0
    bad_crc: int = 0
    truncated: int = 0
    malformed: int = 0
    unknown_id: int = 0
    other_sysid: int = 0
    unsigned: int = 0
    bad_signature: int = 0

    def add(self, other: BadInputCounters) -> None:
        """Add ``other`` into this one (fleet totals)."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def bad(self) -> int:
        """All bad input (everything except ``packets``)."""
        return sum(v for k, v in self.as_dict().items() if k != "packets")


def _parser() -> mav.MAVLink:
    p = mav.MAVLink(None)
    p.robust_parsing = True
    return p


class PeerParser:
    """The pymavlink codec of one remote peer, turning datagrams into messages.

    Parameters
    ----------
    counters : BadInputCounters
        Where to count what was ignored (shared by all peers of a vehicle).
    admit : callable (frame, msgid) -> bool, optional
        The vehicle's signing rule (:meth:`vehicle_sim.signing.VehicleSigning.admit`): a message
        it refuses is not returned (it counts it).
    """

    def __init__(self, counters: BadInputCounters,
                 admit: Callable[[bytes, int], bool] | None = None) -> None:
        self._mav = _parser()
        self.counters = counters
        self.admit = admit

    def feed(self, datagram: bytes) -> list[mav.MAVLink_message]:
        """Parse one datagram; return its valid messages, count the rest."""
        c = self.counters
        out: list[mav.MAVLink_message] = []
        admit = self.admit
        fast, off = scan(datagram, SETPOINT)
        if admit is not None:
            fast = [m for m in fast if admit(m.get_msgbuf(), m.get_msgId())]
        out += fast
        c.packets += len(fast)
        rest = datagram[off:] if off else datagram
        if not rest:
            return out
        p = self._mav
        for m in p.parse_buffer(rest) or []:
            if isinstance(m, mav.MAVLink_bad_data):
                reason = str(m.reason)
                if reason == "Bad prefix":
                    c.garbage_bytes += len(m.data)
                elif "CRC" in reason:
                    c.bad_crc += 1
                else:
                    c.malformed += 1
            elif isinstance(m, mav.MAVLink_unknown):
                c.unknown_id += 1
            elif admit is not None and not admit(m.get_msgbuf(), m.get_msgId()):
                pass  # refused by signing (counted there)
            else:
                c.packets += 1
                out.append(m)
        if p.buf_len() > 0:
            # A datagram ends every frame: the rest of this one never comes. A new parser
            # forgets it (rare: only a truncated datagram gets here).
            c.truncated += 1
            self._mav = _parser()
        return out
