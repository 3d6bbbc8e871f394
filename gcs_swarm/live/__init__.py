"""The live ground station: fly a mission over MAVLink, end to end.

:class:`MissionRunner` is the fly loop (discover, telemetry, take-off, form-up, the controller at
the control rate in fleet time, faults, landing, the flight log); :func:`fly_demo` runs it against
a ``vehicle-sim`` child process spawned at the mission's launch grid. The pure parts are
:class:`ControlPolicy` (what the controller does, shared with the offline flight) and
:class:`LoopPolicy` (the live step: who is flown and sent what), :class:`HealthTracker` (who is
flown), :class:`FleetTime` / :class:`MissionClock` (mission time from the vehicles' clocks),
:func:`goto_accel` (form-up and hold), :data:`TRANSITIONS` (the runner's phases) and
:func:`format_status`. The runner's own clock is injected (:class:`Clock`).
"""

from .clock import Clock, LoopClock, ManualClock
from .demo import DEMO_HOME, SimProcess, fly_demo, launch_homes, write_homes_file
from .formup import goto_accel, settled
from .health import HealthEvent, HealthTracker, VehicleCondition
from .phases import TRANSITIONS, Phase, PhaseError
from .policy import ControlPolicy, LoopCommand, LoopPolicy
from .runner import FlyOptions, LiveEvent, LiveSnapshot, LoopStats, MissionRunner
from .status import StatusPrinter, format_status, group_errors, min_separation
from .timing import FleetTime, MissionClock

__all__ = [
    "DEMO_HOME",
    "TRANSITIONS",
    "Clock",
    "ControlPolicy",
    "FleetTime",
    "FlyOptions",
    "HealthEvent",
    "HealthTracker",
    "LiveEvent",
    "LiveSnapshot",
    "LoopClock",
    "LoopCommand",
    "LoopPolicy",
    "LoopStats",
    "ManualClock",
    "MissionClock",
    "MissionRunner",
    "Phase",
    "PhaseError",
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
