"""Put signing keys on vehicles: SETUP_SIGNING over a link the operator trusts, confirmed.

SETUP_SIGNING has no reply (ArduPilot's ``handle_setup_signing`` stores the key and uses it at
once), so a key counts as provisioned when a HEARTBEAT signed with it arrives and verifies;
a revocation (the all-zero key) when an unsigned HEARTBEAT arrives. Each attempt sends the
message signed with the key the vehicle has now (it refuses anything else once it signs) and
signed with the new one (in case the last attempt arrived and only its confirmation was lost),
and repeats every ``retry_s`` until confirmed or ``timeout_s``.

The link must be one the operator trusts: the key crosses it in clear (a SETUP_SIGNING
signed with the old key is authenticated, not encrypted). Over the air, provision on the
bench (USB, or a wired link) and rotate only over a link nobody can listen to.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..wire.keyfile import KeyRing
from ..wire.signing import KEY_LEN, FrameSigner, all_keys, fixed_signer
from .fleet import FleetLink
from .signing import SigningMode
from .vehicle import FleetVehicle

__all__ = ["ProvisionResult", "provision"]


@dataclass(frozen=True)
class ProvisionResult:
    """One vehicle's outcome."""

    name: str
    sysid: int
    fingerprint: str  # of the key it now signs with ("" for revoked: unsigned)
    confirmed: bool
    attempts: int

    @property
    def line(self) -> str:
        what = f"signs with key {self.fingerprint}" if self.fingerprint else "signing off (revoked)"
        if self.confirmed:
            return f"{self.name}: {what}: confirmed (after {self.attempts} attempt(s))"
        return f"{self.name}: NOT confirmed ({what} was sent {self.attempts} time(s); no HEARTBEAT confirms it)"


async def provision(fleet: FleetLink, vehicles: Sequence[FleetVehicle], new_keys: KeyRing, *,
                    current_keys: KeyRing | None = None, timeout_s: float = 10.0,
                    retry_s: float = 1.0) -> list[ProvisionResult]:
    """Give each of ``vehicles`` its key in ``new_keys`` (none: signing off), confirmed.

    ``fleet`` must have been opened with a :class:`~.signing.LinkSigning`; ``current_keys``
    (default its keys) are the keys the vehicles have now (none for new vehicles), which
    SETUP_SIGNING is signed with. When this returns, the fleet's signing uses ``new_keys``
    (mode ``prefer``): confirmed vehicles sign with their new key.
    """
    signing = fleet.signing
    if signing is None:
        raise ValueError("provision: the FleetLink needs a LinkSigning (the vehicles' current keys)")
    old_keys = signing.keys if current_keys is None else current_keys
    signing.mode = SigningMode.PREFER
    # every frame the general way while provisioning: a revocation is confirmed by an unsigned
    # HEARTBEAT, which only the general path's rule sees (the hot path takes it silently)
    hot = fleet.protocol.hot_path
    fleet.protocol.set_hot_path(False)
    try:
        return await _provision(fleet, vehicles, new_keys, old_keys, timeout_s, retry_s)
    finally:
        fleet.protocol.set_hot_path(hot)


async def _provision(fleet: FleetLink, vehicles: Sequence[FleetVehicle], new_keys: KeyRing,
                     old_keys: KeyRing, timeout_s: float, retry_s: float) -> list[ProvisionResult]:
    signing = fleet.signing
    assert signing is not None
    clock = signing.clock
    start = fleet.now()
    seen_verified = {v.sysid: signing.verified.get(v.sysid, 0) for v in vehicles}
    seen_unsigned = {v.sysid: signing.unsigned_taken.get(v.sysid, 0) for v in vehicles}
    attempts = dict.fromkeys(range(len(vehicles)), 0)
    done: dict[int, bool] = {}

    def send(i: int, v: FleetVehicle) -> None:
        new = new_keys.key_for(v.sysid)
        old = old_keys.key_for(v.sysid)
        link_id = signing.link_id(v.link.name)
        # a vehicle without a key takes any frame; one with a key only what it verifies
        signers: list[FrameSigner | None] = [fixed_signer(k, link_id, clock) for k in all_keys([old, new])]
        key = new if new is not None else bytes(KEY_LEN)
        v.session.setup_signing(key, clock.timestamp if new is not None else 0, signers or [None])
        fleet.send_queued(v.session)
        attempts[i] += 1

    for i, v in enumerate(vehicles):
        send(i, v)
    # from now on the vehicles are judged by their new keys: a vehicle that took its key
    # proves it with a HEARTBEAT that verifies (the old signature is refused from here on)
    signing.keys = new_keys
    next_retry = fleet.now() + retry_s
    while len(done) < len(vehicles) and fleet.now() - start < timeout_s:
        await fleet.sleep(0.05)
        for i, v in enumerate(vehicles):
            if i in done:
                continue
            hb = v.session.heartbeat
            if hb is None or hb.rx_time_s <= start:
                continue
            if new_keys.key_for(v.sysid) is not None:
                ok = signing.verified.get(v.sysid, 0) > seen_verified[v.sysid]
            else:
                ok = signing.unsigned_taken.get(v.sysid, 0) > seen_unsigned[v.sysid]
            if ok:
                done[i] = True
        if fleet.now() >= next_retry:
            next_retry = fleet.now() + retry_s
            for i, v in enumerate(vehicles):
                if i not in done:
                    send(i, v)
    out = []
    for i, v in enumerate(vehicles):
        e = new_keys.entry_for(v.sysid)
        out.append(ProvisionResult(v.name, v.sysid, e.fingerprint if e is not None else "", i in done,
                                   attempts[i]))
    return out
