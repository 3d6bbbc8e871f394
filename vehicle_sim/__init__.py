"""vehicle_sim: a lightweight SITL-style fleet of MAVLink vehicles (ArduCopter or PX4 flavour).

``SimFleet`` hosts N vehicles in one process, each on its own UDP port with its own system id,
behaving to a ground station like separate ArduCopter or PX4 SITL instances. The protocol side
of a vehicle (:class:`Autopilot`) is sans-IO; the physics is the project's one dynamics model
(:class:`PointMassModel`), stepped for the whole fleet at once.
"""

from .autopilot import Autopilot, AutopilotConfig
from .clock import SimClock
from .codec import BadInputCounters, PeerParser
from .dynamics import Disturbance, PointMassModel, VehicleLimits, saturate_norm
from .engine import FleetEngine
from .errors import SimConfigError, SimError
from .faults import Channel, DelayChannel, FaultChain, FunctionChannel, LossyChannel, SilenceChannel
from .fleet import FleetStats, SimFleet, SimFleetThread, VehicleEndpoint, VehicleStatus
from .homes import DEFAULT_HOME, grid_homes, load_homes, parse_home
from .modes import ARDUCOPTER, FLAVOURS, PX4, Behaviour, Flavour, ModeSpec, flavour_named
from .poscontrol import ArduCopterParams, ArduCopterPosControl, PX4Params, PX4PosControl
from .state import FleetState

__version__ = "0.1.0"

__all__ = [
    "ARDUCOPTER",
    "DEFAULT_HOME",
    "FLAVOURS",
    "PX4",
    "ArduCopterParams",
    "ArduCopterPosControl",
    "Autopilot",
    "AutopilotConfig",
    "BadInputCounters",
    "Behaviour",
    "Channel",
    "DelayChannel",
    "Disturbance",
    "FaultChain",
    "Flavour",
    "FleetEngine",
    "FleetState",
    "FleetStats",
    "FunctionChannel",
    "LossyChannel",
    "ModeSpec",
    "PX4Params",
    "PX4PosControl",
    "PeerParser",
    "PointMassModel",
    "SilenceChannel",
    "SimClock",
    "SimConfigError",
    "SimError",
    "SimFleet",
    "SimFleetThread",
    "VehicleEndpoint",
    "VehicleLimits",
    "VehicleStatus",
    "__version__",
    "flavour_named",
    "grid_homes",
    "load_homes",
    "parse_home",
    "saturate_norm",
]
