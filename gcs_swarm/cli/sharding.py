"""``gcs-swarm shard`` and the ``--shards`` options of ``fly`` and ``demo``.

A shard owns a slice of the fleet's links (:mod:`gcs_swarm.shard`); ``demo`` / ``fly --shards K``
start K of them on this machine, and ``gcs-swarm shard --connect ... --zenoh tcp/HOST:PORT`` joins
a controller (``fly --shards K --zenoh-listen tcp/0.0.0.0:7447``) from another machine.
"""

from __future__ import annotations

import argparse
import contextlib
from typing import Any

from .args import UsageError

__all__ = ["add_shard", "add_shards_options"]


def _shard_count(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of shards, got {text!r}") from None
    if not 0 <= k <= 256:
        raise argparse.ArgumentTypeError(f"shards must be 0-256, got {k}")
    return k


def add_shards_options(p: argparse.ArgumentParser, *, remote: bool) -> None:
    """``--shards K`` (and for ``fly``, the Zenoh endpoints remote shards reach it on)."""
    p.add_argument("--shards", metavar="K", type=_shard_count, default=0,
                   help="the links in K link-shard processes (gcs-swarm shard), the controller in this one; "
                        "with --connect they are started here, each with a slice of the endpoints "
                        "(default 0: every link in this process)")
    if remote:
        p.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append", default=None,
                       help="wait for K shards started elsewhere (gcs-swarm shard --zenoh ...) on this Zenoh "
                            "endpoint, e.g. tcp/0.0.0.0:7447 (no --connect then)")
        p.add_argument("--zenoh", metavar="ENDPOINT", action="append", default=None,
                       help="wait for K shards through a Zenoh router (zenohd) at ENDPOINT, e.g. tcp/10.0.0.2:7447")
        p.add_argument("--fleet", metavar="NAME", default="default",
                       help="the fleet's name the remote shards give (gcs-swarm shard --fleet; default 'default')")


def remote_shards(args: argparse.Namespace) -> bool:
    """Whether ``fly`` waits for shards started elsewhere; UsageError if the flags do not fit."""
    remote = bool(getattr(args, "zenoh_listen", None) or getattr(args, "zenoh", None))
    if remote and args.connect:
        raise UsageError("--connect gives the links to this process (or its local shards); remote shards "
                         "(--zenoh / --zenoh-listen) hold their own: give one or the other")
    if remote and args.shards < 1:
        raise UsageError("--zenoh / --zenoh-listen wait for remote shards: say how many with --shards K")
    if not remote and not args.connect:
        raise UsageError("the following arguments are required: --connect (or --shards K with --zenoh-listen)")
    return remote


def _run_shard(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from ..link.endpoints import parse_endpoints
    from ..shard import LinkShard, ZenohTransport

    if not args.zenoh and not args.zenoh_listen:
        raise UsageError("say where the controller is: --zenoh tcp/HOST:PORT (its --zenoh-listen, or a router), "
                         "or --zenoh-listen for the controller to connect to")
    endpoints = [str(ep) for ep in parse_endpoints([e for item in args.connect for e in item.split(",") if e.strip()])]

    async def main() -> None:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        loop.add_signal_handler(signal.SIGTERM, task.cancel)
        transport = ZenohTransport(mode=args.zenoh_mode, connect=args.zenoh or [], listen=args.zenoh_listen or [])
        try:
            shard = LinkShard(endpoints, transport, fleet=args.fleet, shard_id=args.id)
            if not args.quiet:
                print(f"gcs-swarm shard {args.id} of fleet {args.fleet!r}: {len(shard.links)} link(s) "
                      f"({endpoints[0]}{' ...' if len(endpoints) > 1 else ''}), zenoh "
                      f"{', '.join(args.zenoh or args.zenoh_listen or ['(no endpoint)'])}",
                      flush=True)
            await shard.run()
        finally:
            transport.close()

    with contextlib.suppress(KeyboardInterrupt, asyncio.CancelledError):
        asyncio.run(main())
    return 0


def add_shard(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "shard", help="own a slice of the fleet's links for a controller (gcs-swarm fly --shards K)",
        description="Open the links given by --connect and move their MAVLink traffic, in one batch per "
                    "burst, to the controller over Eclipse Zenoh (and its setpoints, commands and "
                    "heartbeats back). Runs until Ctrl-C or SIGTERM. Its vehicles fly their GCS-loss "
                    "failsafe if it dies.")
    p.add_argument("--connect", metavar="ENDPOINTS", required=True, action="append",
                   help="the links this shard owns, as fly --connect takes them")
    p.add_argument("--id", type=_shard_count, required=True, help="this shard's number, 0 .. K-1")
    p.add_argument("--fleet", metavar="NAME", default="default", help="the fleet's name (fly --fleet; default 'default')")
    p.add_argument("--zenoh", metavar="ENDPOINT", action="append", default=None,
                   help="the controller's (fly --zenoh-listen) or a router's Zenoh endpoint, e.g. tcp/10.0.0.1:7447")
    p.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append", default=None,
                   help="listen on this Zenoh endpoint instead (the controller connects)")
    p.add_argument("--zenoh-mode", choices=["peer", "client"], default="peer",
                   help="Zenoh session mode (client: through a router only; default peer)")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=_run_shard)


def shard_connect(args: argparse.Namespace) -> Any:
    """For ``fly`` with remote shards: the async context that gives the runner its links."""
    from ..live.shards import remote_links

    return remote_links(fleet=args.fleet, shards=args.shards, listen=args.zenoh_listen or [],
                        connect=args.zenoh or [])
