"""The live ground station: fly a mission over MAVLink, end to end.

:class:`MissionRunner` is the fly loop (discover, telemetry, take-off, form-up, the controller at
the control rate in fleet time, faults, landing, the flight log); :func:`fly_demo` runs it against
a ``vehicle-sim`` child process spawned at the mission's launch grid. The pure parts are
in :mod:`gcs_swarm.flight` (the flight kernel every flight steps, live and in memory, and what
it is made of); here :data:`TRANSITIONS` (the runner's phases) and :func:`format_status`. The runner's own clock is injected (:class:`Clock`).
"""

from ..clock import Clock, LoopClock, ManualClock
from ..flight import LiveEvent
from .demo import DEMO_HOME, SimProcess, fly_demo, launch_homes, write_homes_file
from .events import EventBus, EventQueue
from .loop_stats import LiveSnapshot, LoopStats
from .options import FlyOptions
from .phases import TRANSITIONS, Phase, PhaseError
from .runner import MissionRunner
from .status import StatusPrinter, format_status, group_errors, min_separation

__all__ = [
    "DEMO_HOME",
    "TRANSITIONS",
    "Clock",
    "EventBus",
    "EventQueue",
    "FlyOptions",
    "LiveEvent",
    "LiveSnapshot",
    "LoopClock",
    "LoopStats",
    "ManualClock",
    "MissionRunner",
    "Phase",
    "PhaseError",
    "SimProcess",
    "StatusPrinter",
    "fly_demo",
    "format_status",
    "group_errors",
    "launch_homes",
    "min_separation",
    "write_homes_file",
]
