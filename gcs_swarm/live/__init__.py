"""The live ground station: fly a mission over MAVLink, end to end.

:class:`MissionRunner` is the fly loop (discover, telemetry, take-off, form-up, the controller at
the control rate in fleet time, faults, landing, the flight log); :func:`fly_demo` runs it against
a ``vehicle-sim`` child process spawned at the mission's launch grid. The pure parts are
:class:`HealthTracker` (who is flown), :class:`FleetTime` / :class:`MissionClock` (mission time
from the vehicles' clocks), :func:`goto_accel` (form-up and hold) and :func:`format_status`.
"""

from .demo import DEMO_HOME, SimProcess, fly_demo, launch_homes, write_homes_file
from .formup import goto_accel, settled
from .health import HealthEvent, HealthTracker, VehicleCondition
from .runner import FlyOptions, LiveEvent, LiveSnapshot, LoopStats, MissionRunner
from .status import StatusPrinter, format_status, group_errors, min_separation
from .timing import FleetTime, MissionClock

__all__ = [
    "DEMO_HOME",
    "FleetTime",
    "FlyOptions",
    "HealthEvent",
    "HealthTracker",
    "LiveEvent",
    "LiveSnapshot",
    "LoopStats",
    "MissionClock",
    "MissionRunner",
    "SimProcess",
    "StatusPrinter",
    "VehicleCondition",
    "fly_demo",
    "format_status",
    "goto_accel",
    "group_errors",
    "launch_homes",
    "min_separation",
    "settled",
    "write_homes_file",
]
