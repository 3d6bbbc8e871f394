"""The subcommands that need no vehicle: ``simulate``, ``plot``, ``summarize`` and ``check``.

Each ``_add_NAME`` registers its parser and sets ``func`` to its ``_run_NAME``; the work is in
:mod:`gcs_swarm.offline`, :mod:`gcs_swarm.plotting`, :mod:`gcs_swarm.flightlog` and
:mod:`gcs_swarm.mission`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..clock import cpu_cost_s
from .args import (
    EXIT_CODES_HELP,
    UsageError,
    _add_wind_options,
    _disturbance,
    _latency,
    _load,
    _plant,
    _rate,
    _verdict,
)

# -- simulate ----------------------------------------------------------------------------------


def _run_simulate(args: argparse.Namespace) -> int:
    from ..flight.fly import LinkDelay
    from ..flightlog import format_summary
    from ..offline import simulate

    stats: dict[str, Any] = {}
    t0 = cpu_cost_s()
    mission = _load(args.mission)
    plant = args.autopilot
    if plant != "ideal":  # flown as fly flies this autopilot: re-planned for its loop delay
        from ..flight.predict import planned_for

        mission = planned_for(mission, plant)
    summary = simulate(mission, args.log, rate_hz=args.rate,
                       time_scaling=not args.no_time_scaling, progress=not args.quiet, stats=stats,
                       plant=plant, setpoints=args.setpoints, link=LinkDelay(telemetry_s=args.latency),
                       disturbance=_disturbance(args), seed=1)
    wall = cpu_cost_s() - t0
    print(format_summary(summary))
    print(f"flew {stats['mission_s']:.1f} s of mission at {stats['rate_hz']:g} Hz on {_plant_words(plant)} "
          f"in {wall:.2f} s ({stats['mission_s'] / wall:.0f}x real time)"
          + ("" if not args.no_time_scaling else "; time scaling off")
          + (f"; telemetry {args.latency:g} s old" if args.latency else ""))
    log = Path(args.log)
    print(f"log: {log / 'flight.csv'}, {log / 'plan.json'}, {log / 'summary.json'}")
    return _verdict(summary)


def _plant_words(plant: str) -> str:
    return {"arducopter": "ArduCopter's model (vehicle-sim's AC_PosControl and airframe, fitted to ArduCopter SITL)",
            "px4": "PX4's model (vehicle-sim's PositionControl and airframe, fitted to PX4 SIH)",
            "ideal": "the ideal airframe (the paper's double integrator with the mission's limits and lag)"}[plant]


def _add_simulate(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="fly a mission offline through the flight kernel on an autopilot's model and write its flight log",
        description="Fly MISSION in-process, with no MAVLink: the ground station's flight kernel (the same "
                    "per-tick decision `fly` makes) at the control rate, its setpoints flown by an "
                    "autopilot's model (vehicle-sim's ArduCopter or PX4 position controller and airframe, "
                    "fitted to the real ones) or by the ideal airframe. Writes DIR/flight.csv, "
                    "DIR/plan.json and DIR/summary.json, and prints the summary and the verdict.",
        epilog=EXIT_CODES_HELP)
    p.add_argument("mission", metavar="MISSION", help="mission YAML file (missions/*.yaml)")
    p.add_argument("--log", metavar="DIR", required=True, help="flight log directory (created if missing)")
    p.add_argument("--rate", metavar="HZ", type=_rate, default=None,
                   help="control rate [Hz] (default: the mission's control_rate_hz)")
    p.add_argument("--no-time-scaling", action="store_true",
                   help="fly the same stages with the nominal gains only (no prescribed-time scaling)")
    p.add_argument("--autopilot", "--plant", dest="autopilot", metavar="NAME", type=_plant, default="arducopter",
                   help="what flies the setpoints: arducopter (default, what vehicle-sim and fly fly by default), "
                        "px4, or ideal (the paper's double integrator); an autopilot's mission is re-planned "
                        "for its loop delay as fly re-plans it")
    p.add_argument("--setpoints", choices=["velaccel", "accel"], default="velaccel",
                   help="velocity + acceleration (default, as fly sends) or acceleration only")
    p.add_argument("--latency", metavar="S", type=_latency, default=0.0,
                   help="telemetry age [s of vehicle time, within 0..2]: the kernel sees each sample that old "
                        "(default 0)")
    _add_wind_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_simulate)


# -- plot --------------------------------------------------------------------------------------


def _run_plot(args: argparse.Namespace) -> int:
    from ..plotting import plot_flight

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


# -- summarize ---------------------------------------------------------------------------------


def _run_summarize(args: argparse.Namespace) -> int:
    import warnings

    from ..flightlog import SUMMARY_JSON, format_summary, summarize, write_summary

    log = Path(args.log_dir)
    target = log / SUMMARY_JSON
    existed = target.exists()
    if existed and not args.force:
        raise UsageError(f"{target} exists (the flight's own summary, with its live figures); "
                         "--force rebuilds it from flight.csv and plan.json alone")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = summarize(log)
    notes = [str(w.message) for w in caught]
    for note in notes:
        print(f"gcs-swarm summarize: note: {note}", file=sys.stderr)
    summary["rebuilt"] = {"from": ["flight.csv", "plan.json"], "notes": notes,
                          "why": "rebuilt with --force" if existed
                          else "no summary.json was written (the ground station did not finish)"}
    path = write_summary(log, summary)
    print(format_summary(summary))
    print(path)
    return 0


def _add_summarize(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "summarize", help="rebuild a flight log's summary.json from its flight.csv and plan.json",
        description="For a flight whose ground station did not finish (killed, crashed, power "
                    "lost): read DIR/flight.csv (a last line cut short is dropped, with a note) "
                    "and DIR/plan.json, write DIR/summary.json (per-stage deadline errors, min "
                    "separation, obstacle clearance, limits; marked 'rebuilt', without the live "
                    "loop's figures) and print it.")
    p.add_argument("log_dir", metavar="DIR", help="flight log directory")
    p.add_argument("--force", action="store_true",
                   help="replace an existing summary.json (its live figures are lost)")
    p.set_defaults(func=_run_summarize)



# -- check -------------------------------------------------------------------------------------


def _run_check(args: argparse.Namespace) -> int:
    import json

    from ..errors import InfeasibleStageError
    from ..flight.predict import predict_flight
    from ..mission import load_mission
    from ..mission.feasibility import predict_feasibility
    from ..mission.report import check_report, format_check

    t0 = cpu_cost_s()
    mission = load_mission(Path(args.mission), check=False)
    linear = predict_feasibility(mission)
    checked = mission.checked(linear)
    if args.linear or not linear.ok:
        # refused by the loader's own check (or asked for): its figures are the answer
        flown, result = checked, linear
    else:
        try:
            flown, result = predict_flight(checked, args.autopilot, disturbance=_disturbance(args))
        except InfeasibleStageError as exc:  # the re-plan for the autopilot's loop delay refused it
            print(f"gcs-swarm: {exc}", file=sys.stderr)
            return 1
    report = check_report(flown, result)
    from ..fence.envelope import fence_report

    report["geofence"], fence_verdict = fence_report(flown, result.path_ned_m)
    report["check_s"] = round(cpu_cost_s() - t0, 2)
    if args.homes_file:
        from ..live.demo import launch_homes, write_homes_file

        report["homes_file"] = str(write_homes_file(args.homes_file, launch_homes(mission)))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_check(report))
        if flown.spec.geofence.enabled:
            from ..fence import mission_fence

            print("\n".join(mission_fence(flown, result.path_ned_m).lines()))
            if fence_verdict is not None:
                print(fence_verdict.line())
        speed, from_deg = args.wind
        air = (f", in a {speed:g} m/s wind from {from_deg:g} deg" if speed else "") + (
            f", turbulence {args.turbulence:g} m/s" if args.turbulence else "")
        print(f"checked in {report['check_s']:.2f} s on " + (
            "the loader's linear prediction (the laws on the ideal airframe)" if result.autopilot == "linear"
            else _plant_words(result.autopilot) + ", in closed loop through the flight kernel"
            + (air or ", in calm air")))
        if args.homes_file:
            print(f"launch grid: {report['homes_file']} (vehicle-sim --count {mission.layout.size} "
                  f"--homes-file {report['homes_file']})")
    fence_ok = fence_verdict is None or fence_verdict.ok or not flown.spec.geofence.enabled
    return 0 if result.ok and fence_ok else 1


def _add_check(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "check", help="dry-run a mission: per stage the formation, the predicted peaks, clearances and verdict",
        description="Load MISSION and predict every stage without flying it: the mission is flown in "
                    "memory through the ground station's flight kernel on the autopilot's model (as `fly` "
                    "would fly it on that autopilot, re-planned for its loop delay), and per stage the "
                    "formation's extent (length along its heading x width), the leader's position and "
                    "heading at the deadline, the peak acceleration and speed against what the stage may "
                    "use, the miss at the deadline, the minimum separation and the minimum clearance to "
                    "each obstacle, and the stage's verdict are printed; then the detours the planner "
                    "timed around obstacles, the near misses (within 20 % of a margin) and the reasons "
                    "for any refusal.",
        epilog="exit status: 0 the mission is admitted (warnings allowed); 1 it is refused or the "
               "file is bad; 2 bad usage")
    p.add_argument("mission", metavar="MISSION", help="mission YAML file (missions/*.yaml)")
    p.add_argument("--autopilot", metavar="NAME", type=_plant, default="arducopter",
                   help="the autopilot to predict on: arducopter (default, what vehicle-sim and fly fly by "
                        "default), px4 or ideal (the paper's double integrator)")
    p.add_argument("--linear", action="store_true",
                   help="only the loader's linear prediction (the laws on the ideal airframe; fast, no safety "
                        "term, no saturation)")
    _add_wind_options(p)
    p.add_argument("--closed-loop", action="store_true", help=argparse.SUPPRESS)  # the default now
    p.add_argument("--json", action="store_true", help="print the report as JSON (for tools)")
    p.add_argument("--homes-file", metavar="FILE", default=None,
                   help="also write the mission's launch grid (one [lat, lon, alt] per uav, the leader at "
                        "vehicle-sim's default home) for vehicle-sim --homes-file, as demo does")
    p.set_defaults(func=_run_check)
