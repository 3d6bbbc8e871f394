"""Wire a :class:`MissionRunner` to the MQTT bridge (``--mqtt URL``): a few lines per direction.

Every tick: the fleet's telemetry and the swarm state go out (the bridge rate-limits them),
the runner's new events go out, and operator commands are applied to the runner and acked.
"""

from __future__ import annotations

from typing import Any

from ..errors import GcsSwarmError
from ..mqtt import EventKind, MqttBridge, MqttConfig, SwarmState, VehicleTelemetry
from .runner import MissionRunner

__all__ = ["MqttLink"]

_KINDS = {k.value for k in EventKind}
_AS_FAILSAFE = {"vehicle_mode_left", "vehicle_disarmed"}


class MqttLink:
    """``async with MqttLink(cfg) as link: link.bind(runner); await runner.run()``."""

    def __init__(self, config: MqttConfig) -> None:
        self.bridge = MqttBridge(config)
        self.runner: MissionRunner | None = None

    async def __aenter__(self) -> MqttLink:
        await self.bridge.__aenter__()
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.bridge.__aexit__(*exc)

    def bind(self, runner: MissionRunner) -> None:
        """Publish from and command ``runner`` on every tick of its setpoint loop."""
        self.runner = runner
        runner.on_tick = self._on_tick

    def _on_tick(self, runner: MissionRunner) -> None:
        b = self.bridge
        snap = runner.snapshot()
        if snap is not None:
            b.publish_vehicle_telemetry(VehicleTelemetry.from_fleet_state(
                snap.fleet_state, sysid=[v.sysid for v in runner.vehicles]))
            if snap.group_err_m:
                b.publish_swarm_state(SwarmState(
                    stage=snap.stage, progress=snap.stage_progress, group_err_m=snap.group_err_m,
                    min_separation_m=snap.min_separation_m, t_s=snap.t_s, stage_name=snap.stage_name or None,
                    stage_count=snap.stage_count, paused=snap.paused, vehicles=int(snap.flying.sum())))
        for ev in runner.drain_events():
            kind = "failsafe" if ev.kind in _AS_FAILSAFE else ev.kind
            if kind in _KINDS:
                b.publish_event(kind, t_s=ev.t_s, **{k: v for k, v in ev.fields.items() if k != "kind"})
        for cmd in b.poll_commands():
            try:
                result: dict[str, Any] = {}
                if cmd.command == "pause":
                    runner.pause()
                elif cmd.command == "resume":
                    runner.resume()
                elif cmd.command == "abort":
                    runner.abort(cmd.action or "land")
                elif cmd.command == "next_stage":
                    result["stage"] = runner.next_stage()
                elif cmd.command == "load_mission":
                    result["mission"] = runner.load_mission(cmd.path or "").name
                b.ack(cmd, ok=True, result=result)
            except GcsSwarmError as exc:
                b.ack(cmd, ok=False, error=str(exc))
