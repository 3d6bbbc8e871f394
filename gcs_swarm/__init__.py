"""gcs_swarm: a ground station that flies large UAV swarms in formation over MAVLink."""

from .errors import (
    CommandError,
    ControllerError,
    DiscoveryError,
    GcsSwarmError,
    InfeasibleStageError,
    LinkError,
    MissionError,
)
from .swarm import ControlOutput, Role, SwarmLayout

__version__ = "0.1.0"

__all__ = [
    "CommandError",
    "ControlOutput",
    "ControllerError",
    "DiscoveryError",
    "GcsSwarmError",
    "InfeasibleStageError",
    "LinkError",
    "MissionError",
    "Role",
    "SwarmLayout",
    "__version__",
]
