"""The flight: what one step of the ground station decides, and the in-memory flight around it.

One kernel for every flight (issue 20: "no second copy of the loop"):
:class:`FlightKernel` is the per-tick decision (telemetry in, setpoints out) that the live
runner (:class:`gcs_swarm.live.MissionRunner`, over MAVLink) and the in-memory flight
(``gcs-swarm simulate``, ``gcs-swarm check``) both step. Around it, all pure:
:class:`ControlPolicy` (what the controller does by phase), :class:`HealthTracker` (who is
flown), :class:`FollowMonitor` (who cannot follow), :class:`ConsistentVelocity` (PX4's
velocity made consistent with its position), :class:`MissionClock` / :class:`FleetTime`
(mission time from the vehicles' clocks) and :func:`goto_accel` (form-up and hold).
"""

from .estimate import ConsistentVelocity
from .following import FollowEvent, FollowMonitor
from .goto import goto_accel, launch_assignment, settled
from .health import HealthEvent, HealthTracker, VehicleCondition
from .kernel import KEEPALIVE_PERIODS, FlightKernel, LoopCommand
from .policy import FORMUP_SPEED_MPS, ControlPolicy, LiveEvent
from .timing import FleetTime, MissionClock

__all__ = [
    "FORMUP_SPEED_MPS",
    "KEEPALIVE_PERIODS",
    "ConsistentVelocity",
    "ControlPolicy",
    "FleetTime",
    "FlightKernel",
    "FollowEvent",
    "FollowMonitor",
    "HealthEvent",
    "HealthTracker",
    "LiveEvent",
    "LoopCommand",
    "MissionClock",
    "VehicleCondition",
    "goto_accel",
    "launch_assignment",
    "settled",
]
