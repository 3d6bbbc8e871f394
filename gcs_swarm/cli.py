"""The ``gcs-swarm`` command line."""

from __future__ import annotations

import argparse
import sys

from . import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs-swarm", description="Fly UAV swarms in formation over MAVLink.")
    parser.add_argument("--version", action="version", version=f"gcs-swarm {__version__}")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        print(f"gcs-swarm {__version__}")
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
