"""gcs_swarm: a ground station that flies large UAV swarms in formation over MAVLink."""

from .errors import (
    CommandError,
    ControllerError,
    DiscoveryError,
    EndpointError,
    FlightLogError,
    GcsSwarmError,
    InfeasibleStageError,
    LinkError,
    MissionError,
    ModeError,
    ParamError,
)
from .flightlog import FlightRecorder, read_flight, read_plan, summarize
from .swarm import ControlOutput, Role, SwarmLayout

__version__ = "0.1.0"

__all__ = [
    "CommandError",
    "ControlOutput",
    "ControllerError",
    "DiscoveryError",
    "EndpointError",
    "FlightLogError",
    "FlightRecorder",
    "GcsSwarmError",
    "InfeasibleStageError",
    "LinkError",
    "MissionError",
    "ModeError",
    "ParamError",
    "Role",
    "SwarmLayout",
    "__version__",
    "read_flight",
    "read_plan",
    "summarize",
]
