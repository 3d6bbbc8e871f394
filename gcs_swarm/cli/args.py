"""The command line's argument types and the helpers every subcommand shares.

The ``type=`` functions turn a flag's text into a value or an
:class:`argparse.ArgumentTypeError` naming the bad value (a NaN, inf or absurd value would hang a
flight or end in a traceback far from the flag); :func:`_load` reads a mission and prints its
warnings, :func:`_verdict` prints a flight's verdict line, and :class:`UsageError` is the error of
options that do not fit together (exit status 2).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import GcsSwarmError
from ..verdict import EXIT_NOT_CONFIRMED, EXIT_VERDICT_FAILED

EXIT_CODES_HELP = (
    "exit status: 0 the flight ended and its verdict passed (every deadline met within its "
    "tolerance, the safety radius and obstacle distances held); 1 an error (bad or refused mission, "
    f"link or vehicle failure); 2 bad usage; {EXIT_VERDICT_FAILED} the flight ended but its verdict "
    "failed (the verdict line names the worst stage, uav and figure); "
    f"{EXIT_NOT_CONFIRMED} a vehicle was not confirmed landed and disarmed (or holding) by the landing "
    "deadline (the last line names each); 5 (--preflight) a vehicle is not ready (the last line names "
    "each and why); 130 interrupted")


def _load(path: str) -> Any:
    """Load a mission; print the feasibility check's near misses (warnings) to stderr."""
    from ..mission import load_mission

    mission = load_mission(Path(path))
    for w in mission.warnings:
        print(f"gcs-swarm: warning: {mission.path}: {w}", file=sys.stderr)
    return mission


def _verdict(summary: Any) -> int:
    """Print the verdict line of a flight's summary; the exit status it gives."""
    from ..verdict import flight_verdict

    if summary is None:
        print("verdict: none (no flight log: pass --log DIR to get one)")
        return 0
    v = flight_verdict(summary)
    print(v.line)
    return v.exit_code


# -- argument types ----------------------------------------------------------------------------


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
    from ..flight.plants import PLANTS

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
    from ..dynamics import Disturbance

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
    from ..live.failsafe import check_gcs_loss

    value = _positive_float(text)
    try:
        check_gcs_loss("land", value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value



class UsageError(GcsSwarmError, ValueError):
    """Options that are each valid but do not fit together (exit status 2, as argparse's)."""
