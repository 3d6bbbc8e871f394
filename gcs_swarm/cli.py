"""The ``gcs-swarm`` command line.

Each subcommand is registered by a small ``_add_NAME(subparsers)`` function listed in
:data:`SUBCOMMANDS`; it sets ``func`` on its parser to the function that runs it, which takes the
parsed arguments and returns the exit status. Errors gcs_swarm raises on purpose
(:class:`~gcs_swarm.errors.GcsSwarmError`) are printed as one line and exit with status 1.

Exit status: 0 done (and, for ``simulate`` / ``fly`` / ``demo``, the flight's verdict passed);
1 an error (a bad or refused mission, a link or vehicle failure); 2 bad usage; 3 the flight
ended but its verdict failed (:mod:`gcs_swarm.verdict`); 4 a vehicle was not confirmed landed
(or holding); 130 interrupted.

Over 500 lines because every subcommand's parser (its flags and their help) lives here beside
the small function that runs it; the work is in the packages they call.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import __version__
from .errors import GcsSwarmError
from .verdict import EXIT_NOT_CONFIRMED, EXIT_VERDICT_FAILED

EXIT_CODES_HELP = (
    "exit status: 0 the flight ended and its verdict passed (every deadline met within its "
    "tolerance, the safety radius and obstacle distances held); 1 an error (bad or refused mission, "
    f"link or vehicle failure); 2 bad usage; {EXIT_VERDICT_FAILED} the flight ended but its verdict "
    "failed (the verdict line names the worst stage, uav and figure); "
    f"{EXIT_NOT_CONFIRMED} a vehicle was not confirmed landed and disarmed (or holding) by the landing "
    "deadline (the last line names each); 130 interrupted")


def _load(path: str) -> Any:
    """Load a mission; print the feasibility check's near misses (warnings) to stderr."""
    from .mission import load_mission

    mission = load_mission(Path(path))
    for w in mission.warnings:
        print(f"gcs-swarm: warning: {mission.path}: {w}", file=sys.stderr)
    return mission


def _verdict(summary: Any) -> int:
    """Print the verdict line of a flight's summary; the exit status it gives."""
    from .verdict import flight_verdict

    if summary is None:
        print("verdict: none (no flight log: pass --log DIR to get one)")
        return 0
    v = flight_verdict(summary)
    print(v.line)
    return v.exit_code

# -- simulate ----------------------------------------------------------------------------------


def _positive_up_to(hi: float, unit: str, lo: float = 0.0) -> Callable[[str], float]:
    """An argparse type: a number within (0, hi] (or [lo, hi] for ``lo`` > 0). NaN, inf and
    absurd values would hang a flight or end in a traceback far from the flag that caused them."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (value >= lo if lo > 0 else value > 0) or not value <= hi:
            what = f"a number within [{lo:g}, {hi:g}]" if lo > 0 else f"a positive number up to {hi:g}"
            raise argparse.ArgumentTypeError(f"must be {what}{unit}, got {text!r}")
        return value
    return parse


_positive_float = _positive_up_to(1e6, " s")  # durations: up to 11.6 days
_rate = _positive_up_to(1000.0, " Hz")  # a control rate
_speedup = _positive_up_to(100.0, "", lo=0.01)  # a simulator's speed-up (the link's clock fit caps at 100)


def _plant(text: str) -> str:
    """An argparse type: the autopilot a flight is predicted or simulated on (``ardupilot``, the
    HEARTBEAT's word, is taken for ``arducopter``)."""
    from .flight.plants import PLANTS

    word = text.strip().lower()
    word = "arducopter" if word == "ardupilot" else word
    if word not in PLANTS:
        raise argparse.ArgumentTypeError(f"must be one of {', '.join(PLANTS)}, got {text!r}")
    return word


_latency = _positive_up_to(2.0, " s", lo=0.0)


def _wind(text: str) -> tuple[float, float]:
    """An argparse type: ``SPEED[@FROM_DEG]``, a steady wind [m/s] and where it blows from [deg
    clockwise from north] (ArduPilot SITL's SIM_WIND_SPD / SIM_WIND_DIR)."""
    speed_s, _, dir_s = text.partition("@")
    try:
        speed, from_deg = float(speed_s), float(dir_s) if dir_s else 0.0
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SPEED[@FROM_DEG], e.g. 5@270 (a west wind), got {text!r}") from None
    if not (0.0 <= speed <= 100.0) or not (-1e6 < from_deg < 1e6):
        raise argparse.ArgumentTypeError(f"SPEED must be within 0..100 m/s and FROM_DEG finite, got {text!r}")
    return speed, from_deg % 360.0


def _add_wind_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--wind", metavar="SPEED[@FROM_DEG]", type=_wind, default=(0.0, 0.0),
                   help="fly in a steady wind [m/s] from FROM_DEG (clockwise from north; SITL's SIM_WIND_SPD / "
                        "SIM_WIND_DIR); default calm air")
    p.add_argument("--turbulence", metavar="MPS", type=_positive_up_to(100.0, " m/s", lo=0.0), default=0.0,
                   help="turbulence intensity [m/s] (SITL's SIM_WIND_TURB), seeded")


def _disturbance(args: argparse.Namespace) -> Any:
    from .dynamics import Disturbance

    speed, from_deg = args.wind
    if speed == 0 and args.turbulence == 0:
        return None
    return Disturbance(wind_speed_mps=speed, wind_from_deg=from_deg, turbulence_mps=args.turbulence, seed=1)


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def _drag(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 <= value <= 100:
        raise argparse.ArgumentTypeError(f"must be a number within [0, 100] 1/s, got {text!r}")
    return value


def _run_simulate(args: argparse.Namespace) -> int:
    from .flight.fly import LinkDelay
    from .flightlog import format_summary
    from .offline import simulate

    stats: dict[str, Any] = {}
    t0 = time.perf_counter()
    mission = _load(args.mission)
    plant = args.autopilot
    if plant != "ideal":  # flown as fly flies this autopilot: re-planned for its loop delay
        from .flight.predict import planned_for

        mission = planned_for(mission, plant)
    summary = simulate(mission, args.log, rate_hz=args.rate,
                       time_scaling=not args.no_time_scaling, progress=not args.quiet, stats=stats,
                       plant=plant, setpoints=args.setpoints, link=LinkDelay(telemetry_s=args.latency),
                       disturbance=_disturbance(args), seed=1)
    wall = time.perf_counter() - t0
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


# -- summarize ---------------------------------------------------------------------------------


def _run_summarize(args: argparse.Namespace) -> int:
    import warnings

    from .flightlog import SUMMARY_JSON, format_summary, summarize, write_summary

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


# -- fly / demo --------------------------------------------------------------------------------


def _sysid_list(text: str) -> list[int]:
    """``1-10,12`` -> [1, ..., 10, 12]."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, sep, hi = part.partition("-")
        try:
            ids = list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected system ids like 1-10,12, got {text!r}") from None
        if not ids or any(not 1 <= i <= 255 for i in ids):
            raise argparse.ArgumentTypeError(f"system ids must be within 1..255, got {part!r}")
        out.extend(ids)
    return out


def _substeps(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--substeps must be an integer, got {text!r}") from None
    if not 1 <= k <= 100:
        raise argparse.ArgumentTypeError(f"--substeps must be within 1..100, got {k}")
    return k


def _start(text: str) -> str:
    kind, _, arg = text.partition(":")
    try:
        if kind == "grid" and not arg:
            return text
        if kind == "line" and (not arg or 0 < float(arg) <= 1e4):
            return text
        if kind == "scatter" and (not arg or int(arg) >= 0):
            return text
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"expected grid, line[:SPACING_M within (0, 10000]] or scatter[:SEED >= 0], got {text!r}")


def _gcs_loss_timeout(text: str) -> float:
    from .live.failsafe import check_gcs_loss

    value = _positive_float(text)
    try:
        check_gcs_loss("land", value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


def _add_flight_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", metavar="MISSION", help="mission YAML file (missions/*.yaml)")
    p.add_argument("--log", metavar="DIR", default=None,
                   help="flight log directory: flight.csv, plan.json, summary.json, flight.tlog, plots")
    p.add_argument("--rate", metavar="HZ", type=_rate, default=20.0,
                   help="control rate [Hz, vehicle time] (default 20)")
    p.add_argument("--substeps", metavar="K", type=_substeps, default=8,
                   help="controller steps per control period at most: a setpoint leaves at most "
                        "1/(rate*K) after its telemetry sample (default 8; 1 = one step per period)")
    p.add_argument("--forward", metavar="HOST:PORT", default=None,
                   help="mirror the vehicles' traffic to another ground station (QGroundControl, MAVProxy)")
    p.add_argument("--stale", metavar="S", type=_positive_float, default=1.0,
                   help="telemetry older than S seconds (vehicle time) marks a vehicle lost (default 1)")
    p.add_argument("--on-exit", choices=["land", "hold"], default="land",
                   help="what the vehicles do at the end, on Ctrl-C and on errors (default land)")
    p.add_argument("--land-timeout", metavar="S", type=_positive_float, default=180.0,
                   help="seconds (vehicle time) for every vehicle to confirm the end (landed and disarmed, "
                        "or holding); land / RTL / hold are retried until then (default 180)")
    p.add_argument("--gcs-loss", choices=["land", "rtl", "off", "keep"], default="land",
                   help="what each vehicle does by itself if this ground station falls silent in flight "
                        "(set before take-off, read back, restored after landing: ArduCopter FS_GCS_ENABLE, "
                        "PX4 NAV_DLL_ACT); keep: leave the vehicles' own setting (default land)")
    p.add_argument("--gcs-loss-timeout", metavar="S", type=_gcs_loss_timeout, default=5.0,
                   help="after S seconds (vehicle time) without this ground station's heartbeat "
                        "(ArduCopter FS_GCS_TIMEOUT 2-120, PX4 COM_DL_LOSS_T whole seconds 5-300; default 5)")
    p.add_argument("--formup-timeout", metavar="S", type=_positive_float, default=120.0,
                   help="seconds (vehicle time) for take-off and form-up (default 120)")
    p.add_argument("--discovery-timeout", metavar="S", type=_positive_float, default=30.0,
                   help="seconds (wall clock) to wait for every vehicle's heartbeat (default 30)")
    p.add_argument("--no-time-scaling", action="store_true", help="nominal gains only")
    p.add_argument("--setpoints", choices=["velaccel", "accel"], default="velaccel",
                   help="velocity + acceleration feed-forward (default; what real ArduCopter and PX4 "
                        "fly as commanded) or acceleration only (type_mask 0x0C3F)")
    p.add_argument("--px4-drag", metavar="PER_S", type=_drag, default=None,
                   help="drag feed-forward for PX4 vehicles [1/s] (default 0.78, PX4 SIH's airframe; "
                        "0: off)")
    p.add_argument("--no-plots", action="store_true", help="do not draw the plots at the end")
    p.add_argument("--no-predict", action="store_true",
                   help="do not predict the mission on the found autopilots' models before take-off (the "
                        "closed loop gcs-swarm check prints; a mission it refuses is not flown)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--signing", choices=["require", "prefer", "off"], default="off",
                   help="MAVLink 2 signing: require (only frames signed with each vehicle's key count; a "
                        "vehicle that does not sign is refused at start-up), prefer (sign everything, "
                        "check vehicles that have a key, take the others unsigned), off (default)")
    p.add_argument("--keys", metavar="FILE", default=None,
                   help="signing key file (default $GCS_SWARM_KEYS or ~/.config/gcs-swarm/signing-keys.json)")
    _add_web_option(p)
    try:
        from .mqtt import add_mqtt_arguments
    except ImportError:  # the MQTT extra is not installed
        return
    add_mqtt_arguments(p)


class UsageError(GcsSwarmError, ValueError):
    """Options that are each valid but do not fit together (exit status 2, as argparse's)."""


#: The command-line flag of each FlyOptions field, for errors that name them.
_FLAGS = {"rate_hz": "--rate", "stale_s": "--stale", "substeps": "--substeps", "on_exit": "--on-exit",
          "formup_timeout_s": "--formup-timeout", "discover_timeout_s": "--discovery-timeout",
          "px4_drag_per_s": "--px4-drag", "land_timeout_s": "--land-timeout", "setpoints": "--setpoints",
          "gcs_loss_timeout_s": "--gcs-loss-timeout", "gcs_loss": "--gcs-loss", "resume_from": "--resume",
          "log_dir": "--log", "sysids": "--sysids", "then": "--then"}


def _fly_options(args: argparse.Namespace, **extra: Any) -> Any:
    """The FlyOptions of ``args``; :class:`UsageError` naming the flags if they do not fit."""
    try:
        return _make_fly_options(args, **extra)
    except ValueError as exc:
        text = str(exc)
        for attr, flag in sorted(_FLAGS.items(), key=lambda kv: -len(kv[0])):
            text = text.replace(f"FlyOptions.{attr}", flag)
        raise UsageError(text) from None


def _make_fly_options(args: argparse.Namespace, **extra: Any) -> Any:
    from .live import FlyOptions

    kwargs: dict[str, Any] = {
        "rate_hz": args.rate, "substeps": args.substeps, "log_dir": args.log, "forward": args.forward, "stale_s": args.stale,
        "on_exit": args.on_exit, "formup_timeout_s": args.formup_timeout,
        "discover_timeout_s": args.discovery_timeout,
        "time_scaling": not args.no_time_scaling, "plots": not args.no_plots, "status": not args.quiet,
        "setpoints": args.setpoints, "gcs_loss": args.gcs_loss, "gcs_loss_timeout_s": args.gcs_loss_timeout,
        "land_timeout_s": args.land_timeout, "signing": args.signing, "keys_file": args.keys,
        "predict": not args.no_predict}
    if args.px4_drag is not None:
        kwargs["px4_drag_per_s"] = args.px4_drag
    return FlyOptions(**(kwargs | extra))


def _report(runner: Any, args: argparse.Namespace) -> int:
    from .flightlog import format_summary

    if runner.summary is not None:
        print(format_summary(runner.summary))
        live = runner.summary.get("live", {})
        rate = live.get("setpoint_rate_hz", {})
        print(f"setpoints: {rate.get('median', float('nan')):.1f} Hz per vehicle (median, vehicle time), "
              f"tick {live.get('tick_ms', {}).get('p99', float('nan')):.2f} ms p99, "
              f"lost events {live.get('lost_events', 0)}, positions late {live.get('stale_dropped', 0)}, "
              f"jumps {live.get('position_jumps', 0)}"
              + (f", signing {live['signing']}: {live.get('signature_failures', 0)} frame(s) refused"
                 if live.get("signing", "off") != "off" else ""))
        anomalies = live.get("link_anomalies") or {}
        refused = {k: v for k, v in anomalies.items() if v and k not in ("stale_dropped", "position_jumps")}
        if refused:
            print("link refused: " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in refused.items()))
    if args.log:
        log = Path(args.log)
        print(f"log: {log / 'flight.csv'}, {log / 'plan.json'}, {log / 'summary.json'}, {log / 'flight.tlog'}"
              + ("" if args.no_plots else f", {log / 'trajectories.png'}, {log / 'errors.png'}"))
    status = _verdict(runner.summary)
    landing = getattr(runner, "landing", None)
    if landing is not None and not landing.ok:
        print(landing.line)  # the last line: who is still up
        return EXIT_NOT_CONFIRMED
    return status


def _run_async(coro: Any) -> Any:
    import asyncio
    import signal

    # SIGTERM like Ctrl-C: the flight is wound down (land/hold, the demo's fleet stopped)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        return asyncio.run(coro)
    except KeyboardInterrupt:
        print("gcs-swarm: interrupted; the vehicles were told to land (or hold)", file=sys.stderr)
        raise SystemExit(130) from None


def _mqtt_link(args: argparse.Namespace, mission_name: str) -> Any:
    """The MQTT link for ``--mqtt URL`` (None without it)."""
    try:
        from .mqtt import MqttConfig
    except ImportError:  # the MQTT extra is not installed
        return None
    cfg = MqttConfig.from_args(args, swarm_name=mission_name)
    if cfg is None:
        return None
    from .live.mqtt_link import MqttLink

    return MqttLink(cfg)


# -- the web view (--web, view) ----------------------------------------------------------------


def _add_web_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--web", metavar="[HOST:]PORT", default=None,
                   help="serve the live view (top and side views, stage, errors, links, events, operator "
                        "controls) on 127.0.0.1:PORT, or HOST:PORT; demo: on by default (127.0.0.1:8765)")
    p.add_argument("--no-web", action="store_true", help="demo: no web view")


def _web_view(args: argparse.Namespace, *, default: str | None) -> Any:
    """The live web view of ``--web`` (``default`` without it; None: none), or None."""
    listen = None if args.no_web else (args.web or default)
    if listen is None:
        return None
    try:
        from .web import LiveView, WebConfig, parse_listen
    except ImportError:
        if args.web:
            raise GcsSwarmError("--web needs the web extra: pip install 'gcs-swarm[web]'") from None
        return None  # the demo's default view without the extra: none
    host, port = parse_listen(listen)
    return LiveView(WebConfig(host=host, port=port, stale_s=args.stale))


@contextlib.asynccontextmanager
async def _consoles(args: argparse.Namespace, mission_name: str, *, web_default: str | None) -> Any:
    """The MQTT link and the web view asked for; yields the hook binding both to a runner."""
    link = _mqtt_link(args, mission_name)
    view = _web_view(args, default=web_default)
    async with contextlib.AsyncExitStack() as stack:
        if link is not None:
            await stack.enter_async_context(link)
        if view is not None:
            try:
                await stack.enter_async_context(view)
            except GcsSwarmError:
                if args.web:
                    raise
                view = _web_view(args, default="127.0.0.1:0")  # the demo's default port is taken
                await stack.enter_async_context(view)
            print(f"gcs-swarm: live view at {view.url}  (the token in it allows commands)", flush=True)

        def bind(runner: Any) -> None:
            if link is not None:
                link.bind(runner)
            if view is not None:
                view.bind(runner)  # after the MQTT link: it chains the link's hook
        yield bind


def _run_view(args: argparse.Namespace) -> int:
    try:
        from .web import ReplayView, WebConfig, parse_listen
    except ImportError:
        raise GcsSwarmError("view needs the web extra: pip install 'gcs-swarm[web]'") from None
    host, port = parse_listen(args.web or "127.0.0.1:8765")
    view = ReplayView(args.log_dir, WebConfig(host=host, port=port))

    async def serve() -> None:
        import asyncio

        async with view:
            print(f"gcs-swarm: replay of {args.log_dir} at {view.url}  (Ctrl-C to stop)", flush=True)
            await asyncio.Event().wait()

    try:
        _run_async(serve())
    except SystemExit as exc:
        return 0 if exc.code == 130 else int(exc.code or 0)
    return 0


def _add_view(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "view", help="replay a flight log in the browser (the live view's page, with a timeline)",
        description="Serve the page of the live view on a recorded flight (DIR/flight.csv, plan.json, "
                    "summary.json): scrub the timeline, play at 1-50x, jump to each stage deadline "
                    "with its errors. Prints the URL; Ctrl-C stops.")
    p.add_argument("log_dir", metavar="DIR", help="flight log directory")
    p.add_argument("--web", metavar="[HOST:]PORT", default=None, help="where to serve (default 127.0.0.1:8765)")
    p.set_defaults(func=_run_view)


def _run_fly(args: argparse.Namespace) -> int:
    from .live import MissionRunner
    from .live.fleetcheck import check_fleet_arguments

    mission = _load(args.mission)
    connect = [e for item in args.connect for e in item.split(",") if e.strip()]
    check_fleet_arguments(mission.name, mission.layout.size, connect, args.sysids)
    if args.then is not None and args.resume is None:
        raise UsageError("--then says what follows a takeover: give it with --resume DIR")
    extra: dict[str, Any] = {"sysids": args.sysids}
    if args.resume is not None:
        extra |= {"resume_from": args.resume, "then": args.then or "continue"}
    runner = MissionRunner(mission, connect, _fly_options(args, **extra))
    if runner.log_dir is not None and args.log is None:
        args.log = str(runner.log_dir)  # a takeover's own log (DIR/resume-K), for the report

    async def go() -> None:
        async with _consoles(args, mission.name, web_default=None) as bind:
            bind(runner)
            await runner.run()

    _run_async(go())
    return _report(runner, args)


def _add_fly(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "fly", help="fly a mission with vehicles that are already running (MAVLink over UDP/TCP/serial)",
        description="Discover the vehicles, request their telemetry, take off (ArduPilot: GUIDED, arm, "
                    "takeoff; PX4: setpoints, OFFBOARD, arm), form up at the mission altitude, fly the "
                    "mission with velocity + acceleration setpoints at the control rate, then land. uav i is the "
                    "i-th vehicle in discovery order (endpoint order, then system id) unless --sysids "
                    "gives the mapping. fly follows the vehicles' own clock (their message "
                    "timestamps): a simulator run faster than real time (vehicle-sim --speedup K) "
                    "is flown at its pace, so fly has no speed-up option. The endpoint and system-id "
                    "counts are checked against the mission's uavs before discovery.",
        epilog=EXIT_CODES_HELP)
    _add_flight_options(p)
    p.add_argument("--connect", metavar="ENDPOINTS", required=True, action="append",
                   help="udp://HOST:PORT or a range udp://127.0.0.1:14540-14582 (one vehicle per port), "
                        "udpin://HOST:PORT (one shared port, vehicles told apart by system id), "
                        "tcp://HOST:PORT, serial:///dev/ttyUSB0:57600; comma-separated or repeated")
    p.add_argument("--sysids", metavar="IDS", type=_sysid_list, default=None,
                   help="explicit mapping: uav i is the vehicle with the i-th system id (e.g. 1-43)")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="take over the airborne fleet of the flight logged in DIR, whose ground station "
                        "died (the vehicles are recognised by hardware id; nothing takes off); its own "
                        "log goes to DIR/resume-K unless --log says where")
    p.add_argument("--then", choices=["continue", "home"], default=None,
                   help="with --resume: continue the mission from the log's last tick (default; every "
                        "vehicle must be flying), or bring the fleet home to the launch grid and land")
    p.set_defaults(func=_run_fly)


def _run_demo(args: argparse.Namespace) -> int:
    from .live import fly_demo

    mission = _load(args.mission)
    if args.log is None:
        args.log = str(Path("logs") / mission.name)
    # at speed-up K the ground station's own hiccups age telemetry K times faster
    options = _fly_options(args, stale_s=max(args.stale, 0.3 * args.speedup))

    async def go() -> Any:
        async with _consoles(args, mission.name, web_default="127.0.0.1:8765") as bind:
            return await fly_demo(mission, options, autopilot=args.autopilot, speedup=args.speedup,
                                  sim_args=args.sim_args, seed=args.seed, start=args.start,
                                  runner_hook=bind)

    return _report(_run_async(go()), args)


def _add_demo(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo", help="fly a mission live with a simulated fleet (vehicle-sim as a child process)",
        description="Start vehicle-sim with one vehicle per uav, each on the ground at its launch "
                    "position around the home, fly MISSION over MAVLink/UDP as `gcs-swarm fly` does, "
                    "land, stop the fleet, and leave the log (default logs/MISSION_NAME) and the plots.",
        epilog=EXIT_CODES_HELP)
    _add_flight_options(p)
    p.add_argument("--speedup", metavar="K", type=_speedup, default=1.0,
                   help="run the simulator K times faster than real time (default 1)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot")
    p.add_argument("--sim-args", metavar="ARGS", default="",
                   help='more vehicle-sim options, quoted (e.g. "--loss 0.1 --silent 5@60")')
    p.add_argument("--seed", type=_seed, default=None, help="the simulator's seed")
    p.add_argument("--start", metavar="HOW", type=_start, default="grid",
                   help="where the vehicles stand before take-off: grid (the mission's launch grid, "
                        "default), line[:SPACING_M] (due east, default 15 m apart) or scatter[:SEED]; "
                        "the ground station assigns and forms them up on the launch grid either way")
    p.set_defaults(func=_run_demo)


# -- check -------------------------------------------------------------------------------------


def _run_check(args: argparse.Namespace) -> int:
    import json

    from .errors import InfeasibleStageError
    from .flight.predict import predict_flight
    from .mission import load_mission
    from .mission.feasibility import predict_feasibility
    from .mission.report import check_report, format_check

    t0 = time.perf_counter()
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
    report["check_s"] = round(time.perf_counter() - t0, 2)
    if args.homes_file:
        from .live.demo import launch_homes, write_homes_file

        report["homes_file"] = str(write_homes_file(args.homes_file, launch_homes(mission)))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_check(report))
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
    return 0 if result.ok else 1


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


# -- the parser --------------------------------------------------------------------------------

#: The subcommands, in the order ``--help`` lists them. Add one by writing ``_add_NAME``.
def _add_keys(subparsers: argparse._SubParsersAction) -> None:
    from .keys_cli import add_keys

    add_keys(subparsers, _sysid_list)


SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_check,
    _add_simulate,
    _add_plot,
    _add_summarize,
    _add_fly,
    _add_demo,
    _add_view,
    _add_keys,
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


if __name__ == "__main__":
    sys.exit(main())
