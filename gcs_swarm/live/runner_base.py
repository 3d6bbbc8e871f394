"""The ground floor of the live runner: its state, its events and its clock.

:class:`RunnerBase` is the ground floor of :class:`~gcs_swarm.live.runner.MissionRunner`: what
the runner was given (mission, endpoints, options, clock, the ``on_tick`` hook) and what it knows
of the flight (the fleet once connected, the phase, the flight kernel once the fleet is
prepared, the record of a flight to take over, read before any link opens); the events it
publishes on its bus (:mod:`gcs_swarm.live.events`: the record, the status printer, the
MQTT link, the web view and the flight log all subscribe); fleet time
(:meth:`~RunnerBase._fleet_now`, and sleeping in it); and the landing every ending uses
(:meth:`~RunnerBase._bring_down`, retried until confirmed).
The floors above, each one concern, build on this one and on those below them: what the flight
leaves in its log (:mod:`gcs_swarm.live.flight_records`), the setpoint loop
(:mod:`gcs_swarm.live.setpoint_loop`), taking a fleet over (:mod:`gcs_swarm.live.taking_over`),
the checks and plans before flight (:mod:`gcs_swarm.live.preflight`), take-off, form-up and the
mission (:mod:`gcs_swarm.live.flight_phases`); :mod:`gcs_swarm.live.runner` is the top: the
sequence from discovery to landing, and the operator's commands.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..autopilots import ARDUCOPTER, PROFILES
from ..clock import Clock, LoopClock
from ..errors import FlightError
from ..flight import ControlPolicy, FleetTime, FlightKernel, HealthTracker, LiveEvent
from ..flightlog import FlightRecorder
from ..link import AutopilotKind, FleetLink, FleetVehicle, Link
from ..mission import Mission, load_mission
from .events import EventBus, KindLog
from .failsafe import GcsLossFailsafe
from .landing import LandingReport, bring_down
from .loop_stats import LiveSnapshot, LoopStats
from .options import FlyOptions
from .overload import OverloadWatch
from .phases import Phase, PhaseMachine
from .status import StatusPrinter
from .takeover import (
    SAFETY_SETTINGS,
    TAKEOVER_JSON,
    LastState,
    TakeoverError,
    TakeoverRecord,
    last_state,
    mission_digest,
    next_resume_dir,
    read_takeover,
)

if TYPE_CHECKING:
    from ..control import SwarmController

__all__ = ["RunnerBase"]

FloatArray = NDArray[np.float64]

class RunnerBase:
    """The runner's state, events and clocks (see the module); fly with
    :class:`~gcs_swarm.live.runner.MissionRunner`, whose parameters these are."""

    # the fleet as prepared (Preflight._prepare): its clock, from a few vehicles' clocks; each
    # vehicle's autopilot and flying mode, in uav order; each one's ground [m; mission NED] (N, 3)
    _fleet_time: FleetTime | None
    _kinds: list[AutopilotKind]
    _flying_modes: list[str]
    _ground_m: FloatArray

    def __init__(self, mission: Mission | str | os.PathLike[str], connect: str | Sequence[str | Link],
                 options: FlyOptions | None = None, *, status_stream: Any = None,
                 on_tick: Callable[[Any], None] | None = None,
                 fleet_kwargs: dict[str, Any] | None = None, clock: Clock | None = None) -> None:
        self.options = options or FlyOptions()
        self.mission = mission if isinstance(mission, Mission) else load_mission(Path(mission))
        self.clock: Clock = clock if clock is not None else LoopClock()
        self._connect = connect
        self._fleet_kwargs = dict(fleet_kwargs or {})
        self.on_tick = on_tick
        self._phases = PhaseMachine("connecting")
        #: where the runner's events go, once each: every consumer subscribes (see the module)
        self.bus = EventBus()
        #: the flight's events so far (the bus's record, the last 10,000)
        self.events: deque[LiveEvent] = self.bus.record
        self.stats = LoopStats()
        self.fleet: FleetLink | None = None
        self.vehicles: list[FleetVehicle] = []
        self.printer = StatusPrinter(status_stream, enabled=self.options.status)
        self.bus.subscribe(self._print_event)
        #: the events the flight log's summary lists (:mod:`gcs_swarm.live.flight_records`)
        self._logged_events = KindLog("cannot_follow")
        self.bus.subscribe(self._logged_events)
        self.log_dir = Path(self.options.log_dir) if self.options.log_dir is not None else None
        self.summary: dict[str, Any] | None = None
        #: what the controller does (shared with the offline flight)
        self.control = ControlPolicy(self.mission, time_scaling=self.options.time_scaling)
        #: the live step around it (built once the fleet is known, in _prepare)
        self.policy: FlightKernel | None = None
        self._abort: str | None = None
        self._overload = OverloadWatch(self.options.rate_hz)
        self._sent_mask: NDArray[np.bool_] | None = None  # who could get setpoints at the last step
        self._abort_event = asyncio.Event()
        self._loop_task: asyncio.Task[None] | None = None
        self._froze_gc = False  # gc.freeze() while the setpoint loop runs (see _start_loop)
        self._snapshot: LiveSnapshot | None = None
        self._recorder: FlightRecorder | None = None
        self._missions_flown = 0
        self._plan_written = False
        self._next_mission: Mission | None = None
        self._refs: list[FleetVehicle] = []
        self._fleet_time = None  # until the telemetry is known (a landing before it: our clock)
        self.landing: LandingReport | None = None
        self.failsafe = GcsLossFailsafe(self.options.gcs_loss, self.options.gcs_loss_timeout_s,
                                        message=self.printer.message)
        #: the record of the flight taken over (``FlyOptions.resume_from``) and its log's last tick
        self.takeover: TakeoverRecord | None = None
        self.resume_state: LastState | None = None
        self._grounded: NDArray[np.bool_] | None = None  # taken over: who is not flying (--then home)
        self._resume_pace = 1.0  # a takeover's re-timed pace (_retime_resume)
        if self.options.resume_from is not None:
            self._load_takeover(Path(self.options.resume_from))

    def _load_takeover(self, log: Path) -> None:
        """Read the record of the flight to take over and check it is this mission's (before any
        link is opened: a wrong file or mission fails at once)."""
        rec = read_takeover(log)
        m = self.mission
        if rec.mission_name != m.name or rec.mission_sha256 != mission_digest(m):
            raise TakeoverError(
                f"{log / TAKEOVER_JSON}: the flight flew mission {rec.mission_name!r} (sha256 "
                f"{rec.mission_sha256[:12]}...), not {m.path} ({m.name!r}, sha256 {mission_digest(m)[:12]}...): "
                "give the mission file that was flown")
        if len(rec.vehicles) != m.layout.size:
            raise TakeoverError(f"{log / TAKEOVER_JSON}: {len(rec.vehicles)} vehicles, mission {m.name} has "
                                f"{m.layout.size} uavs")
        self.takeover = rec
        self._restore_safety(rec)
        if self.options.then == "continue":
            state = last_state(log / rec.flight_log, m.layout.size)
            if state.t_mission_s >= m.duration_s - 1e-6:
                raise TakeoverError(f"{log / rec.flight_log / 'flight.csv'}: the log ends at t = "
                                    f"{state.t_mission_s:.1f} s, the end of the mission: nothing to continue "
                                    "(--then home lands the fleet)")
            self.resume_state = state
        if self.log_dir is None:
            self.log_dir = next_resume_dir(log)

    def _restore_safety(self, rec: TakeoverRecord) -> None:
        """Fly on with the crashed flight's safety settings (its record's), but for those given
        on purpose (``FlyOptions.resume_overrides``), and say which ones were restored."""
        o = self.options
        restored = {k: v for k, v in rec.safety.items() if k not in o.resume_overrides and getattr(o, k) != v}
        kept = [f"{SAFETY_SETTINGS[k][1]} {_setting(getattr(o, k))}" for k in rec.safety
                if k in o.resume_overrides and getattr(o, k) != rec.safety[k]]
        if restored:
            self.options = o = dataclasses.replace(o, **restored)
            self.failsafe = GcsLossFailsafe(o.gcs_loss, o.gcs_loss_timeout_s, message=self.printer.message)
        if rec.safety:
            said = ", ".join(f"{SAFETY_SETTINGS[k][1]} {_setting(v)}" for k, v in rec.safety.items()
                             if k not in o.resume_overrides)
            self.printer.message("gcs-swarm: the takeover flies with the crashed flight's safety settings: "
                                 + (said or "none (all given here)")
                                 + (f"; given here instead: {', '.join(kept)}" if kept else ""))

    @property
    def phase(self) -> Phase:
        """``connecting``, ``preparing``, ``takeoff``, ``formup``, ``mission``, ``landing``,
        ``done`` or ``failed`` (:data:`gcs_swarm.live.phases.TRANSITIONS`)."""
        return self._phases.phase

    @property
    def ctrl(self) -> SwarmController:
        """The swarm controller flying the current mission."""
        return self.control.ctrl

    @property
    def health(self) -> HealthTracker:
        """Who is flown (raises FlightError before the fleet is prepared)."""
        return self._live_policy().health

    def _live_policy(self) -> FlightKernel:
        if self.policy is None:
            raise FlightError(f"no fleet prepared yet (phase {self.phase})")
        return self.policy

    # ---------------------------------------------------------- events
    def _emit(self, kind: str, **fields: Any) -> None:
        clock = self.control.clock
        t = clock.now(self._fleet_now()) if clock.started and self.fleet else math.nan
        self._record(LiveEvent(t, kind, fields))

    def _record(self, ev: LiveEvent) -> None:
        self.bus.publish(ev)

    def _print_event(self, ev: LiveEvent) -> None:
        self.printer.message(f"gcs-swarm: {ev}")

    def _record_control_events(self) -> None:
        for ev in self.control.take_events():
            self._record(ev)

    # ---------------------------------------------------------- clocks
    def _fleet_now(self) -> float:
        fleet = self.fleet
        assert fleet is not None
        now = fleet.now()
        if self._fleet_time is None:  # interrupted before the vehicles' clocks were known
            return now
        return self._fleet_time([v.session.clock.vehicle_time_s(now) for v in self._refs])

    def _clock_rate(self) -> float:
        rates = [v.session.clock.rate for v in self._refs if self._fleet_time is not None]
        if not rates:
            return 1.0
        r = float(np.median(rates))
        return r if math.isfinite(r) and r > 0 else 1.0

    async def _sleep_fleet(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self._clock_rate())

    # ------------------------------------------------------- the fleet
    def _describe_links(self) -> str:
        c = self._connect
        items = [c] if isinstance(c, str) else [getattr(x, "name", x) for x in c]
        text = ", ".join(str(x) for x in items)
        return text if len(text) < 200 else text[:200] + "..."

    def _signature_failures(self, index: int | None = None) -> int:
        """Frames with the fleet's system ids refused by signing so far (``index``: one vehicle's)."""
        fleet = self.fleet
        if fleet is None or fleet.signing is None or not self.vehicles:
            return 0
        counts = fleet.signature_failures()
        return int(counts.sum() if index is None else counts[index])

    def _launch_at_altitude(self) -> FloatArray:
        """The mission's launch grid at its altitude [m; mission NED] (N, 3): where a fleet forms up
        before the mission, or is brought home to."""
        m = self.mission
        return np.column_stack([m.start_ned_m[:, :2], np.full(m.layout.size, -m.altitude_m)])

    # --------------------------------------------------------- landing
    async def _bring_down(self, action: str, timeout_s: float, *, wait_disarmed: bool = True) -> LandingReport:
        """Land / RTL / hold every vehicle until confirmed or ``timeout_s`` [s, fleet time]."""
        # every vehicle flown has a profile (Preflight refuses others); ArduCopter's hold otherwise
        holds = [PROFILES.get(v.session.autopilot, ARDUCOPTER).hold_mode  # type: ignore[arg-type]
                 for v in self.vehicles]
        report = await bring_down(self.vehicles, action, hold_modes=holds, deadline_s=self._fleet_now() + timeout_s,
                                  now=self._fleet_now, sleep=self._sleep_fleet, wait_disarmed=wait_disarmed)
        self.landing = report
        return report


def _setting(value: Any) -> str:
    """A safety setting as the operator reads it: ``30 s``, ``land``."""
    return str(value) if isinstance(value, str) else f"{value:g} s"

