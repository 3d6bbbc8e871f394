"""Frame a sender's messages with its sequence numbers, signed while it has a key.

:class:`FrameEncoder` sits above the two things it joins: the layouts of :mod:`.framing` (a
message without arrays packed with one ``struct`` call) and the signer of :mod:`.signing`
(every frame signed as it leaves). Both ends use it: the ground station's
:class:`~gcs_swarm.link.codec.PeerCodec` and the simulator's autopilot.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .framing import MessageLayout, layout
from .signing import FrameSigner

__all__ = ["FrameEncoder"]


class _Frames:
    """The file pymavlink's ``MAVLink.send`` writes a frame into, for :class:`FrameEncoder`."""

    __slots__ = ("frame",)

    def __init__(self) -> None:
        self.frame = b""

    def write(self, buf: bytes) -> None:
        self.frame = bytes(buf)


class FrameEncoder:
    """Frames the messages of one system and component on one link, with its sequence numbers.

    Any message goes through pymavlink (:meth:`encode`, messages built with :attr:`mav`'s
    ``*_encode``); messages without arrays also through their :class:`MessageLayout`
    (:meth:`pack`, the same bytes for a fraction of the cost). Both share one sequence.

    With a :attr:`signer` (:class:`~.signing.FrameSigner`) every frame leaves MAVLink 2 signed
    (while the signer has a key).

    Parameters
    ----------
    sysid, compid : int
        Source system and component id.
    signer : FrameSigner, optional
    """

    def __init__(self, sysid: int, compid: int = 1, *, signer: FrameSigner | None = None) -> None:
        self._frames = _Frames()
        self.mav = mavlink2.MAVLink(self._frames, srcSystem=sysid, srcComponent=compid)
        self.sysid = sysid
        self.compid = compid
        self.signer = signer

    @property
    def seq(self) -> int:
        """The sequence number of the next frame."""
        return int(self.mav.seq)

    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        """Frame a pymavlink message (any type) with the next sequence number."""
        self.mav.send(msg)
        if self.signer is not None:
            return self.signer.sign(self._frames.frame, msg.crc_extra)
        return self._frames.frame

    def pack(self, message: str | type | MessageLayout, values: Sequence[Any]) -> bytes:
        """Frame a message without arrays from ``values`` (its fields in definition order)."""
        lay = message if isinstance(message, MessageLayout) else layout(message)
        mav = self.mav
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        if self.signer is not None:
            return self.signer.sign(lay.pack(values, seq, self.sysid, self.compid), lay.crc_extra)
        return lay.pack(values, seq, self.sysid, self.compid)

    def take_seq(self, count: int = 1) -> int:
        """Reserve ``count`` sequence numbers for frames framed elsewhere (a batch encoder);
        returns the first."""
        mav = self.mav
        seq = int(mav.seq)
        mav.seq = (seq + count) % 256
        return seq
