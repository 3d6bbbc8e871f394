"""The ``gcs-swarm`` command line: its parser and :func:`main`.

Each subcommand is registered by a small ``_add_NAME(subparsers)`` function listed in
:data:`SUBCOMMANDS`; it sets ``func`` on its parser to the function that runs it, which takes the
parsed arguments and returns the exit status. Errors gcs_swarm raises on purpose
(:class:`~gcs_swarm.errors.GcsSwarmError`) are printed as one line and exit with status 1.

Exit status: 0 done (and, for ``simulate`` / ``fly`` / ``demo``, the flight's verdict passed);
1 an error (a bad or refused mission, a link or vehicle failure); 2 bad usage; 3 the flight
ended but its verdict failed (:mod:`gcs_swarm.verdict`); 4 a vehicle was not confirmed landed
(or holding); 130 interrupted.

The subcommands live by what they need: :mod:`.offline` (``check``, ``simulate``, ``plot``,
``summarize``: no vehicle), :mod:`.flying` (``fly``, ``demo``, ``view``, with the consoles of
:mod:`.consoles`) and :mod:`gcs_swarm.keys_cli` (``keys``); the argument types they share are in
:mod:`.args`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from .. import __version__
from ..errors import GcsSwarmError
from .args import UsageError, _sysid_list
from .flying import _add_demo, _add_fly, _add_view
from .offline import _add_check, _add_plot, _add_simulate, _add_summarize
from .sharding import add_shard

__all__ = ["SUBCOMMANDS", "UsageError", "build_parser", "main"]


def _add_keys(subparsers: argparse._SubParsersAction) -> None:
    from ..keys_cli import add_keys

    add_keys(subparsers, _sysid_list)


#: The subcommands, in the order ``--help`` lists them. Add one by writing ``_add_NAME``.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_check,
    _add_simulate,
    _add_plot,
    _add_summarize,
    _add_fly,
    _add_demo,
    _add_view,
    _add_keys,
    add_shard,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs-swarm", description="Fly UAV swarms in formation over MAVLink.")
    parser.add_argument("--version", action="version", version=f"gcs-swarm {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        print(f"gcs-swarm {__version__}")
        return 0
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"gcs-swarm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except GcsSwarmError as exc:
        print(f"gcs-swarm {args.command}: error: {exc}", file=sys.stderr)
        return 1
