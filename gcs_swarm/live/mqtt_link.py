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
import multiprocessing
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import GcsSwarmError
from ..mission import load_mission
from ..mqtt import EventKind, MqttBridge, MqttConfig, SwarmCommand, SwarmState, VehicleTelemetry
from .runner import LiveSnapshot, MissionRunner

__all__ = ["MqttLink"]

log = logging.getLogger("gcs_swarm.mqtt")

_KINDS = {k.value for k in EventKind}
_AS_FAILSAFE = {"vehicle_mode_left", "vehicle_disarmed"}
_RESERVED = frozenset({"v", "time", "seq", "kind"})  # the event schema's own fields
_IDLE_PERIOD_S = 0.1  # how often the idle task looks [s, wall]
_IDLE_AFTER_S = 0.3  # the setpoint loop counts as stopped after this long without a tick [s, wall]


def _load_mission_file(path: str | None) -> Any:
    """In the worker process: the Mission, or the error text (exceptions need not pickle).
    ``None`` only warms the worker up."""
    if path is None:
        return None
    try:
        return load_mission(Path(path))
    except GcsSwarmError as exc:
        return str(exc)
    except Exception as exc:  # e.g. ValueError "embedded null byte" from open()
        return f"load_mission {path}: {type(exc).__name__}: {exc}"


class MqttLink:
    """Publishes a :class:`MissionRunner` to MQTT and applies operator commands to it.

    Parameters
    ----------
    config : MqttConfig
    clock : callable() -> float, optional
        Monotonic wall clock [s] (default ``time.monotonic``) for the idle check.

    Attributes
    ----------
    bridge : MqttBridge
    runner : MissionRunner or None
        The bound runner.
    problems : deque of str
        The last 100 things that could not be published or carried out (also logged).
    """

    def __init__(self, config: MqttConfig, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.bridge = MqttBridge(config)
        self.runner: MissionRunner | None = None
        self.problems: deque[str] = deque(maxlen=100)
        self._clock = clock
        self._last_tick_s = -math.inf
        self._idle_task: asyncio.Task[None] | None = None
        self._sysid: np.ndarray | None = None
        self._stages_of: Any = None  # the mission whose stage ends are tracked
        self._ended: set[int] = set()
        self._loads: set[asyncio.Task[None]] = set()
        self._final_sent = False
        self._pool: ProcessPoolExecutor | None = None

    def _start_pool(self) -> None:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            # start the worker now (its imports take ~1 s of another core), not at the first command
            self._pool.submit(_load_mission_file, None)

    async def __aenter__(self) -> MqttLink:
        self._start_pool()
        await self.bridge.__aenter__()
        self._idle_task = asyncio.create_task(self._idle(), name="mqtt-link idle")
        return self

    async def __aexit__(self, *exc: Any) -> None:
        task, self._idle_task = self._idle_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for load in list(self._loads):  # a mission being loaded: let it finish and be answered
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.shield(load), 2.0)
        if self.runner is not None:
            self._service(self.runner, None)  # the last events (mission_end, landed), last answers
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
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
                self._stage_ends(runner, snap)
        except Exception as exc:
            self._problem("stage_end not published", exc)
        for ev in runner.drain_events():
            kind = "failsafe" if ev.kind in _AS_FAILSAFE else ev.kind
            if kind not in _KINDS:
                continue
            fields = {(f"{k}_" if k in _RESERVED else k): v for k, v in ev.fields.items()}
            if kind != ev.kind:
                fields.setdefault("reason", ev.kind)
            self._event(kind, ev.t_s, fields)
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
                stage_count=snap.stage_count, paused=snap.paused, vehicles=int(snap.flying.sum())))

    def _stage_ends(self, runner: MissionRunner, snap: LiveSnapshot) -> None:
        """``stage_end`` at the first tick past each stage's deadline (t_start + duration), with
        the formation error of that tick: the prescribed-time deadline the stage had to meet."""
        mission = runner.mission
        if mission is not self._stages_of:
            self._stages_of, self._ended = mission, set()
        if snap.phase != "mission" or not math.isfinite(snap.t_s):
            return
        for s in mission.stages:
            if s.index not in self._ended and s.t_start_s + s.duration_s <= snap.t_s:
                self._ended.add(s.index)
                self._event("stage_end", snap.t_s, {"stage": s.index, "name": s.name,
                                                    "group_err_m": list(snap.group_err_m)})

    async def _load_mission(self, runner: MissionRunner, cmd: SwarmCommand) -> None:
        # In another process: a thread would hold the GIL for most of the 0.1-0.4 s it takes
        # and starve the setpoint loop just as badly (seen: a 10x flight thrown off its deadlines).
        self._start_pool()
        assert self._pool is not None
        try:
            loaded = await asyncio.get_running_loop().run_in_executor(self._pool, _load_mission_file,
                                                                      cmd.path or "")
            if isinstance(loaded, str):
                self._answer(cmd, error=loaded)
                return
            result: dict[str, Any] = {"mission": runner.load_mission(loaded).name}
        except GcsSwarmError as exc:
            self._answer(cmd, error=str(exc))
        except Exception as exc:  # the worker process died, ...
            self._problem(f"command {cmd.id!r} failed", exc)
            self._answer(cmd, error=f"load_mission {cmd.path}: {type(exc).__name__}: {exc}")
        else:
            self._answer(cmd, result=result)

    def _command(self, runner: MissionRunner, cmd: SwarmCommand) -> None:
        try:
            result: dict[str, Any] = {}
            if cmd.command == "pause":
                runner.pause()
            elif cmd.command == "resume":
                runner.resume()
            elif cmd.command == "abort":
                runner.abort(cmd.action or "land")
                result["action"] = cmd.action or "land"
            elif cmd.command == "next_stage":
                result["stage"] = runner.next_stage()
            elif cmd.command == "load_mission":
                # parsing and checking a mission takes 0.1-0.4 s: not inside a tick
                task = asyncio.get_running_loop().create_task(
                    self._load_mission(runner, cmd), name=f"mqtt-link load_mission {cmd.id}")
                self._loads.add(task)
                task.add_done_callback(self._loads.discard)
                return
            snap = runner.snapshot()
            if snap is not None and math.isfinite(snap.t_s):
                result["t_s"] = round(snap.t_s, 3)
        except GcsSwarmError as exc:
            self._answer(cmd, error=str(exc))
        except Exception as exc:  # not ours on purpose, but the operator still gets an answer
            self._problem(f"command {cmd.id!r} failed", exc)
            self._answer(cmd, error=f"{cmd.command.value}: {type(exc).__name__}: {exc}")
        else:
            self._answer(cmd, result=result)

    def _answer(self, cmd: SwarmCommand, *, result: dict[str, Any] | None = None,
                error: str | None = None) -> None:
        try:
            if error is None:
                self.bridge.ack(cmd, ok=True, result=result)
            else:
                self.bridge.ack(cmd, ok=False, error=error)
        except Exception as exc:
            self._problem(f"answer to {cmd.id!r} not published", exc)
