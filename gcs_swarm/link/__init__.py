"""The ground station's MAVLink link layer: what a user of it calls.

:class:`FleetLink` flies a fleet over one or more links (:func:`open_link` or the transports
:class:`UdpLink`, :class:`UdpInLink`, :class:`TcpLink`, :class:`SerialLink`, with
:class:`LossyLink` to add loss and latency); :func:`parse_endpoints` reads ``udp://...`` strings;
:class:`GateLimits` says what a vehicle's position may move between two samples (the
:class:`PositionGate` every LOCAL_POSITION_NED passes: none older than the newest, none out of reach);
:class:`TlogWriter` keeps the traffic, :class:`MavlinkOutputs` shows it to other ground stations
(``--out``, :func:`parse_output`); :class:`LinkAnomalies` counts what
was refused (bad frames, duplicates, intruders, late samples, evicted stray peers). Under it, the sans-IO
:class:`VehicleSession` (bytes in -> the events below, commands -> bytes, ``now_s`` passed in).

The pieces behind them are imported from their modules, each one job. Bytes in, one intake,
signed or not: :mod:`.codec` (bytes -> frames, per peer), :mod:`.demux` (frames -> the
sessions), :mod:`.intake` (the fleet's datagrams -> sessions, :mod:`.table`, events), with
:mod:`.protocol` the sans-IO whole; one vehicle: :mod:`.session` (bytes in -> events),
:mod:`.outbox` (commands -> bytes, retries), :mod:`.clock`, :mod:`.ordering`, :mod:`.params`,
:mod:`.modes`; the asyncio side: :mod:`.pump`, :mod:`.heartbeats`, :mod:`.setpoint_stream`,
:mod:`.vehicle` and :mod:`.fleet` (the facade); the links: :mod:`.interface`, :mod:`.udp`,
:mod:`.stream`, :mod:`.lossy`, :mod:`.transports`. MAVLink framing, signing and the setpoint
encoder are :mod:`gcs_swarm.wire`.
"""

from .anomalies import LinkAnomalies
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
from .fleet import FleetLink, FleetTelemetry
from .modes import AutopilotKind
from .ordering import GateLimits, PositionGate
from .output_spec import OutputSpec, parse_output
from .outputs import MavlinkOutput, MavlinkOutputs
from .session import VehicleSession
from .tlog import TlogWriter
from .transports import Link, LossyLink, SerialLink, TcpLink, UdpInLink, UdpLink, open_link
from .vehicle import FleetVehicle

__all__ = [
    "AutopilotKind",
    "AutopilotVersion",
    "CommandAck",
    "CommandFinished",
    "DuplicateSystem",
    "Endpoint",
    "Event",
    "FleetLink",
    "FleetTelemetry",
    "FleetVehicle",
    "GateLimits",
    "GlobalPosition",
    "GpsGlobalOrigin",
    "Heartbeat",
    "HomePosition",
    "Link",
    "LinkAnomalies",
    "LocalPosition",
    "LossyLink",
    "MavlinkOutput",
    "MavlinkOutputs",
    "OutputSpec",
    "PositionGate",
    "SerialLink",
    "StatusText",
    "SystemTime",
    "TcpLink",
    "Timesync",
    "TlogWriter",
    "UdpInLink",
    "UdpLink",
    "UnknownSystem",
    "VehicleRebooted",
    "VehicleSession",
    "open_link",
    "parse_endpoint",
    "parse_endpoints",
    "parse_output",
]
