"""``gcs-swarm fly --preflight``: the readiness board of a fleet on the ground, reported, nothing flown.

:func:`preflight_board` connects, discovers the mission's vehicles, requests their telemetry
and the board's streams (:mod:`gcs_swarm.live.readying`), waits until every vehicle is ready
or ``FlyOptions.readiness_timeout_s`` has passed, and returns the board with each vehicle's
distance to its slot of the launch grid (the grid laid over the fleet as ``fly`` lays it, when
every vehicle has a position). Nothing is armed and no parameter is written.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import CommandError, FlightError
from ..flight.goto import launch_assignment
from ..link import FleetLink, Link
from ..mission import Mission
from .options import FlyOptions
from .readiness import ReadinessBoard
from .readying import await_ready, read_board, request_readiness
from .startup import request_telemetry

__all__ = ["EXIT_NOT_READY", "preflight_board"]

#: Exit status of ``fly --preflight`` when a vehicle is not ready (the board names each and why).
EXIT_NOT_READY = 5


async def preflight_board(mission: Mission, connect: str | Sequence[str | Link], options: FlyOptions, *,
                          message: Callable[[str], None] = print, **fleet_kwargs: Any) -> ReadinessBoard:
    """The readiness board of the fleet ``connect`` reaches (see the module).

    Raises
    ------
    FlightError
        Discovery found another number of vehicles than the mission has uavs.
    """
    n = mission.layout.size
    expected: Any = list(options.sysids) if options.sysids is not None else n
    fleet_kwargs.setdefault("command_attempts", 5)
    async with FleetLink.connect(connect, expected=expected, **fleet_kwargs) as fleet:
        vehicles = await fleet.discover(timeout_s=options.discover_timeout_s)
        if len(vehicles) != n:
            raise FlightError(f"mission {mission.name} needs {n} vehicles, discovery found {len(vehicles)}: "
                              f"{', '.join(v.name for v in vehicles[:20])}")
        try:
            await request_telemetry(fleet, options.rate_hz, message=message)
        except CommandError as exc:  # the board names what is missing
            message(f"gcs-swarm: {exc}")
        await request_readiness(vehicles, message=message)
        await await_ready(fleet, vehicles, timeout_s=options.readiness_timeout_s, message=message)
        return read_board(fleet, vehicles, to_slot_m=_to_slot_m(fleet, mission, options))


def _to_slot_m(fleet: FleetLink, mission: Mission, options: FlyOptions) -> np.ndarray:
    """Per vehicle (discovery order), its horizontal distance [m] to the launch slot ``fly`` would
    give it; NaN for all while a vehicle has no position (the grid is laid over the whole fleet)."""
    pos = fleet.state().pos_ned_m[:, :2]
    n = len(pos)
    if not np.isfinite(pos).all():
        return np.full(n, math.nan)
    order, origin_ne = launch_assignment(pos, mission.start_ned_m[:, :2], keep_order=options.sysids is not None)
    out = np.empty(n)
    for uav, k in enumerate(np.asarray(order).tolist()):
        out[k] = float(np.linalg.norm(pos[k] - origin_ne - mission.start_ned_m[uav, :2]))
    return out
