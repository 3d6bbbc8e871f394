"""``vehicle-sim``: run a fleet of simulated MAVLink vehicles until Ctrl-C / SIGTERM.

When every socket is bound it prints one JSON line to stdout::

    {"event": "ready", "autopilot": "ardupilot", "speedup": 1.0,
     "endpoints": [{"index": 0, "host": "127.0.0.1", "port": 14550, "sysid": 1}, ...]}

and, every ``--status-interval`` seconds, a status line with the bad-input counters to stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import signal
import sys
from collections.abc import Callable, Sequence

from gcs_swarm.errors import KeyFileError
from gcs_swarm.wire.keyfile import load_keys

from .dynamics import Disturbance, VehicleLimits
from .errors import SimConfigError
from .fleet import SimFleet
from .homes import DEFAULT_HOME, load_homes, parse_home
from .poscontrol import AIRFRAMES

__all__ = ["build_parser", "main"]


def _real(lo: float, hi: float, *, lo_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number within [lo, hi] (``lo_open``: (lo, hi]). No value a
    user can type gets past it to become a traceback, a hang or NaN in the physics."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi):
            raise argparse.ArgumentTypeError(
                f"must be a number within {'(' if lo_open else '['}{lo:g}, {hi:g}], got {text!r}")
        return value
    return parse


def _integer(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer within [lo, hi] (no upper bound with ``hi`` None)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"must be an integer within {lo}..{'' if hi is None else hi}, "
                                             f"got {text!r}")
        return value
    return parse


_SECONDS = _real(0.0, 1e6)  # a duration [s]: 0 .. 11.6 days
_STD = _real(0.0, 1e3)  # a noise's standard deviation


def _addr(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def _per_vehicle(kind: str, lo: float, hi: float) -> Callable[[str], tuple[int | None, float]]:
    """``VALUE`` (fleet-wide) or ``IDX=VALUE`` (one vehicle), VALUE within [lo, hi]."""
    def parse(text: str) -> tuple[int | None, float]:
        idx, sep, val = text.rpartition("=")
        try:
            out = (int(idx) if sep else None), float(val)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind} or IDX={kind}, got {text!r}") from None
        if not (math.isfinite(out[1]) and lo <= out[1] <= hi) or (out[0] is not None and out[0] < 0):
            raise argparse.ArgumentTypeError(f"expected {kind} within [{lo:g}, {hi:g}] and IDX >= 0, got {text!r}")
        return out
    return parse


def _silent(text: str) -> tuple[int | None, float, float]:
    """``IDX@T`` or ``IDX@T:DURATION`` (IDX may be ``all``), sim seconds."""
    try:
        idx, _, rest = text.partition("@")
        start, _, dur = rest.partition(":")
        out = (None if idx == "all" else int(idx)), float(start), (float(dur) if dur else math.inf)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected IDX@T or IDX@T:DURATION, got {text!r}") from None
    if (out[0] is not None and out[0] < 0) or not (math.isfinite(out[1]) and out[1] >= 0) or not out[2] > 0:
        raise argparse.ArgumentTypeError(f"expected IDX >= 0, T >= 0 s and DURATION > 0 s, got {text!r}")
    return out


def _no_position(text: str) -> tuple[int, float]:
    """``IDX`` or ``IDX@T`` (sim seconds; without T: never)."""
    idx, _, at = text.partition("@")
    try:
        out = int(idx), (float(at) if at else math.inf)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected IDX or IDX@T, got {text!r}") from None
    if out[0] < 0 or not out[1] >= 0:
        raise argparse.ArgumentTypeError(f"expected IDX >= 0 and T >= 0 s, got {text!r}")
    return out


def parse_wind(text: str) -> tuple[float, float]:
    """``SPEED[@FROM_DEG]`` -> (speed [m/s], direction it blows from [deg]); SimConfigError
    naming ``--wind`` otherwise."""
    speed_s, _, dir_s = str(text).partition("@")
    try:
        speed = float(speed_s)
        from_deg = float(dir_s) if dir_s else 0.0
        if not (math.isfinite(speed) and 0.0 <= speed <= 100.0 and math.isfinite(from_deg)):
            raise ValueError
    except ValueError:
        raise SimConfigError(f"expected SPEED[@FROM_DEG] with SPEED within 0..100 m/s (e.g. 5@270, a west "
                             f"wind), got {text!r}", field="--wind", value=text) from None
    return speed, from_deg % 360.0


class _DefaultsOnce(argparse.HelpFormatter):
    """Each option's default, once: added where its help does not say it already and there is
    one to say (not None, False or an empty list: "default: None" tells nothing)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if ("default" in text or d is None or d is False or d == [] or d is argparse.SUPPRESS
                or action.option_strings == [] or isinstance(action, argparse._HelpAction)):
            return text
        return text + " (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    """The ``vehicle-sim`` argument parser."""
    p = argparse.ArgumentParser(prog="vehicle-sim", description=__doc__.split("\n\n")[0],
                                formatter_class=_DefaultsOnce)
    p.add_argument("--count", type=_integer(1, 65535), default=1, help="number of vehicles")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot",
                   help="the autopilot each vehicle behaves as (ArduCopter or PX4)")
    p.add_argument("--host", default="127.0.0.1", help="address the vehicle sockets bind")
    p.add_argument("--base-port", type=_integer(0, 65535), default=14560,
                   help="vehicle i binds BASE_PORT+i (0: free ports)")
    p.add_argument("--sysid-base", type=_integer(1, 255), default=1, help="system id of vehicle 0 (wraps after 255)")
    p.add_argument("--gcs", type=_addr, default=None, metavar="HOST:PORT",
                   help="also push every vehicle's stream to this address")
    p.add_argument("--home", default=",".join(str(v) for v in DEFAULT_HOME), metavar="LAT,LON,ALT",
                   help="origin of the grid of homes [deg, deg, m AMSL]")
    p.add_argument("--spacing", type=_real(0.0, 1e5), default=5.0, metavar="M", help="grid spacing of the homes")
    p.add_argument("--homes-file", default=None, metavar="FILE",
                   help="one home per vehicle: JSON list or CSV lines lat,lon,alt")
    p.add_argument("--speedup", type=_real(0.01, 1000.0), default=1.0, help="sim seconds per wall second")
    p.add_argument("--physics-rate", type=_real(1.0, 10000.0), default=100.0, help="physics rate [Hz]")
    p.add_argument("--ekf-delay", type=_SECONDS, default=3.0, metavar="S",
                   help="sim seconds until the EKF has a position (arming allowed)")
    p.add_argument("--boot-time", type=_SECONDS, default=1.0, metavar="S",
                   help="sim seconds until 'ArduPilot Ready'")
    p.add_argument("--boot-text", action="store_true", help="send plain boot text before MAVLink")
    p.add_argument("--max-accel", type=_real(0.0, 1e3, lo_open=True), default=None,
                   help="airframe acceleration limit [m/s^2] (default: the flavour's fitted airframe)")
    p.add_argument("--max-speed", type=_real(0.0, 1e3, lo_open=True), default=None, help="airframe speed limit [m/s]")
    p.add_argument("--accel-lag", type=_real(0.0, 100.0), default=None, help="airframe acceleration lag [s]")
    p.add_argument("--drag", type=_real(0.0, 100.0), default=None, help="airframe linear air drag [1/s]")
    p.add_argument("--wind", default="0", metavar="SPEED[@FROM_DEG]",
                   help="steady wind [m/s] blowing from FROM_DEG (clockwise from north, default 0), "
                        "as ArduPilot SITL's SIM_WIND_SPD / SIM_WIND_DIR; it acts through the airframe's air drag")
    p.add_argument("--turbulence", type=_real(0.0, 100.0), default=0.0, metavar="MPS",
                   help="turbulence intensity [m/s], as SITL's SIM_WIND_TURB")
    p.add_argument("--wind-accel", default="0,0,0", metavar="AN,AE,AD",
                   help="a constant disturbance acceleration [m/s^2; NED] (tests: a bias no wind explains)")
    p.add_argument("--gust", type=_STD, default=0.0, help="white gust acceleration std [m/s^2]")
    p.add_argument("--pos-noise", type=_STD, default=0.0, help="reported position noise std [m]")
    p.add_argument("--vel-noise", type=_STD, default=0.0, help="reported velocity noise std [m/s]")
    p.add_argument("--vel-bias", default=None, metavar="STD[:TAU]",
                   help="reported velocity's wandering bias against the position [m/s, s] "
                        "(default: the flavour's, PX4 0.2:5, ArduPilot 0)")
    p.add_argument("--loss", type=_per_vehicle("P", 0.0, 1.0), action="append", default=[], metavar="[IDX=]P",
                   help="packet loss probability, fleet-wide or for vehicle IDX (repeatable)")
    p.add_argument("--latency", type=_per_vehicle("S", 0.0, 3600.0), action="append", default=[], metavar="[IDX=]S",
                   help="added latency [sim s], fleet-wide or for vehicle IDX (repeatable)")
    p.add_argument("--silent", type=_silent, action="append", default=[], metavar="IDX@T[:D]",
                   help="vehicle IDX (or 'all') goes silent at sim time T for D s (repeatable)")
    p.add_argument("--no-position", type=_no_position, action="append", default=[], metavar="IDX[@T]",
                   help="vehicle IDX's EKF gets no position (as without GPS) until sim time T, default never: "
                        "no LOCAL_POSITION_NED, no home, \"PreArm: Need Position Estimate\" (repeatable)")
    p.add_argument("--batt-voltage", type=_batt_voltage, action="append", default=[], metavar="IDX@T=VOLTS",
                   help="vehicle IDX's pack reads VOLTS from sim time T (as SITL's SIM_BATT_VOLTAGE; repeatable)")
    p.add_argument("--seed", type=_integer(0), default=None, help="seed of noise, loss and phases")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="start every vehicle with MAVLink 2 signing on, keyed from this gcs-swarm "
                        "key file (by system id; mode 0600; see gcs-swarm keys generate)")
    p.add_argument("--status-interval", type=_real(0.0, 86400.0), default=5.0, metavar="S",
                   help="status line on stderr every S wall seconds (0: never)")
    return p


def _batt_voltage(text: str) -> tuple[int | None, float, float]:
    """``IDX@T=VOLTS`` (IDX may be ``all``): the pack reads VOLTS from sim time T [s]."""
    try:
        who, _, volts = text.partition("=")
        idx, _, start = who.partition("@")
        out = (None if idx == "all" else int(idx)), float(start), float(volts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected IDX@T=VOLTS, got {text!r}") from None
    if (out[0] is not None and out[0] < 0) or not (math.isfinite(out[1]) and out[1] >= 0) \
            or not (math.isfinite(out[2]) and 0 <= out[2] <= 100):
        raise argparse.ArgumentTypeError(f"expected IDX >= 0, T >= 0 s and VOLTS within 0..100, got {text!r}")
    return out


def _fleet_from_args(a: argparse.Namespace) -> SimFleet:
    try:
        push = tuple(float(v) for v in a.wind_accel.split(","))
        if len(push) != 3 or not all(math.isfinite(v) and abs(v) <= 1e3 for v in push):
            raise ValueError
    except ValueError:
        raise SimConfigError(f"expected AN,AE,AD (finite, within +-1000 m/s^2), got {a.wind_accel!r}",
                             field="--wind-accel", value=a.wind_accel) from None
    speed, from_deg = parse_wind(a.wind)
    homes = load_homes(a.homes_file, a.count) if a.homes_file else None
    keys = None
    if a.signing_key is not None:
        try:
            keys = load_keys(a.signing_key)
        except KeyFileError as e:
            raise SimConfigError(str(e), field="--signing-key") from None
    bias: tuple[float | None, float | None] = (None, None)
    if a.vel_bias is not None:
        try:
            std_s, _, tau_s = a.vel_bias.partition(":")
            bias = (float(std_s), float(tau_s) if tau_s else 5.0)
            if not (0 <= bias[0] <= 1e3 and 0 < bias[1] <= 1e6):
                raise ValueError
        except ValueError:
            raise SimConfigError(f"expected STD[:TAU] with STD within [0, 1000] m/s and TAU within (0, 1e6] s, got {a.vel_bias!r}",
                                 field="--vel-bias", value=a.vel_bias) from None
    try:
        base = AIRFRAMES[a.autopilot]
        limits = VehicleLimits(
            base.max_accel_mps2 if a.max_accel is None else a.max_accel,
            base.max_speed_mps if a.max_speed is None else a.max_speed,
            base.accel_lag_s if a.accel_lag is None else a.accel_lag,
            base.drag_per_s if a.drag is None else a.drag,
            base.quadratic_drag_per_m)
    except ValueError as e:
        raise SimConfigError(str(e), field="--max-accel/--max-speed/--accel-lag/--drag") from None
    fleet = SimFleet(
        a.count, autopilot=a.autopilot, host=a.host, base_port=a.base_port, sysid_base=a.sysid_base,
        homes=homes, home=parse_home(a.home), spacing_m=a.spacing, speedup=a.speedup,
        physics_rate_hz=a.physics_rate, limits=limits,
        disturbance=Disturbance(wind_speed_mps=speed, wind_from_deg=from_deg, turbulence_mps=a.turbulence,
                                wind_accel_ned_mps2=push, gust_std_mps2=a.gust, seed=a.seed), pos_noise_m=a.pos_noise,
        vel_noise_mps=a.vel_noise, ekf_delay_s=a.ekf_delay, boot_s=a.boot_time,
        vel_bias_mps=bias[0], vel_bias_tau_s=bias[1],
        boot_text=a.boot_text, gcs=a.gcs, seed=a.seed,
        status_interval_s=a.status_interval or None, signing_keys=keys)
    try:
        for idx, p in a.loss:
            flag = "--loss"
            fleet.set_loss(p, idx)
        for idx, s in a.latency:
            flag = "--latency"
            fleet.set_latency(s, idx)
        for idx, start, dur in a.silent:
            flag = "--silent"
            fleet.silence(idx, at_s=start, duration_s=dur)
        for idx, until in a.no_position:
            flag = "--no-position"
            fleet.delay_ekf(idx, until_s=until)
        for idx, start, volts in a.batt_voltage:
            flag = "--batt-voltage"
            fleet.set_battery_voltage(volts, idx, at_s=start)
    except SimConfigError as e:  # a vehicle index beyond the fleet: name the option
        raise SimConfigError(str(e), field=flag, value=e.value) from None
    return fleet


async def _run(fleet: SimFleet) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with fleet:
        print(json.dumps({
            "event": "ready", "autopilot": fleet.flavour.name, "speedup": fleet.clock.speedup,
            "endpoints": [{"index": i, "host": e.host, "port": e.port, "sysid": e.sysid}
                          for i, e in enumerate(fleet.endpoints)]}), flush=True)
        await stop.wait()
    print(fleet.stats.line(), file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``vehicle-sim``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        fleet = _fleet_from_args(args)
        asyncio.run(_run(fleet))
    except SimConfigError as e:
        print(f"vehicle-sim: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
