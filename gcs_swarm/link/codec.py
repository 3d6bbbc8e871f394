"""Where received bytes become frames and messages, with counters: one peer's codec.

The one place the ground station's intake turns bytes into frames, signed or not
(:meth:`PeerCodec.frames`: the whole frames of the hot telemetry, CRC and signature checked,
decoded by their layouts), with pymavlink as its general twin for everything else
(:meth:`PeerCodec._parse`); :meth:`PeerCodec.feed` is both, in order.

One :class:`PeerCodec` per remote peer (an address on a link): MAVLink sequence numbers and
partially received frames belong to the peer that sent them, so two peers must never share a
parser (Skybrush does the same). Bad bytes never raise: pymavlink's ``robust_parsing`` turns
garbage, bad CRCs and truncated frames into BAD_DATA, which is counted and dropped, and
messages with ids outside the dialect are counted as unknown.

With a :class:`~.signing.LinkSigning` (``signing``), every message :meth:`PeerCodec.feed`
returns has passed its rule (signed frames checked, unsigned ones refused where a key is
required; refusals counted there, not here), and a :attr:`PeerCodec.signer` signs what
:meth:`PeerCodec.pack` frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ..wire import GCS_COMPONENT_ID, GCS_SYSTEM_ID, TELEMETRY, FrameEncoder, WireMessage
from ..wire.framing import STX_V2
from ..wire.signing import FrameSigner, is_signed
from .signing import LinkSigning, SigningMode

__all__ = ["GCS_COMPONENT_ID", "GCS_SYSTEM_ID", "CodecStats", "PeerCodec", "make_codec", "mavlink2", "message"]


def make_codec(gcs_system: int = GCS_SYSTEM_ID, gcs_component: int = GCS_COMPONENT_ID) -> mavlink2.MAVLink:
    """A MAVLink 2 codec (ardupilotmega dialect, a superset of common) that never raises on input."""
    codec = mavlink2.MAVLink(None, srcSystem=gcs_system, srcComponent=gcs_component)
    codec.robust_parsing = True
    return codec


def message(frame: bytes) -> WireMessage:
    """A frame of :meth:`PeerCodec.frames` (whole, checked, of a message of
    :data:`~gcs_swarm.wire.TELEMETRY`) as a message, decoded by its layout."""
    return TELEMETRY[frame[7] | (frame[8] << 8) | (frame[9] << 16)].message(frame, 0, len(frame))


@dataclass(slots=True)
class CodecStats:
    """Counters of one peer's incoming stream.

    Attributes
    ----------
    bytes_received, messages : int
        Bytes fed in; valid messages decoded.
    bad_data : int
        Chunks dropped as not MAVLink: garbage, bad CRC, truncated or malformed frames.
    unknown_ids : int
        Well-framed messages whose id is not in the dialect (CRC cannot be checked; dropped).
    lost : int
        Messages missing according to the senders' sequence numbers (per sysid/compid).
    signed_unchecked : int
        Valid messages that arrived signed while this parser checks no signature (signing off):
        the sender signs, so it refuses what we send unsigned (:func:`~.discovery.check_signed`).
    """

    bytes_received: int = 0
    messages: int = 0
    bad_data: int = 0
    unknown_ids: int = 0
    lost: int = 0
    signed_unchecked: int = 0
    _last_seq: dict[tuple[int, int], int] = field(default_factory=dict, repr=False)

    def count_message(self, sysid: int, compid: int, seq: int) -> None:
        """One valid message of ``(sysid, compid)`` with sequence number ``seq``: counted, and
        the messages its sender's sequence skipped counted as lost."""
        self.messages += 1
        key = (sysid, compid)
        prev = self._last_seq.get(key)
        if prev is not None:
            gap = (seq - prev - 1) % 256
            if gap < 128:  # a larger "gap" is a duplicate or a reordered datagram
                self.lost += gap
        self._last_seq[key] = seq

    def add(self, other: CodecStats) -> None:
        """Add ``other``'s counters to these (a parser freed: its counts stay in the totals)."""
        self.bytes_received += other.bytes_received
        self.messages += other.messages
        self.bad_data += other.bad_data
        self.unknown_ids += other.unknown_ids
        self.lost += other.lost
        self.signed_unchecked += other.signed_unchecked


class PeerCodec:
    """Parser (and our sequence numbers) for one remote peer.

    ``codec`` parses and builds messages (``codec.heartbeat_encode(...)``); :meth:`pack` frames
    them with our next sequence number, which :meth:`take_seq` reserves for frames framed
    elsewhere (the fleet's setpoint batch).

    Parameters
    ----------
    gcs_system, gcs_component : int
        The ids we send as.
    """

    __slots__ = ("_encoder", "channel", "codec", "fast", "signing", "stats", "where")

    def __init__(self, gcs_system: int = GCS_SYSTEM_ID, gcs_component: int = GCS_COMPONENT_ID, *,
                 fast: bool = True, signing: LinkSigning | None = None) -> None:
        self.codec = make_codec(gcs_system, gcs_component)
        self._encoder = FrameEncoder(gcs_system, gcs_component)
        self.stats = CodecStats()
        self.fast = fast  # decode hot telemetry with :mod:`gcs_swarm.wire` (same results, ~4x cheaper)
        self.signing = signing  # the incoming rule; None or mode off: every valid frame
        self.where = ""  # how refusals name this peer ("udp://127.0.0.1:14541 from ('127.0.0.1', 14541)")
        # The link it is heard on: signing's replay streams are per link (as the C library's
        # are per channel), so vehicles on two links may share a system id; None: one channel
        self.channel: str | None = None

    @property
    def signer(self) -> FrameSigner | None:
        """Signs what :meth:`pack` frames (None: unsigned)."""
        return self._encoder.signer

    @signer.setter
    def signer(self, signer: FrameSigner | None) -> None:
        self._encoder.signer = signer

    def feed(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """Parse ``data`` (any split of the stream); return the valid messages it completes.

        bytes -> frames -> messages: the whole frames of the hot telemetry at its start are
        taken by :meth:`frames` (the fast path, decoded by their layouts), everything else by
        pymavlink (:meth:`_parse`, its general twin); the same messages and counters either
        way (``tests/test_session_bytes.py``, ``tests/test_signing.py``)."""
        data = bytes(data)
        out: list = []
        if self.fast:
            frames, off = self.frames(data)
            if frames:
                out = [message(f) for f in frames]
            data = data[off:]
        if data:
            out += self._parse(data)
        return out

    def frames(self, data: bytes, source: tuple[int, int] | None = None) -> tuple[list[bytes], int]:
        """bytes -> frames, the fast way: the whole MAVLink 2 frames of the hot telemetry
        (:data:`~gcs_swarm.wire.TELEMETRY`) at the start of ``data``, checked and counted.

        The one place where received bytes become frames without pymavlink, signed or not:
        with signing, a signed frame is checked against its sender's key and replay stream
        and comes back as its unsigned twin (:meth:`LinkSigning.strip`), an unsigned one
        passes :meth:`LinkSigning.admit` (refused where a key requires a signature); every
        frame's CRC is checked; bytes, messages and sequence gaps are counted as
        :meth:`_parse` counts them. ``source`` = (sysid, compid): stop at a frame of another
        sender. Nothing is taken while a partial frame waits in the parser (the stream
        continues there).

        Returns
        -------
        frames : list of bytes
            Whole, CRC-checked, unsigned MAVLink 2 frames, in order (:func:`message` decodes one).
        offset : int
            ``data[offset:]`` is for :meth:`feed`'s parser.
        """
        if self.codec.buf_len():
            return [], 0
        stats = self.stats
        count = stats.count_message
        signing = self.signing
        if signing is not None and signing.mode is SigningMode.OFF:
            signing = None
        out: list[bytes] = []
        off = 0
        if signing is not None:
            twins, off = signing.strip(data, TELEMETRY, source, where=self.where, channel=self.channel)
            if off:
                stats.bytes_received += off
                for t in twins:
                    count(t[5], t[6], t[4])
                out = twins
        n = len(data)
        known = TELEMETRY
        while off + 12 <= n and data[off] == STX_V2 and not data[off + 2]:
            lay = known.get(data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16))
            if lay is None:
                break
            sysid, compid = data[off + 5], data[off + 6]
            if source is not None and (sysid != source[0] or compid != source[1]):
                break
            end = lay.frame_end(data, off)
            if end < 0:
                break  # a bad CRC, a frame cut short: the parser counts it
            frame = data[off:end] if off or end != n else data
            stats.bytes_received += end - off
            off = end
            if signing is None or signing.admit(frame, sysid, lay.msgid, where=self.where, channel=self.channel):
                count(sysid, compid, frame[4])
                out.append(frame)
        return out, off

    def _parse(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """:meth:`frames`' general twin: pymavlink parses ``data`` (any message, MAVLink 1,
        partial frames continued in the next call); bad data and unknown ids are counted,
        signatures checked (:meth:`LinkSigning.admit`)."""
        stats = self.stats
        stats.bytes_received += len(data)
        codec = self.codec
        try:
            msgs = codec.parse_buffer(data)
        except Exception:  # robust_parsing should prevent this; never let a peer crash us
            msgs = None
            stats.bad_data += 1
            self.codec = make_codec(codec.srcSystem, codec.srcComponent)  # forget its buffer
        if not msgs:
            return []
        signing = self.signing
        if signing is not None and signing.mode is SigningMode.OFF:
            signing = None
        out = []
        count = stats.count_message
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == mavlink2.MAVLINK_MSG_ID_BAD_DATA:
                stats.bad_data += 1
                continue
            if msg_id == mavlink2.MAVLINK_MSG_ID_UNKNOWN:
                stats.unknown_ids += 1
                continue
            if signing is None:
                if is_signed(msg.get_msgbuf()):
                    stats.signed_unchecked += 1
            elif not signing.admit(msg.get_msgbuf(), msg.get_srcSystem(), msg_id,
                                   where=self.where, channel=self.channel):
                continue
            count(msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq())
            out.append(msg)
        return out

    def end_datagram(self) -> None:
        """A datagram ended: a frame still incomplete in the parser never gets its rest (on
        UDP a frame never spans two datagrams), so it is dropped and counted as bad data,
        and the next datagram starts afresh instead of being swallowed as its payload."""
        codec = self.codec
        if codec.buf_len():
            self.stats.bad_data += 1
            self.codec = make_codec(codec.srcSystem, codec.srcComponent)

    @property
    def idle(self) -> bool:
        """True when no partial frame waits in the parser (the next byte starts a frame)."""
        return self.codec.buf_len() == 0

    def pack(self, msg: mavlink2.MAVLink_message) -> bytes:
        """Encode ``msg`` with our ids and the next sequence number."""
        return self._encoder.encode(msg)

    def take_seq(self) -> int:
        """Our next sequence number towards this peer, for a frame framed elsewhere."""
        return self._encoder.take_seq()
