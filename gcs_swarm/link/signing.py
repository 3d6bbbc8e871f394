"""The ground station's MAVLink 2 signing: what it signs, what it accepts, what it counts.

One :class:`LinkSigning` per ground station (sans-IO: the wall clock is injected). Outgoing,
every frame to a vehicle is signed with that vehicle's key (:meth:`LinkSigning.signer`): the
sessions' commands, the setpoint batch, our HEARTBEAT. Incoming, by mode:

* ``require``: only frames signed with the sender's key are accepted; a vehicle without a key
  is refused (:func:`gcs_swarm.link.FleetLink.discover` names it);
* ``prefer``: vehicles with a key must sign with it; one without a key is accepted unsigned;
* ``off``: nothing is signed or checked (the behaviour without signing).

What fails is dropped and counted per claimed system id (:attr:`LinkSigning.rejected`): a
frame forged with vehicle 3's id counts against vehicle 3. Unsigned RADIO_STATUS and RADIO are
accepted as ArduPilot accepts them (a telemetry radio injects them without a key).
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass

from ..clock import wall_s
from ..wire.framing import MessageLayout
from ..wire.keyfile import KeyRing, default_key_path, load_keys
from ..wire.signing import (
    UNSIGNED_ACCEPTED,
    FrameSigner,
    SignatureCheck,
    SignatureStatus,
    SigningClock,
    is_signed,
    strip_verified,
)

__all__ = ["KeyRing", "LinkSigning", "RejectCounts", "SigningMode", "default_key_path", "load_keys"]


class SigningMode(enum.StrEnum):
    """``--signing``: what the ground station accepts from vehicles."""

    REQUIRE = "require"
    PREFER = "prefer"
    OFF = "off"


@dataclass(slots=True)
class RejectCounts:
    """Frames of one claimed system id that signing refused, by reason."""

    unsigned: int = 0  # no signature where the key requires one
    bad_signature: int = 0  # wrong key or altered
    replay: int = 0  # a timestamp not newer than the stream's last
    old_timestamp: int = 0  # a new stream over a minute behind our clock
    no_key: int = 0  # require, and no key for this system id
    other: int = 0

    @property
    def total(self) -> int:
        return (self.unsigned + self.bad_signature + self.replay + self.old_timestamp
                + self.no_key + self.other)

    def as_dict(self) -> dict[str, int]:
        return {"unsigned": self.unsigned, "bad_signature": self.bad_signature, "replay": self.replay,
                "old_timestamp": self.old_timestamp, "no_key": self.no_key, "other": self.other}


_FIELD = {SignatureStatus.BAD_SIGNATURE: "bad_signature", SignatureStatus.REPLAY: "replay",
          SignatureStatus.OLD_TIMESTAMP: "old_timestamp", SignatureStatus.NO_KEY: "no_key"}


class LinkSigning:
    """Keys, our signing clock, the incoming check and the per-vehicle counters.

    Parameters
    ----------
    keys : KeyRing
        The keys by system id (:mod:`gcs_swarm.wire.keyfile`); may be swapped at run time
        (:attr:`keys`: provisioning, rotation), every signer and check reads it per frame.
    mode : SigningMode or str
    wall : callable () -> float
        UNIX time [s]: the signing timestamp never falls behind it.
    """

    def __init__(self, keys: KeyRing, mode: SigningMode | str = SigningMode.PREFER, *,
                 wall: Callable[[], float] = wall_s) -> None:
        self._mode = SigningMode(mode)
        self._keys = keys
        self._by_sysid: dict[int, bytes | None] = {}
        self._fleet_key: bytes | None = None
        self._index_keys()
        self.clock = SigningClock(wall)
        self.check = SignatureCheck(self.key_for, self.clock)
        #: Refused frames per claimed system id.
        self.rejected: dict[int, RejectCounts] = {}
        #: Refused frames per (link, claimed system id): a fleet of more than 255 vehicles, one
        #: per link, repeats system ids, and a vehicle's count is its own link's.
        self.rejected_on: dict[tuple[Hashable, int], int] = {}
        #: Frames accepted with a good signature, per system id.
        self.verified: dict[int, int] = {}
        #: Unsigned frames accepted (``prefer``, a system id without a key), per system id.
        self.unsigned_taken: dict[int, int] = {}
        #: Signed frames taken unchecked (``prefer``, a system id without a key), per system id:
        #: that vehicle has a key we lack, and refuses what we send it unsigned.
        self.signed_unkeyed: dict[int, int] = {}
        #: Where each system id's last refused frame came from (a link and peer).
        self.rejected_where: dict[int, str] = {}
        self._link_ids: dict[str, int] = {}

    # ---------------------------------------------------------------- keys
    @property
    def mode(self) -> SigningMode:
        return self._mode

    @mode.setter
    def mode(self, mode: SigningMode | str) -> None:
        self._mode = SigningMode(mode)
        self._index_keys()

    @property
    def keys(self) -> KeyRing:
        """The key ring; setting it (a rotation) takes effect at the next frame."""
        return self._keys

    @keys.setter
    def keys(self, keys: KeyRing) -> None:
        self._keys = keys
        self._index_keys()

    def _index_keys(self) -> None:
        # the keys by system id as one dict lookup: every frame in and out asks
        off = self._mode is SigningMode.OFF
        self._by_sysid = {} if off else {s: (None if e is None else e.key) for s, e in self._keys.vehicles.items()}
        fleet = self._keys.fleet
        self._fleet_key = None if off or fleet is None else fleet.key

    def key_for(self, sysid: int) -> bytes | None:
        """The key of ``sysid`` (None with mode off, or without one)."""
        return self._by_sysid.get(sysid, self._fleet_key)

    def keyed(self, sysid: int) -> bool:
        """Whether frames of ``sysid`` must be signed with its key."""
        return self.key_for(sysid) is not None

    def link_id(self, link: str) -> int:
        """Our link id on ``link`` (0, 1, ... in the order links are first used)."""
        got = self._link_ids.get(link)
        if got is None:
            got = self._link_ids[link] = len(self._link_ids) & 0xFF
        return got

    def signer(self, sysid: int, link: str) -> FrameSigner:
        """Signs what we send to vehicle ``sysid`` on ``link`` (with its key of the moment)."""
        return FrameSigner(lambda: self.key_for(sysid), self.link_id(link), self.clock)

    # ---------------------------------------------------------------- incoming
    def reject(self, sysid: int, status: SignatureStatus | str, where: str = "", channel: Hashable = None) -> None:
        """Count one refused frame of ``sysid`` (that came from ``where``, on link ``channel``)."""
        if where:
            self.rejected_where[sysid] = where
        on = (channel, sysid)
        self.rejected_on[on] = self.rejected_on.get(on, 0) + 1
        c = self.rejected.get(sysid)
        if c is None:
            c = self.rejected[sysid] = RejectCounts()
        name = status if isinstance(status, str) else _FIELD.get(status, "other")
        setattr(c, name, getattr(c, name) + 1)

    def admit(self, frame: bytes, sysid: int, msgid: int, *, where: str = "", channel: Hashable = None) -> bool:
        """The general path's rule for one decoded frame (pymavlink's ``get_msgbuf()``, the
        whole frame with its signature): accepted, or refused and counted. ``channel``: the
        link it came on (replay protection per link and stream, see
        :meth:`~gcs_swarm.wire.signing.SignatureCheck.check`)."""
        if self._mode is SigningMode.OFF:
            return True
        key = self.key_for(sysid)
        if key is None:
            if self.mode is SigningMode.REQUIRE and msgid not in UNSIGNED_ACCEPTED:
                self.reject(sysid, "no_key", where, channel)
                return False
            if not is_signed(frame):
                self.unsigned_taken[sysid] = self.unsigned_taken.get(sysid, 0) + 1
            else:
                self.signed_unkeyed[sysid] = self.signed_unkeyed.get(sysid, 0) + 1
            return True  # prefer: a vehicle without a key is taken as it comes
        if not is_signed(frame):
            if msgid in UNSIGNED_ACCEPTED:
                return True
            self.reject(sysid, "unsigned", where, channel)
            return False
        status = self.check.check(frame, channel)
        if status is SignatureStatus.OK:
            self._verified(sysid)
            return True
        self.reject(sysid, status, where, channel)
        return False

    def strip(self, data: bytes, known: Mapping[int, MessageLayout],
              source: tuple[int, int] | None = None, *, where: str = "",
              channel: Hashable = None) -> tuple[list[bytes], int]:
        """The fast path's twin of :meth:`admit` (:func:`~gcs_swarm.wire.signing.strip_verified`):
        the verified frames of ``known`` messages at the start of ``data`` as unsigned twins,
        and where the rest (for the general path) starts. Refusals are counted as there."""
        if self._mode is SigningMode.OFF:
            return [], 0
        twins, off = strip_verified(data, known, self.check, lambda s, st: self.reject(s, st, where, channel),
                                    source=source, channel=channel)
        if twins:
            if source is not None:
                self.verified[source[0]] = self.verified.get(source[0], 0) + len(twins)
            else:
                for t in twins:
                    self._verified(t[5])
        return twins, off

    def _verified(self, sysid: int) -> None:
        self.verified[sysid] = self.verified.get(sysid, 0) + 1

    def rejected_on_link(self, link: Hashable, sysid: int) -> int:
        """Frames of ``sysid`` refused so far on ``link`` (the vehicle there, when system ids
        repeat across links)."""
        return self.rejected_on.get((link, sysid), 0)

    def rejected_total(self, sysid: int) -> int:
        """Frames of ``sysid`` refused so far."""
        c = self.rejected.get(sysid)
        return 0 if c is None else c.total

    def refusal(self, sysid: int) -> str:
        """Why ``sysid``'s frames were refused, for an error message (empty: none were)."""
        c = self.rejected.get(sysid)
        if c is None or not c.total:
            return ""
        why = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in c.as_dict().items() if v)
        where = self.rejected_where.get(sysid)
        return (f"system id {sysid}" + (f" on {where}" if where else "")
                + f": {c.total} frame(s) refused ({why})")
