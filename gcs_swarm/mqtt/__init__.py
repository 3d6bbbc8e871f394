"""MQTT bridge: the swarm's telemetry, state and events out; operator commands in.

The live ground station owns one :class:`MqttBridge`; the wiring is a few lines::

    from gcs_swarm.mqtt import (MqttBridge, MqttConfig, SwarmState, VehicleTelemetry,
                                add_mqtt_arguments)

    add_mqtt_arguments(parser)                           # --mqtt URL, --mqtt-username, TLS, ...
    cfg = MqttConfig.from_args(args, swarm_name=mission.name)   # None without --mqtt

    async with MqttBridge(cfg) as bridge:                # returns at once, connects in background
        while flying:                                    # 20-50 Hz control loop
            state = fleet.state()
            bridge.publish_vehicle_telemetry(VehicleTelemetry.from_fleet_state(state))
            bridge.publish_swarm_state(SwarmState(stage=k, progress=p, group_err_m=err,
                                                  min_separation_m=dmin, t_s=t))
            for cmd in bridge.poll_commands():           # SwarmCommand, already validated
                if cmd.command == "pause": ...
                bridge.ack(cmd, ok=True, result={"stage": k})   # or ok=False, error="..."
            bridge.publish_event("stage_start", stage=k)        # on transitions

Every ``publish_*``, ``ack`` and ``poll_commands`` call is synchronous and never waits for the
broker: telemetry is rate-limited to ``telemetry_rate_hz`` inside the bridge and goes through a
bounded queue that drops the oldest telemetry when the broker is slow; events and acks (QoS 1)
are sent first and are never dropped for telemetry. ``async for cmd in bridge.commands()`` is
the same stream as an async iterator. ``bridge.stats`` counts published/dropped messages and
reconnects.

Topics, under a prefix (default ``gcs-swarm/<swarm name>/``):

==================================  =====  ====================================================
``<prefix>vehicle/<uav>/telemetry``  QoS 0  position NED and WGS-84, vx/vy/vz, mode, armed, link age
``<prefix>swarm``                    QoS 0  stage, progress, per-group error, minimum separation
``<prefix>event``                    QoS 1  stage_start/stage_end/vehicle_lost/vehicle_rejoined/...
``<prefix>status``                   QoS 1  retained ``online``/``offline``, offline is the last will
``<prefix>cmd``                      QoS 1  in: pause, resume, abort, next_stage, load_mission
``<prefix>cmd/ack``                  QoS 1  the answer to each command, with its id
==================================  =====  ====================================================

JSON schemas: :mod:`gcs_swarm.mqtt.payloads` (version :data:`SCHEMA_VERSION`) and
:mod:`gcs_swarm.mqtt.commands`.
"""

from .bridge import BridgeStats, MqttBridge
from .commands import (
    CommandBook,
    CommandName,
    CommandRejected,
    SwarmCommand,
    ack_payload,
    parse_command,
)
from .config import PASSWORD_ENV, MqttConfig, Topics, add_mqtt_arguments
from .outbox import Outbox, Outgoing, RateLimiter
from .payloads import (
    SCHEMA_VERSION,
    EventKind,
    SwarmState,
    TelemetryBatch,
    VehicleTelemetry,
    event_payload,
    status_payload,
    swarm_payload,
)

__all__ = [
    "PASSWORD_ENV",
    "SCHEMA_VERSION",
    "BridgeStats",
    "CommandBook",
    "CommandName",
    "CommandRejected",
    "EventKind",
    "MqttBridge",
    "MqttConfig",
    "Outbox",
    "Outgoing",
    "RateLimiter",
    "SwarmCommand",
    "SwarmState",
    "TelemetryBatch",
    "Topics",
    "VehicleTelemetry",
    "ack_payload",
    "add_mqtt_arguments",
    "event_payload",
    "parse_command",
    "status_payload",
    "swarm_payload",
]
