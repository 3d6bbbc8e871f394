"""The subcommands that fly or show a flight: ``fly``, ``demo`` and ``view``.

Their shared flight options (:func:`_add_flight_options`) and the :class:`~gcs_swarm.live.FlyOptions`
built from them (:func:`_fly_options`, whose errors name the flags), the asyncio entry that turns
Ctrl-C and SIGTERM into a wound-down flight (:func:`_run_async`), and the report printed at the
end (:func:`_report`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import GcsSwarmError
from ..verdict import EXIT_NOT_CONFIRMED
from .args import (
    EXIT_CODES_HELP,
    UsageError,
    _drag,
    _gcs_loss_timeout,
    _load,
    _positive_float,
    _rate,
    _seed,
    _speedup,
    _start,
    _substeps,
    _sysid_list,
    _verdict,
)
from .consoles import _add_web_option, _consoles
from .sharding import add_shards_options, remote_shards, shard_connect

# -- the flight options (fly, demo) ------------------------------------------------------------


def _output(text: str) -> str:
    """``--out SPEC``, checked (:func:`gcs_swarm.link.output_spec.parse_output`)."""
    from ..link.output_spec import parse_output

    try:
        parse_output(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _add_flight_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", metavar="MISSION", help="mission YAML file (missions/*.yaml)")
    p.add_argument("--log", metavar="DIR", default=None,
                   help="flight log directory: flight.csv, plan.json, summary.json, flight.tlog, plots")
    p.add_argument("--rate", metavar="HZ", type=_rate, default=20.0,
                   help="control rate [Hz, vehicle time] (default 20)")
    p.add_argument("--substeps", metavar="K", type=_substeps, default=8,
                   help="controller steps per control period at most: a setpoint leaves at most "
                        "1/(rate*K) after its telemetry sample (default 8; 1 = one step per period)")
    p.add_argument("--forward", metavar="HOST:PORT", default=None, type=_output,
                   help="mirror the vehicles' traffic to another ground station: the same as --out udp:HOST:PORT")
    p.add_argument("--out", metavar="SPEC", action="append", default=[], dest="outputs", type=_output,
                   help="a MAVLink output another ground station (QGroundControl, MAVProxy) watches the fleet "
                        "through, read-only: udp:HOST:PORT (we send there) or udpin:HOST:PORT (we listen), "
                        "options after commas: rw (it may command), sysids=1-5+9, rate=HZ (per message type "
                        "per vehicle); repeatable")
    p.add_argument("--stale", metavar="S", type=_positive_float, default=1.0,
                   help="telemetry older than S seconds (vehicle time) marks a vehicle lost (default 1)")
    # the safety settings default to None: given or not tells a takeover (--resume) whether to
    # keep the crashed flight's (_make_fly_options)
    p.add_argument("--on-exit", choices=["land", "hold"], default=None,
                   help="what the vehicles do at the end, on Ctrl-C and on errors (default land)")
    p.add_argument("--land-timeout", metavar="S", type=_positive_float, default=None,
                   help="seconds (vehicle time) for every vehicle to confirm the end (landed and disarmed, "
                        "or holding); land / RTL / hold are retried until then (default 180)")
    p.add_argument("--gcs-loss", choices=["land", "rtl", "off", "keep"], default=None,
                   help="what each vehicle does by itself if this ground station falls silent in flight "
                        "(set before take-off, read back, restored after landing: ArduCopter FS_GCS_ENABLE, "
                        "PX4 NAV_DLL_ACT); keep: leave the vehicles' own setting (default land)")
    p.add_argument("--gcs-loss-timeout", metavar="S", type=_gcs_loss_timeout, default=None,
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
    p.add_argument("--fence", choices=["require", "try", "off"], default=None,
                   help="the mission's geofence before take-off: uploaded and verified on every vehicle or "
                        "nothing flies (default require), uploaded where it can be and the others named "
                        "(try), or not uploaded (off)")
    p.add_argument("--battery-low", metavar="V", type=float, default=None,
                   help="volts a cell under which (for a second) a vehicle leaves the formation and lands; "
                        "its autopilot's own battery failsafe is set 0.1 V under it (default 3.4; 0: off)")
    p.add_argument("--hover-current", metavar="A", type=float, default=None,
                   help="current a vehicle draws to hover, for the energy check before take-off (default 12)")
    p.add_argument("--battery-reserve", metavar="FRACTION", type=float, default=None,
                   help="share of each pack that must be left after landing, or nothing flies (default 0.2)")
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
        from ..mqtt import add_mqtt_arguments
    except ImportError:  # the MQTT extra is not installed
        return
    add_mqtt_arguments(p)



#: The command-line flag of each FlyOptions field, for errors that name them.
_FLAGS = {"rate_hz": "--rate", "stale_s": "--stale", "substeps": "--substeps", "on_exit": "--on-exit",
          "formup_timeout_s": "--formup-timeout", "discover_timeout_s": "--discovery-timeout",
          "px4_drag_per_s": "--px4-drag", "land_timeout_s": "--land-timeout", "setpoints": "--setpoints",
          "gcs_loss_timeout_s": "--gcs-loss-timeout", "gcs_loss": "--gcs-loss", "resume_from": "--resume",
          "log_dir": "--log", "sysids": "--sysids", "then": "--then",
          "outputs": "--out", "forward": "--forward", "battery_low_cell_v": "--battery-low",
          "hover_current_a": "--hover-current", "battery_reserve": "--battery-reserve"}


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
    from ..live import FlyOptions

    kwargs: dict[str, Any] = {
        "rate_hz": args.rate, "substeps": args.substeps, "log_dir": args.log, "forward": args.forward,
        "outputs": tuple(args.outputs), "stale_s": args.stale,
        "formup_timeout_s": args.formup_timeout,
        "discover_timeout_s": args.discovery_timeout,
        "time_scaling": not args.no_time_scaling, "plots": not args.no_plots, "status": not args.quiet,
        "setpoints": args.setpoints, "signing": args.signing, "keys_file": args.keys,
        "predict": not args.no_predict}
    # the safety settings given (the rest: FlyOptions' defaults, or on --resume the crashed flight's)
    given = {name: value for name, value in (("on_exit", args.on_exit), ("land_timeout_s", args.land_timeout),
                                              ("gcs_loss", args.gcs_loss), ("gcs_loss_timeout_s", args.gcs_loss_timeout))
             if value is not None}
    kwargs |= given | {"resume_overrides": frozenset(given)}
    if args.px4_drag is not None:
        kwargs["px4_drag_per_s"] = args.px4_drag
    for name, flag in (("battery_low_cell_v", "battery_low"), ("hover_current_a", "hover_current"),
                       ("battery_reserve", "battery_reserve"), ("fence", "fence")):
        if getattr(args, flag, None) is not None:
            kwargs[name] = getattr(args, flag)
    return FlyOptions(**(kwargs | extra))


def _report(runner: Any, args: argparse.Namespace) -> int:
    from ..flightlog import format_summary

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


def _run_async(coro: Any, interrupted: Callable[[], str] | None = None) -> Any:
    """Run ``coro``; Ctrl-C and SIGTERM (what a service manager sends) both cancel it, so that
    the flight winds down the same way (land or hold as --on-exit says, confirmed, bounded;
    the demo's fleet stopped) before the process exits 130 with ``interrupted()``'s words."""
    import asyncio
    import signal

    async def main() -> Any:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        terms: list[int] = []

        def on_term() -> None:  # the first one cancels, as asyncio's Ctrl-C does; the rest wait for it
            terms.append(1)
            if len(terms) == 1:
                task.cancel()

        loop.add_signal_handler(signal.SIGTERM, on_term)
        try:
            return await coro
        finally:
            loop.remove_signal_handler(signal.SIGTERM)

    try:
        return asyncio.run(main())
    except (KeyboardInterrupt, asyncio.CancelledError):
        text = interrupted() if interrupted is not None else "gcs-swarm: interrupted"
        print(text, file=sys.stderr)
        raise SystemExit(130) from None


def _flight_interrupted(runner: Any) -> Callable[[], str]:
    """What an interrupt of ``runner``'s flight did, in words (the last line ``fly`` prints)."""
    def line() -> str:
        landing = getattr(runner, "landing", None)
        if landing is not None:
            return f"gcs-swarm: interrupted; {landing.line}"
        if not getattr(runner, "vehicles", None):
            return "gcs-swarm: interrupted before any vehicle was found; nothing was commanded"
        return "gcs-swarm: interrupted; no vehicle had been commanded to fly"
    return line


# -- view, fly, demo ---------------------------------------------------------------------------


def _run_view(args: argparse.Namespace) -> int:
    try:
        from ..web import ReplayView, WebConfig, parse_listen
    except ImportError:
        raise GcsSwarmError("view needs the web extra: pip install 'gcs-swarm[web]'") from None
    host, port = parse_listen(args.web or "127.0.0.1:8765")
    view = ReplayView(args.log_dir, WebConfig(host=host, port=port, tiles=args.tiles))

    async def serve() -> None:
        import asyncio

        async with view:
            print(f"gcs-swarm: replay of {args.log_dir} at {view.url}  (Ctrl-C to stop)", flush=True)
            await asyncio.Event().wait()

    try:
        _run_async(serve(), lambda: "gcs-swarm: replay stopped")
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
    p.add_argument("--tiles", metavar="URL|FILE", default=None, help="the map's tiles: a URL template http(s)://HOST/{z}/{x}/{y}.png the browser fetches, or a "
                        "local raster .mbtiles / .pmtiles file the ground station serves (no internet "
                        "needed); default none: a scaled grid with lat / lon labels")
    p.set_defaults(func=_run_view)


def _run_fly(args: argparse.Namespace) -> int:
    from ..live import MissionRunner
    from ..live.fleetcheck import check_fleet_arguments

    remote = remote_shards(args)  # before the mission's checks: a wrong flag fails at once
    mission = _load(args.mission)
    connect = [e for item in args.connect or [] for e in item.split(",") if e.strip()]
    if not remote:
        check_fleet_arguments(mission.name, mission.layout.size, connect, args.sysids)
    if args.then is not None and args.resume is None:
        raise UsageError("--then says what follows a takeover: give it with --resume DIR")
    extra: dict[str, Any] = {"sysids": args.sysids, "readiness_timeout_s": args.readiness_timeout,
                             "rtl_layer_m": args.rtl_layer}
    if args.resume is not None:
        extra |= {"resume_from": args.resume, "then": args.then or "continue"}
    options = _fly_options(args, **extra)
    made: list[Any] = []

    if args.preflight:
        return _run_preflight(mission, connect, options)

    async def go() -> None:
        from ..live.keyboard import keyboard_console
        from ..live.shards import local_links, report_lost_shards

        links = shard_connect(args) if remote else local_links(connect, args.shards)
        async with links as (links_, shards), _consoles(args, mission.name, web_default=None) as bind:
            runner = MissionRunner(mission, links_, options)
            made.append(runner)
            report_lost_shards(runner, shards)
            if runner.log_dir is not None and args.log is None:
                args.log = str(runner.log_dir)  # a takeover's own log (DIR/resume-K), for the report
            async with keyboard_console(runner, enabled=not args.no_keyboard):
                bind(runner)
                await runner.run()

    def interrupted() -> str:
        return _flight_interrupted(made[0])() if made else "gcs-swarm: interrupted before any link was up"

    _run_async(go(), interrupted)
    return _report(made[0], args)


def _run_preflight(mission: Any, connect: list[str], options: Any) -> int:
    """``fly --preflight``: the readiness board, printed; nonzero naming who is not ready."""
    from ..live.preflight_board import EXIT_NOT_READY, preflight_board

    def say(line: str) -> None:
        print(line, file=sys.stderr)

    board = _run_async(preflight_board(mission, connect, options, message=say))
    print(board.table())
    if board.ready:
        print(f"preflight: all {len(board.vehicles)} vehicles ready")
        return 0
    print(f"preflight: {len(board.not_ready)} of {len(board.vehicles)} vehicle(s) NOT ready: {board.why_not(1000)}")
    return EXIT_NOT_READY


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
    add_shards_options(p, remote=True)
    p.add_argument("--connect", metavar="ENDPOINTS", action="append", default=None,
                   help="udp://HOST:PORT or a range udp://127.0.0.1:14540-14582 (one vehicle per port), "
                        "udpin://HOST:PORT (one shared port, vehicles told apart by system id), "
                        "tcp://HOST:PORT, serial:///dev/ttyUSB0:57600; comma-separated or repeated")
    p.add_argument("--sysids", metavar="IDS", type=_sysid_list, default=None,
                   help="explicit mapping: uav i is the vehicle with the i-th system id (e.g. 1-43)")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="take over the airborne fleet of the flight logged in DIR, whose ground station "
                        "died (the vehicles are recognised by hardware id; nothing takes off); its own "
                        "log goes to DIR/resume-K unless --log says where")
    p.add_argument("--preflight", action="store_true",
                   help="report the readiness board (pre-arm, EKF, GPS, home, battery, distance to the launch "
                        "slot) and exit, flying nothing: exit status 0 when every vehicle is ready, 5 otherwise "
                        "(the last line names each vehicle not ready and why)")
    p.add_argument("--readiness-timeout", metavar="S", type=_positive_float, default=60.0,
                   help="seconds (wall clock) take-off (and --preflight) waits for every vehicle to be ready "
                        "before it refuses, naming each vehicle not ready and why (default 60)")
    p.add_argument("--rtl-layer", metavar="M", type=_positive_float, default=None,
                   help="a fleet-wide return layers the RTL altitudes (ArduCopter RTL_ALT, PX4 RTL_RETURN_ALT) "
                        "M metres apart per vehicle above the mission altitude (default: the safety diameter)")
    p.add_argument("--no-keyboard", action="store_true",
                   help="do not read keys from the terminal (h hold, r return, l land, k then K kill, "
                        "p pause, c continue)")
    p.add_argument("--then", choices=["continue", "home"], default=None,
                   help="with --resume: continue the mission from the log's last tick (default; every "
                        "vehicle must be flying), or bring the fleet home to the launch grid and land")
    p.set_defaults(func=_run_fly)


def _run_demo(args: argparse.Namespace) -> int:
    from ..live import fly_demo

    mission = _load(args.mission)
    if args.log is None:
        args.log = str(Path("logs") / mission.name)
    # at speed-up K the ground station's own hiccups age telemetry K times faster
    options = _fly_options(args, stale_s=max(args.stale, 0.3 * args.speedup))

    made: list[Any] = []  # the runner, once the demo's fleet is up

    async def go() -> Any:
        async with _consoles(args, mission.name, web_default="127.0.0.1:8765") as bind:
            def hook(runner: Any) -> None:
                made.append(runner)
                bind(runner)
            return await fly_demo(mission, options, autopilot=args.autopilot, speedup=args.speedup,
                                  sim_args=args.sim_args, seed=args.seed, start=args.start,
                                  runner_hook=hook, shards=args.shards)

    def interrupted() -> str:
        return _flight_interrupted(made[0])() if made else "gcs-swarm: interrupted before the simulated fleet was up"

    return _report(_run_async(go(), interrupted), args)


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
    add_shards_options(p, remote=False)
    p.add_argument("--start", metavar="HOW", type=_start, default="grid",
                   help="where the vehicles stand before take-off: grid (the mission's launch grid, "
                        "default), line[:SPACING_M] (due east, default 15 m apart) or scatter[:SEED]; "
                        "the ground station assigns and forms them up on the launch grid either way")
    p.set_defaults(func=_run_demo)
