"""Wire a :class:`MissionRunner` to the MQTT bridge (``--mqtt URL``).

    async with MqttLink(cfg) as link:
        link.bind(runner)
        await runner.run()

Every tick of the runner's setpoint loop: the fleet's telemetry (with WGS-84 latitude,
longitude and altitude from the common frame's origin) and the swarm state go out (the bridge
rate-limits them), the runner's new events go out, and operator commands are applied to the
runner and acked. When the setpoint loop is not running (discovery, ArduPilot's climb, landing)
a small task of the link does the same from the fleet's latest state, so the operator still
sees the vehicles, the events (``landed``) and an answer to every command.

Nothing here may break the control loop: a payload that cannot be made, or a command that
fails in any way, is logged (and, for a command, answered with an error ack naming the problem)
and the tick goes on. ``link.problems`` keeps the last such messages.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ..clock import monotonic_s
from ..mqtt import MqttBridge, MqttConfig, SwarmCommand, SwarmState, VehicleTelemetry
from .events import EventInbox
from .loop_stats import LiveSnapshot
from .operator import CommandExecutor, StageEnds, public_events
from .runner import MissionRunner

__all__ = ["MqttLink"]

log = logging.getLogger("gcs_swarm.mqtt")

_IDLE_PERIOD_S = 0.1  # how often the idle task looks [s, wall]
_IDLE_AFTER_S = 0.3  # the setpoint loop counts as stopped after this long without a tick [s, wall]


class MqttLink:
    """Publishes a :class:`MissionRunner` to MQTT and applies operator commands to it.

    Parameters
    ----------
    config : MqttConfig
    clock : callable() -> float, optional
        Monotonic wall clock [s] (default :func:`gcs_swarm.clock.monotonic_s`) for the idle check.

    Attributes
    ----------
    bridge : MqttBridge
    runner : MissionRunner or None
        The bound runner.
    problems : deque of str
        The last 100 things that could not be published or carried out (also logged).
    """

    def __init__(self, config: MqttConfig, *, clock: Callable[[], float] = monotonic_s) -> None:
        self.bridge = MqttBridge(config)
        self.runner: MissionRunner | None = None
        self.problems: deque[str] = deque(maxlen=100)
        self._clock = clock
        self._last_tick_s = -math.inf
        self._idle_task: asyncio.Task[None] | None = None
        self._sysid: np.ndarray | None = None
        self._stage_ends = StageEnds()
        self._events = EventInbox()  # the runner's events, a subscriber of its bus
        self._final_sent = False
        self._commands: CommandExecutor | None = None

    async def __aenter__(self) -> MqttLink:
        # the same command path as every console (gcs_swarm.live.operator)
        self._commands = CommandExecutor(problem=self._problem)
        await self.bridge.__aenter__()
        self._idle_task = asyncio.create_task(self._idle(), name="mqtt-link idle")
        return self

    async def __aexit__(self, *exc: Any) -> None:
        task, self._idle_task = self._idle_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self._commands is not None:  # a mission being loaded: let it finish and be answered
            await self._commands.drain()
        if self.runner is not None:
            self._service(self.runner, None)  # the last events (mission_end, landed), last answers
        if self._commands is not None:
            self._commands.shutdown()
        # the last telemetry (landed, disarmed) is QoS 0: give it a moment to leave before
        # the bridge closes (which flushes only events and acks)
        deadline = self._clock() + 1.0
        while self.bridge.connected and self.bridge.stats.queued and self._clock() < deadline:
            await asyncio.sleep(0.01)
        await self.bridge.__aexit__(*exc)

    def bind(self, runner: MissionRunner) -> None:
        """Publish from and command ``runner`` on every tick of its setpoint loop."""
        self.runner = runner
        runner.on_tick = self._on_tick

    # -- the two callers ------------------------------------------------------------------------

    def _on_tick(self, runner: MissionRunner) -> None:
        self._last_tick_s = self._clock()
        self._service(runner, runner.snapshot())

    async def _idle(self) -> None:
        while True:
            await asyncio.sleep(_IDLE_PERIOD_S)
            runner = self.runner
            if runner is not None and self._clock() - self._last_tick_s > _IDLE_AFTER_S:
                self._service(runner, None)

    # -- one pass -------------------------------------------------------------------------------

    def _problem(self, what: str, exc: BaseException) -> None:
        msg = f"{what}: {type(exc).__name__}: {exc}"
        if not self.problems or self.problems[-1] != msg:
            log.warning("MQTT link: %s", msg)
        self.problems.append(msg)

    def _service(self, runner: MissionRunner, snap: LiveSnapshot | None) -> None:
        """Telemetry, stage ends, events, commands; each part guarded on its own."""
        try:
            self._publish_state(runner, snap)
        except Exception as exc:
            self._problem("telemetry not published", exc)
        try:
            if snap is not None:
                for kind, t_s, fields in self._stage_ends.update(runner, snap):
                    self._event(kind, t_s, fields)
        except Exception as exc:
            self._problem("stage_end not published", exc)
        for kind, t_s, fields in public_events(self._events.drain(runner.bus)):
            self._event(kind, t_s, fields)
        for cmd in self.bridge.poll_commands():
            self._command(runner, cmd)

    def _event(self, kind: str, t_s: float, fields: dict[str, Any]) -> None:
        try:
            self.bridge.publish_event(kind, t_s=t_s, **fields)
        except (TypeError, ValueError) as exc:
            # a detail that is not JSON: publish it as text rather than lose the event
            self._problem(f"event {kind} details sent as text", exc)
            try:
                self.bridge.publish_event(kind, t_s=t_s, **{k: str(v) for k, v in fields.items()})
            except Exception as exc2:
                self._problem(f"event {kind} not published", exc2)

    def _publish_state(self, runner: MissionRunner, snap: LiveSnapshot | None) -> None:
        fleet = runner.fleet
        if fleet is None or not runner.vehicles:
            return
        force = False
        if snap is not None:
            state = snap.fleet_state
        elif runner.phase in ("done", "failed"):
            if self._final_sent:
                return  # the fleet link is closed: nothing new to tell
            # once more, due or not: the last state (landed, disarmed) must not be lost
            self._final_sent = force = True
            state = fleet.state()
        else:
            state = fleet.state()
        if self._sysid is None or len(self._sysid) != len(runner.vehicles):
            self._sysid = np.array([v.sysid for v in runner.vehicles])
        origin = fleet.frame.origin  # the common NED frame's WGS-84 origin (the leader's)
        self.bridge.publish_vehicle_telemetry(VehicleTelemetry.from_fleet_state(
            state, sysid=self._sysid, origin_lla=origin), force=force)
        if snap is not None and snap.group_err_m:
            self.bridge.publish_swarm_state(SwarmState(
                stage=snap.stage, progress=snap.stage_progress, group_err_m=snap.group_err_m,
                min_separation_m=snap.min_separation_m, t_s=snap.t_s, stage_name=snap.stage_name or None,
                stage_count=snap.stage_count, paused=snap.paused, vehicles=int(snap.flying.sum()),
                link=snap.link_anomalies.as_dict() if snap.link_anomalies is not None else None))

    def _command(self, runner: MissionRunner, cmd: SwarmCommand) -> None:
        if self._commands is None:  # not entered: still an answer
            self._commands = CommandExecutor(problem=self._problem, pool=False)
        self._commands.execute(runner, cmd, self._answer)

    def _answer(self, cmd: SwarmCommand, *, result: dict[str, Any] | None = None,
                error: str | None = None) -> None:
        try:
            if error is None:
                self.bridge.ack(cmd, ok=True, result=result)
            else:
                self.bridge.ack(cmd, ok=False, error=error)
        except Exception as exc:
            self._problem(f"answer to {cmd.id!r} not published", exc)
