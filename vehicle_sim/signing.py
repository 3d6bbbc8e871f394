"""MAVLink 2 signing as a simulated vehicle does it: ArduPilot's ``GCS_Signing.cpp``.

* SETUP_SIGNING stores the key and the initial timestamp and turns signing on at once, on
  every link of the vehicle; an all-zero key with a zero timestamp turns it off. ArduPilot
  keeps them in its storage across reboots; vehicle-sim has no storage, so a key lives as long
  as the process (``vehicle-sim --signing-key FILE`` starts every vehicle provisioned).
  ArduPilot sends no reply: a ground station sees it took the key when signed HEARTBEATs that
  verify arrive.
* Once on, everything the vehicle sends is signed (link id 0, its timestamp one more per frame
  and never behind the newest one it accepted, nor behind the wall clock: ArduPilot moves it up
  from GPS time), and input that is unsigned or does not verify is refused, except
  RADIO_STATUS and RADIO (``accept_unsigned_callback``). A new SETUP_SIGNING must then be
  signed with the current key like any other frame.
* Replays: the MAVLink rules (:class:`gcs_swarm.wire.signing.SignatureCheck`), with the C
  library's 16 streams.
"""

from __future__ import annotations

from collections.abc import Callable

from gcs_swarm.wire.framing import MessageLayout
from gcs_swarm.wire.signing import (
    KEY_LEN,
    UNSIGNED_ACCEPTED,
    FrameSigner,
    SignatureCheck,
    SignatureStatus,
    SigningClock,
    is_signed,
    strip_verified,
)

from .clock import wall_s
from .codec import BadInputCounters

__all__ = ["VehicleSigning"]

_MAX_STREAMS = 16  # MAVLINK_MAX_SIGNING_STREAMS


class VehicleSigning:
    """One simulated vehicle's signing state (off until :meth:`setup`).

    Parameters
    ----------
    counters : BadInputCounters
        Where refusals are counted (``unsigned``, ``bad_signature``).
    wall : callable () -> float
        UNIX time [s] (injected), the floor of the vehicle's signing timestamp.
    """

    def __init__(self, counters: BadInputCounters, wall: Callable[[], float] = wall_s) -> None:
        self.counters = counters
        self.key: bytes | None = None
        self.clock = SigningClock(wall)
        self.check = SignatureCheck(lambda sysid: self.key, self.clock, max_streams=_MAX_STREAMS)
        #: Signs what the vehicle sends while a key is set.
        self.signer = FrameSigner(lambda: self.key, 0, self.clock)

    @property
    def active(self) -> bool:
        return self.key is not None

    def setup(self, secret_key: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING: the key and timestamp, in force at once (all zero: signing off)."""
        key = bytes(secret_key)
        if len(key) != KEY_LEN:
            raise ValueError(f"SETUP_SIGNING: secret_key must be {KEY_LEN} bytes, got {len(key)}")
        if key == bytes(KEY_LEN) and initial_timestamp == 0:
            self.key = None
            return
        self.key = key
        self.clock = SigningClock(self.clock.wall, int(initial_timestamp))
        self.check.clock = self.clock
        self.signer.clock = self.clock

    def reject(self, sysid: int, status: SignatureStatus) -> None:
        """A signed frame that did not verify (wrong key, replay, too old)."""
        self.counters.bad_signature += 1

    def strip(self, data: bytes, known: dict[int, MessageLayout]) -> tuple[bytes, int]:
        """The fast path (:func:`~gcs_swarm.wire.signing.strip_verified`): the verified frames
        of ``known`` messages at the start of ``data`` as unsigned twins, and where the rest
        (for :meth:`admit`, frame by frame) starts."""
        twins, off = strip_verified(data, known, self.check, self.reject)
        return b"".join(twins), off

    def admit(self, frame: bytes, msgid: int) -> bool:
        """Whether a decoded frame (the whole frame, with its signature) is taken."""
        if self.key is None:
            return True
        if not is_signed(frame):
            if msgid in UNSIGNED_ACCEPTED:
                return True
            self.counters.unsigned += 1
            return False
        if self.check.check(frame) is SignatureStatus.OK:
            return True
        self.counters.bad_signature += 1
        return False
