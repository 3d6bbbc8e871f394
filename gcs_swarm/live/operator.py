"""What an operator's console shares, whichever it is (the MQTT bridge, the web view).

:class:`CommandExecutor` carries out a validated :class:`~gcs_swarm.mqtt.SwarmCommand` on a
:class:`~gcs_swarm.live.MissionRunner` and answers it through a callback, so every console
applies the same command the same way and gets the same answer (the ``result`` or the
``error`` text of ``<prefix>cmd/ack``). :func:`public_events` and :class:`StageEnds` turn the
runner's events into the events a console shows (the MQTT ``<prefix>event`` kinds, with
``stage_end`` at every prescribed-time deadline).

Nothing here may break the control loop: a command that fails in any way is answered with an
error naming the problem, and the tick goes on.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import multiprocessing
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Protocol

from ..errors import GcsSwarmError
from ..flight import LiveEvent
from ..mission import load_mission, with_loop_latency
from ..mqtt.commands import FLEET_COMMANDS, SwarmCommand
from ..mqtt.payloads import EventKind
from .loop_stats import LiveSnapshot
from .runner import MissionRunner

__all__ = ["CommandExecutor", "StageEnds", "public_events"]

_KINDS = {k.value for k in EventKind}
_AS_FAILSAFE = {"vehicle_mode_left", "vehicle_disarmed"}
_RESERVED = frozenset({"v", "time", "seq", "kind"})  # the event schema's own fields


class Answer(Protocol):
    def __call__(self, cmd: SwarmCommand, /, *, result: dict[str, Any] | None = None,
                 error: str | None = None) -> None: ...


def public_events(events: Iterable[LiveEvent]) -> list[tuple[str, float, dict[str, Any]]]:
    """``(kind, t_s, fields)`` of the events a console publishes: the :class:`EventKind` ones,
    a vehicle leaving its flying mode or disarming as ``failsafe`` (with the runner's kind as
    ``reason``); fields named like the event schema's own get a trailing ``_``."""
    out = []
    for ev in events:
        kind = "failsafe" if ev.kind in _AS_FAILSAFE else ev.kind
        if kind not in _KINDS:
            continue
        fields = {(f"{k}_" if k in _RESERVED else k): v for k, v in ev.fields.items()}
        if kind != ev.kind:
            fields.setdefault("reason", ev.kind)
        out.append((kind, ev.t_s, fields))
    return out


class StageEnds:
    """``stage_end`` at the first tick past each stage's deadline (t_start + duration), with the
    formation error of the stage's last tick: the prescribed-time deadline the stage had to meet.

    (The last tick *of that stage*, as the flight log's summary takes it: at the first tick past
    the deadline the next stage is in force and the error is against its new slots.)"""

    def __init__(self) -> None:
        self._mission: Any = None
        self._ended: set[int] = set()
        self._last_err: dict[int, list[float]] = {}

    def update(self, runner: MissionRunner, snap: LiveSnapshot) -> list[tuple[str, float, dict[str, Any]]]:
        mission = runner.mission
        if mission is not self._mission:
            self._mission, self._ended, self._last_err = mission, set(), {}
        if snap.phase != "mission" or not math.isfinite(snap.t_s):
            return []
        if snap.stage >= 0 and snap.group_err_m:
            self._last_err[snap.stage] = snap.group_err_m
        out = []
        for s in mission.stages:
            if s.index not in self._ended and s.t_start_s + s.duration_s <= snap.t_s:
                self._ended.add(s.index)
                err = self._last_err.get(s.index, snap.group_err_m)
                out.append(("stage_end", snap.t_s, {"stage": s.index, "name": s.name,
                                                   "group_err_m": list(err)}))
        return out


def _load_mission_file(path: str | None, loop_latency_s: float | None = None) -> Any:
    """In the worker process: the Mission (planned for ``loop_latency_s``, the flying fleet's:
    :func:`~gcs_swarm.mission.with_loop_latency`), or the error text (exceptions need
    not pickle). ``None`` only warms the worker up."""
    if path is None:
        return None
    try:
        mission = load_mission(Path(path))
        return mission if loop_latency_s is None else with_loop_latency(mission, loop_latency_s)
    except GcsSwarmError as exc:
        return str(exc)
    except Exception as exc:  # e.g. ValueError "embedded null byte" from open()
        return f"load_mission {path}: {type(exc).__name__}: {exc}"


class CommandExecutor:
    """Carries out operator commands on a runner; every command gets exactly one answer.

    Parameters
    ----------
    problem : callable(what, exc), optional
        Told about failures that are not the operator's (a worker process that died...).
    pool : bool
        Load missions (``load_mission``) in a worker process started at once (default True);
        a console that never loads missions passes False and ``load_mission`` starts it then.
    """

    def __init__(self, *, problem: Callable[[str, BaseException], None] | None = None,
                 pool: bool = True) -> None:
        self._problem_cb = problem
        self._pool: ProcessPoolExecutor | None = None
        self._loads: set[asyncio.Task[None]] = set()
        if pool:
            self.start_pool()

    def start_pool(self) -> None:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            # start the worker now (its imports take ~1 s of another core), not at the first command
            self._pool.submit(_load_mission_file, None)

    async def drain(self, timeout_s: float = 2.0) -> None:
        """Let a mission being loaded finish and be answered."""
        for load in list(self._loads):
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.shield(load), timeout_s)

    def shutdown(self) -> None:
        """Stop the worker process (commands given later still get an answer)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def _problem(self, what: str, exc: BaseException) -> None:
        if self._problem_cb is not None:
            self._problem_cb(what, exc)

    def execute(self, runner: MissionRunner, cmd: SwarmCommand, answer: Answer) -> None:
        """Apply ``cmd`` to ``runner`` and ``answer`` it (``load_mission``: later, from a task)."""
        try:
            result: dict[str, Any] = {}
            if cmd.command == "pause":
                runner.pause()
            elif cmd.command == "resume":
                runner.resume()
            elif cmd.command == "abort":
                runner.abort(cmd.action or "land")
                result["action"] = cmd.action or "land"
            elif cmd.command in FLEET_COMMANDS:
                runner.fleet_action(cmd.command.value, confirm=cmd.confirm)
                result["action"] = cmd.command.value
            elif cmd.command == "next_stage":
                result["stage"] = runner.next_stage()
            elif cmd.command == "load_mission":
                # parsing and checking a mission takes 0.1-0.4 s: not inside a tick
                task = asyncio.get_running_loop().create_task(
                    self._load_mission(runner, cmd, answer), name=f"load_mission {cmd.id}")
                self._loads.add(task)
                task.add_done_callback(self._loads.discard)
                return
            snap = runner.snapshot()
            if snap is not None and math.isfinite(snap.t_s):
                result["t_s"] = round(snap.t_s, 3)
        except GcsSwarmError as exc:
            answer(cmd, error=str(exc))
        except Exception as exc:  # not ours on purpose, but the operator still gets an answer
            self._problem(f"command {cmd.id!r} failed", exc)
            answer(cmd, error=f"{cmd.command.value}: {type(exc).__name__}: {exc}")
        else:
            answer(cmd, result=result)

    async def _load_mission(self, runner: MissionRunner, cmd: SwarmCommand, answer: Answer) -> None:
        # In another process: a thread would hold the GIL for most of the 0.1-0.4 s it takes
        # and starve the setpoint loop just as badly (seen: a 10x flight thrown off its deadlines).
        self.start_pool()
        assert self._pool is not None
        try:
            loaded = await asyncio.get_running_loop().run_in_executor(self._pool, _load_mission_file,
                                                                      cmd.path or "",
                                                                      runner.mission.loop_latency_s)
            if isinstance(loaded, str):
                answer(cmd, error=loaded)
                return
            result: dict[str, Any] = {"mission": runner.load_mission(loaded).name}
        except GcsSwarmError as exc:
            answer(cmd, error=str(exc))
        except Exception as exc:  # the worker process died, ...
            self._problem(f"command {cmd.id!r} failed", exc)
            answer(cmd, error=f"load_mission {cmd.path}: {type(exc).__name__}: {exc}")
        else:
            answer(cmd, result=result)
