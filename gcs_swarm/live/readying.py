"""The readiness board of a live fleet: its streams requested, the board read, take-off held for it.

:func:`request_readiness` asks every vehicle for what the board judges (SET_MESSAGE_INTERVAL,
as :func:`~gcs_swarm.live.startup.request_telemetry` asks for the controller's telemetry):
SYS_STATUS, GPS_RAW_INT and the autopilot's estimator message (its profile's:
EKF_STATUS_REPORT or ESTIMATOR_STATUS) at :data:`READINESS_RATE_HZ`, HOME_POSITION at
:data:`HOME_RATE_HZ`. A lost or refused request is only noted: the board then says the report
is missing, which names the vehicle. :func:`read_board` judges what arrived
(:mod:`gcs_swarm.live.readiness`); :func:`await_ready` waits until every vehicle is ready or
the time is up, telling the operator each change of the board's line.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..autopilots import ARDUCOPTER, PROFILES, ReadinessFacts
from ..link import FleetLink, FleetVehicle
from ..link.codec import mavlink2
from ..link.commands import PendingCommand
from .readiness import DEFAULT_LIMITS, ReadinessBoard, ReadinessLimits, judge_vehicle

__all__ = ["HOME_RATE_HZ", "READINESS_RATE_HZ", "await_ready", "read_board", "request_readiness"]

#: SYS_STATUS, GPS_RAW_INT and the estimator's report [Hz] (ArduPilot's SR*_EXT_STAT default is 2)
READINESS_RATE_HZ = 2.0
#: HOME_POSITION [Hz]
HOME_RATE_HZ = 0.5
_POLL_S = 0.2


def _facts(v: FleetVehicle) -> ReadinessFacts:
    return PROFILES.get(v.session.autopilot, ARDUCOPTER).readiness  # type: ignore[arg-type]


async def request_readiness(vehicles: Sequence[FleetVehicle], *, message: Callable[[str], None] = print) -> None:
    """Ask every vehicle for the board's streams (see the module); a failure is only noted."""
    async def one(v: FleetVehicle, msg_id: int, rate: float) -> None:
        def ask(t: float) -> PendingCommand:
            return v.session.set_message_interval(msg_id, rate, t)
        fin = await v.command(ask, check=False)
        if not fin.ok:
            name = mavlink2.mavlink_map[msg_id].msgname if msg_id in mavlink2.mavlink_map else str(msg_id)
            message(f"gcs-swarm: {v.name}: {name} at {rate:g} Hz: {fin.result} (the readiness board may miss it)")

    # every request at once (a lossy link retries each on its own, not one after another)
    await asyncio.gather(*(one(v, msg_id, rate) for v in vehicles for msg_id, rate in (
        (mavlink2.MAVLINK_MSG_ID_SYS_STATUS, READINESS_RATE_HZ),
        (mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, READINESS_RATE_HZ),
        (_facts(v).estimator_message_id, READINESS_RATE_HZ),
        (mavlink2.MAVLINK_MSG_ID_HOME_POSITION, HOME_RATE_HZ))))


def read_board(fleet: FleetLink, vehicles: Sequence[FleetVehicle], *, to_slot_m: ArrayLike | None = None,
               limits: ReadinessLimits = DEFAULT_LIMITS) -> ReadinessBoard:
    """The board now: each vehicle judged on what it reported (``to_slot_m`` [m], per vehicle,
    its horizontal distance to its launch slot, NaN where not known)."""
    now = fleet.now()
    slots = np.full(len(vehicles), math.nan) if to_slot_m is None else np.asarray(to_slot_m, dtype=np.float64)
    return ReadinessBoard(tuple(
        judge_vehicle(v.name, v.session.readiness, _facts(v), home_set=v.session.home is not None, now_s=now,
                      to_slot_m=float(slots[i]), limits=limits)
        for i, v in enumerate(vehicles)))


async def await_ready(fleet: FleetLink, vehicles: Sequence[FleetVehicle], *, timeout_s: float,
                      limits: ReadinessLimits = DEFAULT_LIMITS,
                      message: Callable[[str], None] = print, quiet_s: float = 1.0,
                      on_change: Callable[[ReadinessBoard], None] | None = None) -> ReadinessBoard:
    """Wait until the board is all ready or ``timeout_s`` [s, ground-station time] passed; the
    board's line is told each time it changes (not in the first ``quiet_s``, while the first
    reports arrive), and the board given to ``on_change``. Returns the last board (not all ready on a timeout: the caller names who
    and why)."""
    start = fleet.now()
    said = ""
    while True:
        board = read_board(fleet, vehicles, limits=limits)
        elapsed = fleet.now() - start
        done = board.ready or elapsed >= timeout_s
        if (done or elapsed >= quiet_s) and board.line != said:
            said = board.line
            message(f"gcs-swarm: readiness: {said}")
            if on_change is not None:
                on_change(board)
        if done:
            return board
        await asyncio.sleep(_POLL_S)
