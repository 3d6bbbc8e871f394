"""Decide whether discovery found the fleet we expected, and its order (pure; the fleet
waits, this judges).

``expected`` is a count of vehicles, or a list of system ids (an id listed twice is expected
on two links: past 255 vehicles ids repeat and vehicles are told apart by their link).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence

from ..errors import DiscoveryError, SigningError
from .events import DuplicateSystem
from .signing import LinkSigning, SigningMode

__all__ = ["check_discovery", "check_keys", "check_signed", "check_unsigned", "discovery_complete",
           "fleet_order", "normalise_expected"]

VehicleKey = tuple[str, int, int]


def normalise_expected(expected: int | Iterable[int] | None) -> int | list[int] | None:
    """Validate ``expected``: None (take whatever answers), a count >= 1, or system ids 1..255."""
    if expected is None:
        return None
    if isinstance(expected, int):
        if expected < 1:
            raise DiscoveryError(f"expected vehicle count must be >= 1, got {expected}")
        return expected
    ids = [int(x) for x in expected]
    bad = [x for x in ids if not 1 <= x <= 255]
    if bad:
        raise DiscoveryError(f"expected system ids must be within 1..255, got {bad}")
    if not ids:
        raise DiscoveryError("expected system ids: the list is empty")
    return ids


def _missing(found: Iterable[VehicleKey], expected: int | Sequence[int]) -> tuple[list[int], int]:
    keys = list(found)
    if isinstance(expected, int):
        return [], max(0, expected - len(keys))
    have = Counter(sysid for _, sysid, _ in keys)
    want = Counter(expected)
    missing = sorted((want - have).elements())
    return missing, len(missing)


def discovery_complete(found: Iterable[VehicleKey], expected: int | Sequence[int] | None) -> bool:
    """True when every expected vehicle has been heard (None: never complete before the timeout)."""
    if expected is None:
        return False
    return _missing(found, expected)[1] == 0


def check_discovery(found: Iterable[VehicleKey], expected: int | Sequence[int] | None,
                    duplicates: Sequence[DuplicateSystem], *, timeout_s: float,
                    link_errors: dict[str, str] | None = None, links: Sequence[str] = ()) -> None:
    """Raise :class:`DiscoveryError` unless discovery found exactly the expected fleet.

    The message lists the missing system ids, the ``links`` (endpoints) where no vehicle
    answered, every duplicate (naming both vehicles), extra vehicles beyond the list, and
    errors the links reported (refused TCP connections...).
    """
    keys = sorted(found)
    problems: list[str] = []
    heard = {link for link, _, _ in keys}
    silent = [ln for ln in links if ln not in heard]
    for d in duplicates:
        problems.append(f"two vehicles with system id {d.sysid} (component {d.compid}) on "
                        f"{d.link}: {d.first} and {d.second}; give each a unique MAV_SYS_ID / SYSID_THISMAV")
    if expected is None:
        if not keys:
            problems.append(f"no vehicle answered within {timeout_s:g} s")
    elif isinstance(expected, int):
        if len(keys) < expected:
            problems.append(f"found {len(keys)} of {expected} vehicles within {timeout_s:g} s "
                            f"(found: {_names(keys)})")
    else:
        missing, _ = _missing(keys, expected)
        if missing:
            problems.append(f"missing system ids {missing} after {timeout_s:g} s (found: {_names(keys)})")
        extra = Counter(sysid for _, sysid, _ in keys) - Counter(expected)
        for sysid in sorted(extra):
            where = [f"{link}" for link, s, _ in keys if s == sysid]
            problems.append(f"system id {sysid} answered on {len(where)} links ({', '.join(where)}) "
                            f"but is expected {Counter(expected)[sysid]} time(s)")
    if problems and silent:
        problems.append(f"no vehicle answered on {len(silent)} endpoint(s): {', '.join(silent[:10])}"
                        + (f" and {len(silent) - 10} more" if len(silent) > 10 else "")
                        + " (is a vehicle on each port? vehicle-sim --count N binds --base-port, "
                          "default 14560, to base + N - 1)")
    if problems and link_errors:
        problems += [f"{link}: {err}" for link, err in sorted(link_errors.items())]
    if problems:
        raise DiscoveryError("discovery failed: " + "; ".join(problems))


def check_keys(signing: LinkSigning | None, expected: int | Sequence[int] | None) -> None:
    """Before discovery, under ``--signing require``: raise :class:`SigningError` naming the
    expected system ids the key file has no key for."""
    if signing is None or signing.mode is not SigningMode.REQUIRE or not isinstance(expected, list):
        return
    nokey = sorted({s for s in expected if signing.key_for(s) is None})
    if nokey:
        where = signing.keys.path or "the key file"
        raise SigningError(f"--signing require: {where} has no key for system id(s) {nokey}; "
                           "generate and provision one (gcs-swarm keys generate / provision)")


def check_signed(signing: LinkSigning | None, found: Sequence[VehicleKey],
                 expected: int | Sequence[int] | None, *, gcs_system: int) -> None:
    """After discovery, under ``--signing require``: when vehicles are missing, raise
    :class:`SigningError` naming those whose frames signing refused (they do not sign with
    their key), which says more than "missing"."""
    if signing is None or signing.mode is not SigningMode.REQUIRE or discovery_complete(found, expected):
        return
    have = {k[1] for k in found}
    refused = [signing.refusal(s) for s in sorted(signing.rejected)
               if s not in have and s != gcs_system and signing.rejected_total(s)]
    if refused:
        raise SigningError("--signing require: vehicle(s) refused, they do not sign with their "
                           "key: " + "; ".join(refused) + " (provision them: gcs-swarm keys provision)")


def check_unsigned(signing: LinkSigning | None, signed_frames: dict[VehicleKey, int]) -> None:
    """After discovery, with signing off: raise :class:`SigningError` naming the vehicles whose
    frames arrive signed (``signed_frames``: per vehicle, the frames that did); with ``prefer``,
    those that sign although the key file has no key for them. A vehicle that
    signs has a key and, as ArduPilot and PX4 do, refuses every unsigned command: without this
    the flight would wait on its first unacknowledged request with no word of signing."""
    if signing is not None and signing.mode is SigningMode.PREFER:
        keyless = sorted(k for k in signed_frames if signing.signed_unkeyed.get(k[1]))
        if keyless:
            where = signing.keys.path or "the key file"
            names = ", ".join(f"{link}/{sysid}" for link, sysid, _ in keyless[:10])
            raise SigningError(f"--signing prefer: {len(keyless)} vehicle(s) sign their frames with a key {where} "
                               f"does not have, so they refuse the ground station's unsigned commands: {names}; "
                               "add their key to the key file, or provision ours (gcs-swarm keys provision)")
        return
    if signing is not None and signing.mode is not SigningMode.OFF:
        return
    signers = sorted(k for k, n in signed_frames.items() if n)
    if signers:
        names = ", ".join(f"{link}/{sysid} ({signed_frames[(link, sysid, c)]} signed frames)"
                          for link, sysid, c in signers[:10])
        more = f" and {len(signers) - 10} more" if len(signers) > 10 else ""
        raise SigningError(f"{len(signers)} vehicle(s) sign their frames (MAVLink 2 signing), so they refuse "
                           f"the ground station's unsigned commands, but signing is off: {names}{more}; "
                           "fly with --signing require and their key file (--keys, default "
                           "~/.config/gcs-swarm/signing-keys.json), or take the key off the vehicles "
                           "(gcs-swarm keys revoke)")


def fleet_order(found: Sequence[VehicleKey], links: Sequence[str],
                expected: int | Sequence[int] | None) -> list[VehicleKey]:
    """The discovered vehicles in fleet order: the ``expected`` list's order when it is one
    (an id listed twice: its vehicles in link order), else (link order, system id)."""
    order = {name: i for i, name in enumerate(links)}
    keys = sorted(found, key=lambda k: (order[k[0]], k[1], k[2]))
    if not isinstance(expected, list):
        return keys
    ranked: list[VehicleKey] = []
    for sysid in expected:
        ranked.append(next(k for k in keys if k[1] == sysid and k not in ranked))
    return ranked


def _names(keys: Sequence[VehicleKey]) -> str:
    return ", ".join(f"{link}/{sysid}" for link, sysid, _ in keys) or "none"
