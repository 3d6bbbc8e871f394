"""The ground station's MAVLink link layer.

Sans-IO protocol (bytes in -> events, commands -> bytes, ``now_s`` passed in):
:class:`VehicleSession` per vehicle, :class:`Demux` for shared links, :class:`CommandTracker`,
:class:`AccelSetpointBatch` (the fleet's setpoints in one NumPy pass), :class:`VehicleClock`
and :class:`CommonFrame`. Thin asyncio transports behind :class:`Link`, and the
:class:`FleetLink` facade the fly loop uses.
"""

from .clock import VehicleClock
from .codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, CodecStats, PeerCodec, make_codec
from .commands import CommandTracker, PendingCommand, command_name, result_name
from .demux import Demux, LinkStats
from .discovery import check_discovery, discovery_complete
from .endpoints import Endpoint, parse_endpoint, parse_endpoints
from .events import (
    AutopilotVersion,
    CommandAck,
    CommandFinished,
    DuplicateSystem,
    Event,
    GlobalPosition,
    GpsGlobalOrigin,
    Heartbeat,
    HomePosition,
    LocalPosition,
    StatusText,
    SystemTime,
    Timesync,
    UnknownSystem,
    VehicleRebooted,
)
from .fleet import FleetLink, FleetState, FleetVehicle
from .frames import CommonFrame, ned_rotation
from .modes import (
    ARDUCOPTER_MODES,
    PX4_MODES,
    AutopilotKind,
    ModeSpec,
    autopilot_kind,
    decode_mode,
    encode_mode,
)
from .session import VehicleSession, gcs_heartbeat
from .setpoint import (
    MAV_FRAME_LOCAL_NED,
    TYPE_MASK_ACCEL_ONLY,
    TYPE_MASK_VEL_ACCEL,
    AccelSetpointBatch,
    crc_mcrf4xx,
    encode_accel_setpoint,
)
from .tlog import TlogWriter, TrafficMirror
from .transports import Link, LossyLink, SerialLink, TcpLink, UdpInLink, UdpLink, open_link

__all__ = [
    "ARDUCOPTER_MODES",
    "GCS_COMPONENT_ID",
    "GCS_SYSTEM_ID",
    "MAV_FRAME_LOCAL_NED",
    "PX4_MODES",
    "TYPE_MASK_ACCEL_ONLY",
    "TYPE_MASK_VEL_ACCEL",
    "AccelSetpointBatch",
    "AutopilotKind",
    "AutopilotVersion",
    "CodecStats",
    "CommandAck",
    "CommandFinished",
    "CommandTracker",
    "CommonFrame",
    "Demux",
    "DuplicateSystem",
    "Endpoint",
    "Event",
    "FleetLink",
    "FleetState",
    "FleetVehicle",
    "GlobalPosition",
    "GpsGlobalOrigin",
    "Heartbeat",
    "HomePosition",
    "Link",
    "LinkStats",
    "LocalPosition",
    "LossyLink",
    "ModeSpec",
    "PeerCodec",
    "PendingCommand",
    "SerialLink",
    "StatusText",
    "SystemTime",
    "TcpLink",
    "Timesync",
    "TlogWriter",
    "TrafficMirror",
    "UdpInLink",
    "UdpLink",
    "UnknownSystem",
    "VehicleClock",
    "VehicleRebooted",
    "VehicleSession",
    "autopilot_kind",
    "check_discovery",
    "command_name",
    "crc_mcrf4xx",
    "decode_mode",
    "discovery_complete",
    "encode_accel_setpoint",
    "encode_mode",
    "gcs_heartbeat",
    "make_codec",
    "ned_rotation",
    "open_link",
    "parse_endpoint",
    "parse_endpoints",
    "result_name",
]
