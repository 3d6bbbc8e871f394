"""The ``gcs-swarm`` command line.

Each subcommand is registered by a small ``_add_NAME(subparsers)`` function listed in
:data:`SUBCOMMANDS`; it sets ``func`` on its parser to the function that runs it, which takes the
parsed arguments and returns the exit status. Errors gcs_swarm raises on purpose
(:class:`~gcs_swarm.errors.GcsSwarmError`) are printed as one line and exit with status 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import __version__
from .errors import GcsSwarmError

# -- simulate ----------------------------------------------------------------------------------


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _run_simulate(args: argparse.Namespace) -> int:
    from .flightlog import format_summary
    from .offline import simulate

    stats: dict[str, Any] = {}
    t0 = time.perf_counter()
    summary = simulate(args.mission, args.log, rate_hz=args.rate,
                       time_scaling=not args.no_time_scaling, progress=not args.quiet, stats=stats)
    wall = time.perf_counter() - t0
    print(format_summary(summary))
    print(f"flew {stats['mission_s']:.1f} s of mission at {stats['rate_hz']:g} Hz in {wall:.2f} s "
          f"({stats['mission_s'] / wall:.0f}x real time)"
          + ("" if not args.no_time_scaling else "; time scaling off"))
    log = Path(args.log)
    print(f"log: {log / 'flight.csv'}, {log / 'plan.json'}, {log / 'summary.json'}")
    return 0


def _add_simulate(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="fly a mission offline on the simulator's dynamics model and write its flight log",
        description="Fly MISSION in-process: the swarm controller at the control rate on "
                    "vehicle_sim's point-mass model (no MAVLink). Writes DIR/flight.csv, "
                    "DIR/plan.json and DIR/summary.json, and prints the summary.")
    p.add_argument("mission", metavar="MISSION", help="mission YAML file (missions/*.yaml)")
    p.add_argument("--log", metavar="DIR", required=True, help="flight log directory (created if missing)")
    p.add_argument("--rate", metavar="HZ", type=_positive_float, default=None,
                   help="control rate [Hz] (default: the mission's control_rate_hz)")
    p.add_argument("--no-time-scaling", action="store_true",
                   help="fly the same stages with the nominal gains only (no prescribed-time scaling)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_simulate)


# -- plot --------------------------------------------------------------------------------------


def _run_plot(args: argparse.Namespace) -> int:
    from .plotting import plot_flight

    for path in plot_flight(args.log_dir):
        print(path)
    return 0


def _add_plot(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "plot", help="draw a flight log's trajectories and tracking errors (PNG)",
        description="Read DIR/flight.csv and DIR/plan.json; write DIR/trajectories.png (top and "
                    "side views, obstacles, coloured by group) and DIR/errors.png (tracking error "
                    "per group with the stage deadlines), and print their paths.")
    p.add_argument("log_dir", metavar="DIR", help="flight log directory")
    p.set_defaults(func=_run_plot)


# -- the parser --------------------------------------------------------------------------------

#: The subcommands, in the order ``--help`` lists them. Add one by writing ``_add_NAME``.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_simulate,
    _add_plot,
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
    except GcsSwarmError as exc:
        print(f"gcs-swarm {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
