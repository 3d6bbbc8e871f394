"""Flight logs: what a flight did, written the same way offline and live.

A flight log is a directory of three files (the format is documented in the README section
"Flight log format"):

``flight.csv``
    One row per uav per control tick: time, identity, state in the swarm's common local NED frame
    [m, m/s], the commanded acceleration [m/s^2], the tracking error [m] and the stage in force.
``plan.json``
    The controller's plan (:meth:`gcs_swarm.control.SwarmController.plan`, written as is): limits,
    obstacles and, per stage, its deadline and every uav's target relative to the swarm leader.
``summary.json``
    Numbers computed from the two files above alone (:func:`summarize`): the worst error at each
    stage deadline, the closest approach between uavs and to obstacles, and whether the
    acceleration and speed limits were reached; a live flight adds its ``live`` section.

The package, one job per module:

:mod:`.format`
    The file names, the columns, and the one JSON writer (atomic, always valid JSON: NaN and
    infinities are written as null).
:mod:`.recorder`
    :class:`FlightRecorder` writes a log; its :meth:`~FlightRecorder.close` is the one writer of
    summary.json (a live flight passes its own figures as ``extra``).
:mod:`.reader`
    :func:`read_flight` / :func:`read_plan` read a log back with errors that name the file, line
    and column; :func:`flight_grid` reshapes the rows into ``(ticks, uavs)`` arrays.
:mod:`.analysis`
    :func:`summarize` and :func:`summarize_grid`, obstacle clearance on the controller's own
    geometry (:class:`gcs_swarm.control.ObstacleSet`).
:mod:`.report`
    :func:`format_summary`, the lines ``gcs-swarm simulate`` prints.
"""

from .analysis import obstacle_clearance_m, stage_deadline_ticks, summarize, summarize_grid
from .format import (
    COLUMNS,
    FLIGHT_CSV,
    NO_STAGE,
    PLAN_JSON,
    SUMMARY_JSON,
    write_json,
    write_summary,
)
from .reader import FlightGrid, flight_grid, read_flight, read_plan
from .recorder import FlightRecorder
from .report import format_summary

__all__ = [
    "COLUMNS",
    "FLIGHT_CSV",
    "NO_STAGE",
    "PLAN_JSON",
    "SUMMARY_JSON",
    "FlightGrid",
    "FlightRecorder",
    "flight_grid",
    "format_summary",
    "obstacle_clearance_m",
    "read_flight",
    "read_plan",
    "stage_deadline_ticks",
    "summarize",
    "summarize_grid",
    "write_json",
    "write_summary",
]
