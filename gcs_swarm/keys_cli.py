"""``gcs-swarm keys``: generate, list, provision, rotate and revoke MAVLink 2 signing keys.

The keys live in one file only its owner can read (:mod:`gcs_swarm.wire.keyfile`; default
``$GCS_SWARM_KEYS`` or ``~/.config/gcs-swarm/signing-keys.json``): one fleet key that signs
every vehicle, and per-vehicle keys (by system id) that override it. Keys are never printed;
``list`` names them by fingerprint. ``provision``, ``rotate`` and ``revoke`` talk to the
vehicles (SETUP_SIGNING, :mod:`gcs_swarm.link.provision`): run them over a link you trust,
since the key crosses it in clear.
"""

from __future__ import annotations

import argparse
import asyncio
from typing import Any

from .errors import KeyFileError, SigningError
from .wire.keyfile import KeyEntry, KeyRing, default_key_path, load_keys, save_keys

__all__ = ["add_keys"]


def _path(args: argparse.Namespace) -> Any:
    return args.keys if args.keys is not None else default_key_path()


def _load_or_empty(path: Any) -> KeyRing:
    try:
        return load_keys(path)
    except KeyFileError as exc:
        if "no such key file" in str(exc):
            return KeyRing()
        raise


def _run_generate(args: argparse.Namespace) -> int:
    path = _path(args)
    ring = _load_or_empty(path)
    if args.sysid:
        for sysid in args.sysid:
            if ring.vehicles.get(sysid) is not None and not args.force:
                raise SigningError(f"{path}: system id {sysid} has a key already; rotate it "
                                   "(gcs-swarm keys rotate) or pass --force")
            ring = ring.with_vehicle(sysid, KeyEntry.new())
    else:
        if ring.fleet is not None and not args.force:
            raise SigningError(f"{path}: there is a fleet key already; rotate it (gcs-swarm keys rotate) "
                               "or pass --force")
        ring = ring.with_fleet(KeyEntry.new())
    save_keys(ring, path)
    print(f"{path} (mode 0600):")
    for line in ring.describe():
        print(f"  {line}")
    return 0


def _run_list(args: argparse.Namespace) -> int:
    path = _path(args)
    ring = load_keys(path)
    print(f"{path}:")
    for line in ring.describe():
        print(f"  {line}")
    return 0


async def _talk(args: argparse.Namespace, current: KeyRing, new: KeyRing) -> list[Any]:
    from .link import FleetLink
    from .link.provision import provision
    from .link.signing import LinkSigning

    connect = [e for item in args.connect for e in item.split(",") if e.strip()]
    expected: Any = args.sysids if args.sysids else None
    # discovery takes whoever answers, signed or not (an empty key ring under prefer); what we
    # send is signed with the key each vehicle has now (``current``) and with its new one
    signing = LinkSigning(KeyRing(), "prefer")
    async with FleetLink.connect(connect, expected=expected, signing=signing) as fleet:
        vehicles = await fleet.discover(timeout_s=args.discovery_timeout,
                                        settle_s=1.5 if expected else 0.0, keyless_signers=True)
        return await provision(fleet, vehicles, new, current_keys=current, timeout_s=args.timeout)


def _report(results: list[Any]) -> int:
    for r in results:
        print(r.line)
    failed = [r for r in results if not r.confirmed]
    if failed:
        raise SigningError(f"{len(failed)}/{len(results)} vehicle(s) not confirmed: "
                           + ", ".join(r.name for r in failed))
    return 0


def _run_provision(args: argparse.Namespace) -> int:
    path = _path(args)
    ring = load_keys(path)
    if ring.empty:
        raise SigningError(f"{path}: no keys to provision (gcs-swarm keys generate first)")
    return _report(asyncio.run(_talk(args, ring, ring)))


def _keep_unconfirmed(new: KeyRing, old: KeyRing, results: list[Any]) -> KeyRing:
    """The key file after a rotation or revocation: a vehicle not confirmed keeps its old key
    as an override (it still signs with it)."""
    for r in results:
        if not r.confirmed and old.entry_for(r.sysid) != new.entry_for(r.sysid):
            new = new.with_vehicle(r.sysid, old.entry_for(r.sysid))
    return new


def _run_rotate(args: argparse.Namespace) -> int:
    path = _path(args)
    old = load_keys(path)
    if args.sysid:
        new = old
        for sysid in args.sysid:
            new = new.with_vehicle(sysid, KeyEntry.new())
    else:
        new = old.with_fleet(KeyEntry.new())
    results = asyncio.run(_talk(args, old, new))
    save_keys(_keep_unconfirmed(new, old, results), path)
    return _report(results)


def _run_revoke(args: argparse.Namespace) -> int:
    path = _path(args)
    old = load_keys(path)
    if args.all:
        new = KeyRing(None, {}, old.path)
    elif args.sysid:
        new = old
        for sysid in args.sysid:
            new = new.with_vehicle(sysid, None)
    else:
        raise SigningError("keys revoke: name the vehicles (--sysid N) or --all")
    results = asyncio.run(_talk(args, old, new))
    save_keys(_keep_unconfirmed(new, old, results), path)
    return _report(results)


def add_keys(subparsers: argparse._SubParsersAction, sysid_list: Any) -> None:
    """Register ``gcs-swarm keys`` (``sysid_list``: the CLI's parser of ``1-10,12``)."""
    p = subparsers.add_parser(
        "keys", help="MAVLink 2 signing keys: generate, list, provision, rotate, revoke",
        description="The keys live in one file only its owner can read (default $GCS_SWARM_KEYS or "
                    "~/.config/gcs-swarm/signing-keys.json): one fleet key that signs every vehicle, and "
                    "per-vehicle keys (by system id) that override it. Keys are never printed; list names "
                    "them by fingerprint. provision, rotate and revoke send SETUP_SIGNING to the vehicles "
                    "and confirm it by their signed HEARTBEATs: run them over a link you trust, the key "
                    "crosses it in clear. Exit status 1 names the vehicles not confirmed.")
    sub = p.add_subparsers(dest="keys_command", metavar="ACTION", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--keys", metavar="FILE", default=None,
                       help="the key file (default $GCS_SWARM_KEYS or ~/.config/gcs-swarm/signing-keys.json)")

    def talking(q: argparse.ArgumentParser) -> None:
        q.add_argument("--connect", metavar="ENDPOINTS", required=True, action="append",
                       help="the vehicles, over a link you trust (udp://HOST:PORT, ranges, tcp://, serial://)")
        q.add_argument("--sysids", metavar="IDS", type=sysid_list, default=None,
                       help="the system ids to expect (default: whoever answers in --discovery-timeout)")
        q.add_argument("--discovery-timeout", metavar="S", type=float, default=5.0)
        q.add_argument("--timeout", metavar="S", type=float, default=10.0,
                       help="how long to wait for each vehicle's signed HEARTBEAT")

    q = sub.add_parser("generate", help="make a new fleet key, or keys for --sysid vehicles")
    common(q)
    q.add_argument("--sysid", metavar="IDS", type=sysid_list, default=None,
                   help="per-vehicle keys for these system ids (override the fleet key)")
    q.add_argument("--force", action="store_true", help="replace keys that exist")
    q.set_defaults(func=_run_generate)
    q = sub.add_parser("list", help="the keys by fingerprint (never the keys)")
    common(q)
    q.set_defaults(func=_run_list)
    q = sub.add_parser("provision", help="send each vehicle its key (SETUP_SIGNING) and confirm it signs")
    common(q)
    talking(q)
    q.set_defaults(func=_run_provision)
    q = sub.add_parser("rotate", help="new fleet key (or --sysid vehicles' keys), provisioned, then saved")
    common(q)
    talking(q)
    q.add_argument("--sysid", metavar="IDS", type=sysid_list, default=None)
    q.set_defaults(func=_run_rotate)
    q = sub.add_parser("revoke", help="turn signing off on vehicles (the all-zero key) and drop their keys")
    common(q)
    talking(q)
    q.add_argument("--sysid", metavar="IDS", type=sysid_list, default=None)
    q.add_argument("--all", action="store_true", help="every vehicle, and the fleet key")
    q.set_defaults(func=_run_revoke)
