"""The live fly loop: a mission flown over MAVLink with vehicles that are already running.

    runner = MissionRunner("missions/quick_demo.yaml", ["udp://127.0.0.1:14540-14549"],
                           FlyOptions(log_dir="logs/demo"))
    summary = await runner.run()

The sequence (:meth:`MissionRunner.run`):

1. **connect and discover** (:class:`gcs_swarm.link.FleetLink`): heartbeats identify each system
   and its autopilot; missing or duplicated system ids are a :class:`DiscoveryError` listing them.
   uav ``i`` is the ``i``-th vehicle in discovery order (link order, then system id), or the
   vehicle with the ``i``-th system id of ``FlyOptions.sysids``.
2. **telemetry**: SET_MESSAGE_INTERVAL at the control rate, then a check that it arrives.
3. **frames**: the common NED frame is the leader's origin; the mission frame's origin is the
   leader's start point (on the ground), so ``pos_mission = pos_common - leader_start``.
4. **take-off** per autopilot: ArduPilot GUIDED, arm, MAV_CMD_NAV_TAKEOFF; PX4 a setpoint stream
   first, then OFFBOARD and arm (the stream climbs). Every command waits for its COMMAND_ACK
   and is retried on loss; modes are confirmed in HEARTBEAT.
5. **form-up** (:func:`gcs_swarm.flight.goto.goto_accel`): every vehicle to its start point at the
   mission altitude, inside the mission's collision avoidance (:meth:`SwarmController.guard`:
   the pair and obstacle repulsion of the controller, served first), then the **mission
   clock** starts.
6. **mission**: when telemetry arrives, the latest of every vehicle is extrapolated by its age,
   the controller runs, and one SET_POSITION_TARGET_LOCAL_NED (acceleration only) goes to each
   flying vehicle that reported since its last setpoint (phase-locked sub-steps, see
   :meth:`MissionRunner._setpoint_loop`), so each vehicle gets one setpoint per sample.
7. **land** (or hold) every vehicle; the log is summarised and plotted.

A flight that takes over another's airborne fleet (``FlyOptions.resume_from``, ``fly --resume``:
:mod:`gcs_swarm.live.takeover`) replaces 3-5: the frames and the uav order come from the crashed
flight's ``takeover.json`` (vehicles matched by hardware id), nothing takes off (every vehicle must
be armed and airborne), a hold streams while each is switched back to GUIDED / OFFBOARD (phase
``takeover``), the form-up flies onto the log's last tick and the mission clock starts there.

The phases change only along the table :data:`gcs_swarm.live.phases.TRANSITIONS`. What each step
commands is decided by the flight kernel (:mod:`gcs_swarm.flight`: the controller and the
go-to law in :class:`ControlPolicy`; extrapolation, health, who is sent what in
:class:`FlightKernel`, which the in-memory flight of ``simulate`` and ``check`` steps too); the runner schedules the steps, moves the bytes and
reports (flight log, stats, status line). Its own clock is injected (:mod:`.clock`).

Time: the loop's control period (health, flight log row, status) is ``1 / rate_hz`` seconds of
*fleet time* (the vehicles' clocks, :mod:`gcs_swarm.flight.timing`), so a simulator at speed-up K is flown K times faster in wall time
by the same code. Faults (:mod:`gcs_swarm.flight.health`): a vehicle with stale telemetry, or one
a pilot or failsafe took out of GUIDED/OFFBOARD, gets no more setpoints and is an obstacle for
the rest; a controller error stops every setpoint (nothing stale is re-sent) and lands the fleet;
so do Ctrl-C and any other error.

Operator commands (the MQTT bridge calls them): :meth:`pause`, :meth:`resume`, :meth:`abort`,
:meth:`next_stage`, :meth:`load_mission`; :meth:`snapshot` is the per-tick state.

The fly options and their checks are :mod:`gcs_swarm.live.options`'s, the snapshot and stats
the loop publishes :mod:`gcs_swarm.live.loop_stats`'s; what a step decides is in
:mod:`gcs_swarm.flight`, the phases' table in :mod:`gcs_swarm.live.phases`, landing and start-up
retries in :mod:`~gcs_swarm.live.landing` / :mod:`~gcs_swarm.live.startup`, the takeover record,
the log's last tick and the vehicle matching in :mod:`~gcs_swarm.live.takeover`.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import os
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..control.timescale import AUTOPILOT_LOOP_LATENCY_S, LOOP_LATENCY_S, loop_latency_for
from ..errors import FlightError, InfeasibleStageError
from ..flight import ControlPolicy, FleetTime, FlightKernel, HealthTracker, LiveEvent, LoopCommand
from ..flight.goto import launch_assignment, settled
from ..flightlog import FlightRecorder
from ..link import AutopilotKind, FleetLink, FleetVehicle, GateLimits, Link
from ..link.signing import LinkSigning, default_key_path, load_keys
from ..link.together import all_or_cancel
from ..mission import Mission, load_mission, with_loop_latency
from ..mission.feasibility import omega_max_of
from .clock import Clock, LoopClock
from .failsafe import GcsLossFailsafe
from .landing import LandingReport, bring_down
from .loop_stats import LiveSnapshot, LoopStats
from .options import FlyOptions
from .overload import OverloadWatch
from .phases import Phase, PhaseMachine
from .startup import delivered_fraction, link_round_trip_s, request_telemetry, take_off
from .status import StatusPrinter, format_status, group_errors, min_separation
from .takeover import (
    TAKEOVER_JSON,
    Found,
    LastState,
    TakeoverError,
    TakeoverRecord,
    TakeoverVehicle,
    flying_mask,
    last_state,
    match_vehicles,
    mission_digest,
    next_resume_dir,
    read_takeover,
    write_takeover,
)

if TYPE_CHECKING:
    from ..control import SwarmController

__all__ = ["MissionRunner"]

FloatArray = NDArray[np.float64]

_FLYING_MODE = {AutopilotKind.ARDUPILOT: "GUIDED", AutopilotKind.PX4: "OFFBOARD"}
_HOLD_MODE = {AutopilotKind.ARDUPILOT: "BRAKE", AutopilotKind.PX4: "HOLD"}
_PX4_STREAM_S = 1.5  # PX4 enters OFFBOARD only after > 1 s of setpoints at > 2 Hz
_AIRBORNE_M = 1.0  # a vehicle taken over is flying when armed and this high above its ground [m]
# Two controller steps are at least this far apart in wall time (bounds the CPU of a loop at
# speed-up, where the fleet-time spacing is short in wall time).
_MIN_STEP_WALL_S = 0.002
# A step waits for the rest of a burst of telemetry until the burst's first sample has
# waited this long [s, wall]: a simulator sends a physics step's telemetry at once, and a
# 1,000-vehicle burst takes ~3 ms to read.
_BURST_WAIT_S = 0.003


async def _take_burst(fleet: FleetLink) -> None:
    """Let the receive callbacks parse the rest of a burst of telemetry before a step.

    Yields event-loop passes while each pass brings new samples, until the first sample not
    yet taken has waited :data:`_BURST_WAIT_S` (at once if it already has: the samples that
    arrived during the previous step are served now, not one more pass later). Measured at
    1,000 UAVs (``benchmarks/closed_loop.py``, 64 sockets per poller wake-up): p99 latency
    9.0 ms with this rule, 11.3 ms with one pass always.
    """
    limit = fleet.oldest_new_sample_s() + _BURST_WAIT_S
    n = fleet.new_sample_count
    while fleet.now() < limit:
        await asyncio.sleep(0)
        m = fleet.new_sample_count
        if m == n:
            return
        n = m


class MissionRunner:
    """Fly one mission with a fleet reached through ``connect`` (see the module docstring).

    Parameters
    ----------
    mission : Mission or path
        The mission (loaded with :func:`load_mission` if a path).
    connect : endpoint strings and/or Links
        ``udp://127.0.0.1:14540-14582``, ``udpin://0.0.0.0:14550``, ``tcp://...``, ``serial://...``.
    options : FlyOptions
    status_stream : text stream, optional
        Where the status line goes (default stderr).
    on_tick : callable, optional
        Called with the runner after every tick of the setpoint loop (the MQTT bridge's hook).
    fleet_kwargs : dict, optional
        More keyword arguments of :meth:`FleetLink.connect` (its ``clock`` defaults to ours).
    clock : Clock, optional
        The ground station's monotonic clock [s] (default: the running event loop's time). The
        loop's wall-time figures and spacing read it; a test flying in simulated time injects
        the clock its event loop runs on.

    The flight's decisions (who is flown, what each is sent) are :class:`FlightKernel`'s; the
    runner schedules its steps, moves the bytes and reports. Its phases change only along
    :data:`gcs_swarm.live.phases.TRANSITIONS`.
    """

    def __init__(self, mission: Mission | str | os.PathLike[str], connect: str | Sequence[str | Link],
                 options: FlyOptions | None = None, *, status_stream: Any = None,
                 on_tick: Callable[[MissionRunner], None] | None = None,
                 fleet_kwargs: dict[str, Any] | None = None, clock: Clock | None = None) -> None:
        self.options = options or FlyOptions()
        self.mission = mission if isinstance(mission, Mission) else load_mission(Path(mission))
        self.clock: Clock = clock if clock is not None else LoopClock()
        self._connect = connect
        self._fleet_kwargs = dict(fleet_kwargs or {})
        self.on_tick = on_tick
        self._phases = PhaseMachine("connecting")
        self.events: deque[LiveEvent] = deque(maxlen=10000)
        self._new_events: list[LiveEvent] = []
        self.stats = LoopStats()
        self.fleet: FleetLink | None = None
        self.vehicles: list[FleetVehicle] = []
        self.printer = StatusPrinter(status_stream, enabled=self.options.status)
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
        if self.options.then == "continue":
            state = last_state(log / rec.flight_log, m.layout.size)
            if state.t_mission_s >= m.duration_s - 1e-6:
                raise TakeoverError(f"{log / rec.flight_log / 'flight.csv'}: the log ends at t = "
                                    f"{state.t_mission_s:.1f} s, the end of the mission: nothing to continue "
                                    "(--then home lands the fleet)")
            self.resume_state = state
        if self.log_dir is None:
            self.log_dir = next_resume_dir(log)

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

    # ------------------------------------------------------------------ events
    def _emit(self, kind: str, **fields: Any) -> None:
        clock = self.control.clock
        t = clock.now(self._fleet_now()) if clock.started and self.fleet else math.nan
        self._record(LiveEvent(t, kind, fields))

    def _record(self, ev: LiveEvent) -> None:
        self.events.append(ev)
        self._new_events.append(ev)
        self.printer.message(f"gcs-swarm: {ev}")

    def _record_control_events(self) -> None:
        for ev in self.control.take_events():
            self._record(ev)

    def drain_events(self) -> list[LiveEvent]:
        """Events since the last call (for publishers)."""
        out, self._new_events = self._new_events, []
        return out

    # ------------------------------------------------------------------ clocks
    def _fleet_now(self) -> float:
        fleet = self.fleet
        assert fleet is not None
        now = fleet.now()
        return self._fleet_time([v.session.clock.vehicle_time_s(now) for v in self._refs])

    def _clock_rate(self) -> float:
        rates = [v.session.clock.rate for v in self._refs]
        r = float(np.median(rates))
        return r if math.isfinite(r) and r > 0 else 1.0

    async def _sleep_fleet(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self._clock_rate())

    # ------------------------------------------------------------------ the sequence
    async def run(self) -> dict[str, Any] | None:
        """Fly the mission from discovery to landing; returns the flight's summary (or None
        without a log). Raises on any failure after landing (or holding) the fleet."""
        o = self.options
        log = self.log_dir
        kwargs = dict(self._fleet_kwargs)
        kwargs.setdefault("clock", self.clock.now)
        # five tries (1, 2, 4, 4, 4 s) before a command fails on silence: a lossy link's start-up
        kwargs.setdefault("command_attempts", 5)
        # a position out of reach of the mission's speed limit is flagged, not flown on
        # (gcs_swarm.link.ordering: 2 x max_speed_mps + 1 m between two samples)
        kwargs.setdefault("gate", GateLimits(max_speed_mps=self.mission.limits.max_speed_mps))
        if o.gcs_loss in ("land", "rtl"):
            # our HEARTBEAT is what keeps each vehicle's GCS-loss failsafe from firing: 20 per
            # timeout, so that a link losing 30 % of them trips it once in ~1e10 timeouts (at
            # the 1 Hz MAVLink suggests, five lost in a row would land a vehicle: 0.3^5 = 0.2 %)
            kwargs.setdefault("heartbeat_period_s", min(1.0, o.gcs_loss_timeout_s / 20.0))
        if log is not None:
            log.mkdir(parents=True, exist_ok=True)
            kwargs.setdefault("tlog", str(log / "flight.tlog"))
        if o.signing != "off" and "signing" not in kwargs:
            keys = load_keys(o.keys_file if o.keys_file is not None else default_key_path())
            kwargs["signing"] = LinkSigning(keys, o.signing)
        expected: Any = list(o.sysids) if o.sysids is not None else self.mission.layout.size
        rec = self.takeover
        if rec is not None:
            # the frames of the flight taken over: its positions mean the same here
            kwargs.setdefault("origin", rec.common_origin)
            ids = [v.sysid for v in rec.vehicles]
            if len(set(ids)) == len(ids):
                expected = ids
        try:
            async with FleetLink.connect(self._connect, expected=expected, forward=o.forward,
                                         **kwargs) as fleet:
                self.fleet = fleet
                try:
                    await self._prepare()
                    # the vehicles' own failsafe for a dead ground station, before they fly
                    await self.failsafe.apply(self.vehicles, self._kinds)
                    if rec is not None:  # a landing restores what the vehicles had before the first flight
                        self._adopt_failsafe(rec)
                    self._write_takeover()
                    resume_at = None
                    # an operator's abort takes effect in every phase, not only in the mission
                    if rec is None:
                        if self._abort is None:
                            await self._take_off()
                    elif self._abort is None:
                        if self.resume_state is not None and o.predict:
                            await self._retime_resume()  # before the fleet is taken back
                        await self._take_over()
                        if self.resume_state is not None:
                            resume_at = self.resume_state.t_mission_s
                    if self._abort is None:
                        await self._form_up()
                    while self._abort is None and (rec is None or o.then == "continue"):
                        await self._fly_mission(resume_at)
                        resume_at = None
                        if self._next_mission is None:
                            break
                        self._start_next_mission()
                    await self._finish(self._abort or o.on_exit)
                    self._phases.go("done")
                except BaseException as exc:
                    if self.phase != "done":
                        self._phases.go("failed")
                    await self._emergency(exc)
                    raise
                finally:
                    self._close_recorder()
        finally:
            self.printer.close()
        return self.summary

    async def _prepare(self) -> None:
        o = self.options
        fleet = self.fleet
        assert fleet is not None
        n = self.mission.layout.size
        self.printer.message(f"gcs-swarm: discovering {n} vehicles on {self._describe_links()}")
        vehicles = await fleet.discover(timeout_s=o.discover_timeout_s)
        if len(vehicles) != n:
            raise FlightError(f"mission {self.mission.name} needs {n} vehicles, discovery found "
                              f"{len(vehicles)}: {', '.join(v.name for v in vehicles[:20])}")
        generic = [v.name for v in vehicles if v.session.autopilot not in _FLYING_MODE]
        if generic:
            raise FlightError(f"not an ArduPilot or PX4 autopilot (HEARTBEAT.autopilot): {generic}")
        self.vehicles = vehicles
        self._phases.go("preparing")
        await request_telemetry(fleet, o.rate_hz, message=self.printer.message)  # lost ACKs survived
        await fleet.wait_ready(timeout_s=o.ready_timeout_s)
        # the fleet's clock: a few vehicles' clocks (their sessions'; a reorder keeps them)
        self._refs = vehicles[: min(5, n)]
        now = fleet.now()
        self._fleet_time = FleetTime([v.session.clock.vehicle_time_s(now) for v in self._refs])
        await self._check_telemetry()
        # Start from where the vehicles are: the launch grid is laid over the fleet and, unless
        # --sysids fixed the roles, each vehicle takes the uav whose launch point is nearest
        # (minimum sum of squares: paths that do not cross). The mission frame's origin is the
        # leader's start point on the ground.
        st = fleet.state()
        rec = self.takeover
        if rec is not None:  # which vehicle each uav of the flight taken over was
            order = np.asarray(await self._match_takeover(rec), dtype=np.int64)
            origin_ne = np.zeros(2)
        else:
            order, origin_ne = launch_assignment(st.pos_ned_m[:, :2], self.mission.start_ned_m[:, :2],
                                                 keep_order=o.sysids is not None)
        reordered = not np.array_equal(order, np.arange(n))
        if reordered:
            self.vehicles = vehicles = fleet.reorder(order.tolist())
            st = fleet.state()
        # every kind is ArduPilot or PX4 from here on (checked just above)
        self._kinds: list[AutopilotKind] = [k for v in vehicles if (k := v.session.autopilot) is not None]
        self._flying_modes = [_FLYING_MODE[k] for k in self._kinds]
        if rec is not None and rec.loop_latency_s > self.mission.loop_latency_s:
            # the stage clocks the flight was flown on (re-planned for its autopilots and link)
            self.mission = await asyncio.to_thread(with_loop_latency, self.mission, rec.loop_latency_s)
            self.control.set_mission(self.mission)
        await self._plan_for_autopilots()
        if rec is None and o.predict:
            await self._predict()
        if rec is not None:
            offset_m = np.array(rec.offset_ned_m)
            ground_z = np.array([v.ground_z_m for v in rec.vehicles])
            self._ground_m = np.column_stack([st.pos_ned_m[:, :2] - offset_m[:2], ground_z])
            self._check_airborne(st.pos_ned_m - offset_m)
            self._emit("assigned", vehicles=n, reordered=reordered, by="takeover record",
                       order=[v.name for v in vehicles][:50])
        else:
            offset_m = np.array([origin_ne[0], origin_ne[1], st.pos_ned_m[0, 2]])
            self._ground_m = st.pos_ned_m - offset_m
            travel = np.linalg.norm(self._ground_m[:, :2] - self.mission.start_ned_m[:, :2], axis=1)
            self._emit("assigned", vehicles=n, reordered=reordered,
                       max_to_launch_m=round(float(travel.max()), 2),
                       order=[v.name for v in vehicles][:50])
        self.stats.setpoints = np.zeros(n, dtype=np.int64)
        self.policy = FlightKernel(self.control, names=[v.name for v in vehicles], flying_modes=self._flying_modes,
                                 px4=np.array([k is AutopilotKind.PX4 for k in self._kinds]),
                                 offset_ned_m=offset_m, rate_hz=o.rate_hz, stale_s=o.stale_s,
                                 setpoints=o.setpoints, px4_drag_per_s=o.px4_drag_per_s)
        kinds = sorted({k.value for k in self._kinds})
        self._emit("fleet_ready", vehicles=n, autopilots="/".join(kinds),
                   sysids=_id_ranges([v.sysid for v in vehicles]))

    async def _plan_for_autopilots(self) -> None:
        """Re-plan the mission for the slowest autopilot of the fleet: the time-scaling cap
        allows for its loop delay (:data:`gcs_swarm.control.timescale.AUTOPILOT_LOOP_LATENCY_S`;
        PX4 answers later than ArduCopter). A stage that cannot meet its deadline with the lower
        cap refuses the flight here, before take-off (InfeasibleStageError names it)."""
        autopilot_s = max(AUTOPILOT_LOOP_LATENCY_S.get(k.value, LOOP_LATENCY_S) for k in self._kinds)
        rtt = self.stats.link_round_trip_s  # measured in the telemetry check
        latency = loop_latency_for(autopilot_s, rtt)
        mission = self.mission
        if abs(latency - mission.loop_latency_s) < 1e-9 or mission.spec.control.omega_max_rad_s is not None:
            return
        before = omega_max_of(mission)
        slow_link = latency > autopilot_s
        reason = "autopilot loop delay" + (" and link round trip" if slow_link else "")
        if slow_link:
            self.printer.message(f"gcs-swarm: the link's round trip is {rtt:.2f} s (vehicle time): the mission "
                                 f"is re-planned for {latency:.2f} s of loop delay (slower convergence)")
        # the closed-loop check takes a second or two, before take-off (no setpoint stream yet):
        # in a thread, so that the links' timers at least get the GIL between its NumPy calls
        try:
            self.mission = await asyncio.to_thread(with_loop_latency, mission, latency)
        except InfeasibleStageError as exc:
            if not slow_link:
                raise
            raise FlightError(f"the link's round trip ({rtt:.2f} s, vehicle time) needs the mission re-planned "
                              f"for {latency:.2f} s of loop delay, and then it cannot be flown: {exc}") from exc
        self.control.set_mission(self.mission)
        self._emit("replanned", reason=reason, loop_latency_s=round(latency, 3),
                   round_trip_s=round(rtt, 3) if math.isfinite(rtt) else None,
                   omega_max_rad_s=round(omega_max_of(self.mission), 3), was_rad_s=round(before, 3))

    async def _retime_resume(self) -> None:
        """A takeover re-checks what is left of the mission before it flies it: in memory, from
        where the log ended (the form-up flies the fleet there, at rest), on every found
        autopilot's model over the link as measured, at the mission's pace and, where that
        misses, at half and a quarter of it; the slowest pace needed is flown (event
        ``rechecked``), and a mission no pace can finish is refused naming why."""
        from ..flight.fly import LinkDelay
        from ..flight.predict import predict_flight

        state, rec = self.resume_state, self.takeover
        assert state is not None and rec is not None
        rtt = self.stats.link_round_trip_s
        half = min(1.0, 0.5 * rtt) if math.isfinite(rtt) else 0.0
        plants = sorted({"px4" if k is AutopilotKind.PX4 else "arducopter" for k in self._kinds})
        why = ""
        for pace in (1.0, 0.5, 0.25):
            ok = True
            for plant in plants:
                _, result = await asyncio.to_thread(
                    predict_flight, self.mission, plant, replan=False, link=LinkDelay(half, half),
                    start_ned_m=state.pos_ned_m, resume_at_s=state.t_mission_s, pace=pace, perm=rec.perm)
                if not result.ok:
                    ok, why = False, f"{plant}: " + "; ".join(r.message for r in result.refusals[:3])
                    break
            if ok:
                self._resume_pace = pace
                self._emit("rechecked", t_mission_s=round(state.t_mission_s, 3), pace=pace,
                           autopilots="/".join(plants))
                if pace < 1.0:
                    self.printer.message(f"gcs-swarm: what is left of the mission misses its deadlines at its own "
                                         f"pace from where the log ended; flown at {pace:g} of it")
                return
        raise FlightError(f"what is left of the mission from t = {state.t_mission_s:.1f} s cannot be flown from where "
                          f"the log ended, even at a quarter of its pace ({why}); --then home lands the fleet")

    async def _predict(self) -> None:
        """Fly the mission in memory on the model of every autopilot the fleet has, from where
        the form-up puts it, over the link as measured (the closed-loop prediction ``gcs-swarm
        check`` prints), before anything takes off; refuse, naming every problem, what would
        not fly."""
        from ..flight.fly import LinkDelay
        from ..flight.predict import predict_flight

        # the link as measured (half the round trip each way, in vehicle time)
        rtt = self.stats.link_round_trip_s
        half = min(1.0, 0.5 * rtt) if math.isfinite(rtt) else 0.0
        link = LinkDelay(telemetry_s=half, setpoint_s=half)
        plants = sorted({"px4" if k is AutopilotKind.PX4 else "arducopter" for k in self._kinds})
        for plant in plants:
            _, result = await asyncio.to_thread(predict_flight, self.mission, plant, replan=False, link=link)
            worst = max(result.stages, key=lambda p: p.residual_m)
            self._emit("predicted", autopilot=plant, worst_deadline_err_m=round(worst.residual_m, 3),
                       stage=worst.name, min_separation_m=round(min(p.min_separation_m for p in result.stages), 2),
                       admitted=result.ok)
            if not result.ok:
                lines = "; ".join(r.message for r in result.refusals[:5])
                more = f" (+{len(result.refusals) - 5} more)" if len(result.refusals) > 5 else ""
                raise FlightError(f"the mission would not fly on {plant} (its closed-loop prediction over this link, "
                                  f"round trip {2 * half:.2f} s, as gcs-swarm check --autopilot {plant} predicts it): "
                                  f"{lines}{more}")

    def _launch_at_altitude(self) -> FloatArray:
        """The mission's launch grid at its altitude [m; mission NED] (N, 3): where a fleet forms up
        before the mission, or is brought home to."""
        m = self.mission
        return np.column_stack([m.start_ned_m[:, :2], np.full(m.layout.size, -m.altitude_m)])

    # ---------------------------------------------------------------- taking a fleet over
    async def _match_takeover(self, rec: TakeoverRecord) -> list[int]:
        """``order[i]``: the discovered vehicle that is uav ``i`` of the flight taken over
        (:func:`gcs_swarm.live.takeover.match_vehicles`; same autopilot required)."""
        # the hardware ids: AUTOPILOT_VERSION was asked for with the telemetry
        deadline = self._fleet_now() + 5.0
        while any(v.session.version is None for v in self.vehicles) and self._fleet_now() < deadline:
            await self._sleep_fleet(0.2)
        found = [Found(name=v.name, sysid=v.sysid, compid=v.key[2], link=v.key[0],
                       hardware_id=v.session.version.hardware_id if v.session.version is not None else "",
                       origin=(o.lat_deg, o.lon_deg, o.alt_m) if (o := v.session.origin) is not None else None)
                  for v in self.vehicles]
        order, notes = match_vehicles(rec, found)
        for note in notes:
            self.printer.message(f"gcs-swarm: {note}")
        kinds = [self.vehicles[k].session.autopilot for k in order]
        bad = [f"uav {i} ({self.vehicles[k].name}) is {kind.value if kind else 'unknown'}, the flight flew "
               f"{rec.vehicles[i].autopilot}" for i, (k, kind) in enumerate(zip(order, kinds, strict=True))
               if kind is None or kind.value != rec.vehicles[i].autopilot]
        if bad:
            raise TakeoverError("cannot take the fleet over: " + "; ".join(bad[:10]))
        return order

    def _check_airborne(self, pos_ned_m: FloatArray) -> None:
        """Who of a fleet taken over is flying (``pos_ned_m`` [m; mission NED]; see
        :func:`~gcs_swarm.live.takeover.flying_mask`)."""
        armed = np.array([bool(v.heartbeat is not None and v.heartbeat.armed) for v in self.vehicles])
        flying, note = flying_mask(self._ground_m[:, 2], pos_ned_m[:, 2], armed, [v.name for v in self.vehicles],
                                   then=self.options.then, airborne_m=_AIRBORNE_M)
        self._grounded = ~flying
        if note:
            self.printer.message(f"gcs-swarm: {note}")

    def _adopt_failsafe(self, rec: TakeoverRecord) -> None:
        """The values a landing restores are those the vehicles had before the first flight set
        its failsafe (they now hold that flight's, which :meth:`GcsLossFailsafe.apply` just read)."""
        for v, rv in zip(self.vehicles, rec.vehicles, strict=True):
            if rv.failsafe_before:
                self.failsafe.saved[v.name] = dict(rv.failsafe_before)

    def _write_takeover(self) -> None:
        """Write (or update) the log's takeover record (:mod:`gcs_swarm.live.takeover`)."""
        fleet, policy = self.fleet, self.policy
        if self.log_dir is None or fleet is None or policy is None or fleet.frame.origin is None:
            return
        rec_dir = self._recorder.log_dir if self._recorder is not None else self.log_dir
        perm = self.ctrl.assignment
        vehicles = tuple(TakeoverVehicle(
            uav=i, sysid=v.sysid, compid=v.key[2], link=v.key[0], autopilot=self._kinds[i].value,
            hardware_id=v.session.version.hardware_id if v.session.version is not None else "",
            origin=(o.lat_deg, o.lon_deg, o.alt_m) if (o := v.session.origin) is not None else None,
            failsafe_before=dict(self.failsafe.saved.get(v.name, {})), ground_z_m=float(self._ground_m[i, 2]))
            for i, v in enumerate(self.vehicles))
        lat, lon, alt = fleet.frame.origin
        record = TakeoverRecord(
            mission_name=self.mission.name, mission_sha256=mission_digest(self.mission),
            loop_latency_s=float(self.mission.loop_latency_s), common_origin=(float(lat), float(lon), float(alt)),
            offset_ned_m=(float(policy.offset_ned_m[0]), float(policy.offset_ned_m[1]), float(policy.offset_ned_m[2])),
            vehicles=vehicles, perm=tuple(int(p) for p in perm) if perm is not None else None,
            flight_log=os.path.relpath(rec_dir, self.log_dir), signing=self.options.signing)
        try:
            write_takeover(self.log_dir, record)
        except OSError as exc:  # the flight goes on; only a takeover would miss it
            self.printer.message(f"gcs-swarm: could not write {self.log_dir / TAKEOVER_JSON}: {exc}")

    async def _take_over(self) -> None:
        """Take the flying vehicles back from their own failsafes: a hold where each is, inside
        the collision guard, then GUIDED / OFFBOARD (confirmed in HEARTBEAT); the form-up target
        is the log's last tick (``continue``) or the launch grid at altitude (``home``)."""
        fleet = self.fleet
        assert fleet is not None and self._grounded is not None
        self._phases.go("takeover")
        control, policy = self.control, self._live_policy()
        up = ~self._grounded
        here = fleet.state().pos_ned_m - policy.offset_ned_m
        here = np.where(np.isfinite(here), here, self._ground_m)
        # what their own failsafes made of them, for the operator (before anything is sent)
        found = sorted({v.heartbeat.mode for v in self.vehicles if v.heartbeat is not None and up[v.index]})
        control.hold_ned_m = here.copy()
        policy.stream_mask = up.copy()
        self._start_loop()
        px4 = np.array([k is AutopilotKind.PX4 for k in self._kinds])
        # PX4 enters OFFBOARD only after a second of setpoints; ArduPilot takes them once in GUIDED
        await self._sleep_fleet(_PX4_STREAM_S if (px4 & up).any() else 2.0 / self.options.rate_hz)
        self._check_loop()
        todo = [v for v in self.vehicles if up[v.index]]
        await self._guarded(all_or_cancel(*(v.set_mode(self._flying_modes[v.index]) for v in todo)))
        target = self.resume_state.pos_ned_m.copy() if self.resume_state is not None else self._launch_at_altitude()
        control.target_ned_m = np.where(up[:, None], target, here)
        control.hold_ned_m = None
        policy.stream_mask = None  # from now on the health tracker decides
        state = self.resume_state
        self._emit("taken_over", vehicles=len(todo), not_flying=int((~up).sum()), modes_found="/".join(found),
                   then=self.options.then, t_mission_s=round(state.t_mission_s, 3) if state is not None else None,
                   stage=state.stage_name if state is not None else None)

    def _describe_links(self) -> str:
        c = self._connect
        items = [c] if isinstance(c, str) else [getattr(x, "name", x) for x in c]
        text = ", ".join(str(x) for x in items)
        return text if len(text) < 200 else text[:200] + "..."

    async def _check_telemetry(self) -> None:
        """Watch the telemetry for two seconds of fleet time: every vehicle must report at
        (at least half) the requested rate, and none may fall silent for as long as would mark
        it lost.

        The rate is judged by the samples that arrived (flown on or not: a reordering link
        makes the ordering gate drop many as overtaken), not by the largest gap seen: a gap
        can be the ground station's own scheduling (the samples wait in the socket buffer and
        all arrive), while a missing interval request shows as too few samples. It is the rate
        the vehicle *sends*: the samples that arrived over the fraction of its frames that
        arrived (by MAVLink sequence numbers). A vehicle at its default rate is refused; one
        that sends at the rate over a lossy link flies, and the operator is told of the loss."""
        fleet = self.fleet
        assert fleet is not None
        rate = self.options.rate_hz
        window_s = 2.0
        limit = max(5.0 / rate, self.options.stale_s)
        first = fleet.state()
        # the counters of the parser that receives each vehicle (the session's codec only sends)
        rx = [fleet.demux.rx_stats(v.key) for v in self.vehicles]
        stats0 = [(s.messages, s.lost) for s in rx]
        t0 = self._fleet_now()
        worst = np.zeros(len(self.vehicles))
        next_sync = t0
        while self._fleet_now() - t0 < window_s:
            if self._fleet_now() >= next_sync:  # round trips for the cap (_plan_for_autopilots)
                fleet.sync_clocks()
                next_sync += window_s / 8
            await self._sleep_fleet(1.0 / rate)
            st = fleet.state()
            age = st.rx_age_s * (st.clock_rate if st.clock_rate is not None else 1.0)
            worst = np.fmax(worst, np.where(np.isfinite(age), age, np.inf))
        last = fleet.state()
        self.stats.link_round_trip_s = link_round_trip_s(
            [v.session.round_trips_s for v in self.vehicles], last.clock_rate if last.clock_rate is not None else 1.0)
        # every sample that arrived is one the vehicle sent, also those the ordering gate did
        # not fly on (overtaken by a newer one over a reordering link, or out of reach)
        arrived = last.samples - first.samples
        for name in ("stale_dropped", "position_jumps"):
            a, b = getattr(first, name), getattr(last, name)
            if a is not None and b is not None:
                arrived = arrived + (b - a)
        got = arrived / (self._fleet_now() - t0)
        delivered = np.array([delivered_fraction(fleet.demux.rx_stats(v.key), m0, l0)
                              for v, (m0, l0) in zip(self.vehicles, stats0, strict=True)])
        sent = got / np.maximum(delivered, 0.05)
        slow = np.flatnonzero(sent < 0.5 * rate)
        if slow.size:
            names = ", ".join(f"{self.vehicles[i].name} ({got[i]:.1f} Hz, {100 * (1 - delivered[i]):.0f} % of "
                              f"its frames lost)" for i in slow[:10])
            raise FlightError(f"LOCAL_POSITION_NED was requested at {rate:g} Hz but arrives slower "
                              f"on {slow.size} vehicle(s): {names}")
        lossy = np.flatnonzero(got < 0.5 * rate)
        if lossy.size:
            names = ", ".join(f"{self.vehicles[i].name} ({got[i]:.1f} Hz, {100 * (1 - delivered[i]):.0f} % lost)"
                              for i in lossy[:10])
            self.printer.message(f"gcs-swarm: LOCAL_POSITION_NED is sent at {rate:g} Hz but the link loses "
                                 f"much of it on {lossy.size} vehicle(s): {names}")
        bad = np.flatnonzero(worst > limit)
        if bad.size:
            names = ", ".join(f"{self.vehicles[i].name} ({worst[i]:.2f} s)" for i in bad[:10])
            raise FlightError(f"LOCAL_POSITION_NED was requested at {rate:g} Hz but was older than "
                              f"{limit:.2f} s (vehicle time) on {bad.size} vehicle(s): {names}")

    # ---------------------------------------------------------------- take-off and form-up
    async def _take_off(self) -> None:
        fleet = self.fleet
        assert fleet is not None
        o = self.options
        self._phases.go("takeoff")
        alt = self.mission.altitude_m
        n = len(self.vehicles)
        # form up on the mission's launch grid at altitude: the start its first stage was checked
        # for (a fleet that took off elsewhere is brought there inside the collision guard)
        control, policy = self.control, self._live_policy()
        control.target_ned_m = self._launch_at_altitude()
        offset_m = policy.offset_ned_m
        px4 = np.array([k is AutopilotKind.PX4 for k in self._kinds])
        ardu = ~px4
        if px4.any():
            # PX4: a setpoint stream first (hold where it stands), then OFFBOARD, then arm.
            control.hold_ned_m = self._ground_m.copy()
            policy.stream_mask = px4.copy()
            self._start_loop()
            await self._sleep_fleet(_PX4_STREAM_S)
            self._check_loop()
        ap = [v for v, a in zip(self.vehicles, ardu, strict=True) if a]
        p4 = [v for v, p in zip(self.vehicles, px4, strict=True) if p]

        async def ardupilot(v: FleetVehicle) -> None:
            await v.set_mode("GUIDED")
            await v.arm(mode="GUIDED", timeout_s=o.arm_timeout_s)
            # climb from its own ground to the mission altitude above the leader's start
            def climbing() -> bool:
                z = fleet.state().pos_ned_m[v.index, 2] - offset_m[2]
                return bool(z < self._ground_m[v.index, 2] - 0.3)

            # retried until it climbs (a lost ACK is not a failure: gcs_swarm.live.startup)
            await take_off(v, max(1.0, alt + float(self._ground_m[v.index, 2])), mode="GUIDED",
                           climbing=climbing, arm_timeout_s=o.arm_timeout_s)

        async def px4_vehicle(v: FleetVehicle) -> None:
            await v.set_mode("OFFBOARD")
            await v.arm(mode="OFFBOARD", timeout_s=o.arm_timeout_s)

        # one failure cancels the rest (nothing of a failed start-up reaches a vehicle that lands)
        await self._guarded(all_or_cancel(*(ardupilot(v) for v in ap), *(px4_vehicle(v) for v in p4)))
        self._emit("armed", vehicles=n)
        if px4.any():  # the PX4 stream climbs them now
            control.hold_ned_m = None
        if ap:
            # ArduPilot climbs on its own take-off; wait before streaming (a setpoint would
            # replace the take-off target). PX4 vehicles climb meanwhile with the form-up law.
            idx = np.array([v.index for v in ap])
            deadline = self._fleet_now() + o.formup_timeout_s
            while self._abort is None:
                self._check_loop()
                z = fleet.state().pos_ned_m[idx, 2] - offset_m[2]
                if np.all(z <= -alt + 1.0):
                    break
                if self._fleet_now() > deadline:
                    low = [f"{ap[k].name} ({-z[k]:.1f} m)" for k in np.flatnonzero(z > -alt + 1.0)[:10]]
                    raise FlightError(f"take-off: not at {alt:g} m after {o.formup_timeout_s:g} s: {low}")
                await self._sleep_fleet(0.25)
        policy.stream_mask = None  # from now on the health tracker decides
        self._start_loop()

    async def _form_up(self) -> None:
        o = self.options
        self._phases.go("formup")
        target = self.control.target_ned_m
        assert target is not None  # set by _take_off
        deadline = self._fleet_now() + o.formup_timeout_s
        tol_m = o.formup_tol_m
        if self.resume_state is not None:
            # a takeover continues mid-stage, where the formation's error is already small: its
            # deadline is near, so each vehicle starts within half its tolerance of where the
            # log ended (a leader 0.5 m off its route missed the next deadline by 0.15 m)
            tol_m = min(tol_m, 0.5 * self.mission.deadline_tolerance_m)
        while self._abort is None:
            self._check_loop()
            snap = self._snapshot
            if snap is not None and snap.phase == "formup":
                ok = settled(snap.pos_ned_m, snap.vel_ned_mps, target, tol_m=tol_m, speed_tol_mps=0.3)
                # a fleet taken over to be brought home leaves those not flying where they are
                left = self._grounded if self._grounded is not None else np.zeros(len(ok), dtype=bool)
                ok |= left
                if ok.all() and (snap.flying | left).all():
                    break
                if self._fleet_now() > deadline:
                    d = np.linalg.norm(snap.pos_ned_m - target, axis=1)
                    bad = np.flatnonzero(~ok | ~snap.flying)
                    names = ", ".join(f"uav {i} ({self.vehicles[i].name}) {d[i]:.1f} m, "
                                      f"{self.health.condition[i].value}" for i in bad[:10])
                    raise FlightError(f"form-up: {bad.size} vehicle(s) not at their start point within "
                                      f"{tol_m:g} m after {o.formup_timeout_s:g} s: {names}")
            await self._sleep_fleet(0.1)
        if self._abort is None:
            self._emit("formed_up", altitude_m=self.mission.altitude_m)

    # ---------------------------------------------------------------- the mission
    async def _fly_mission(self, resume_at_s: float | None = None) -> None:
        """Fly the mission from its start, or from mission time ``resume_at_s`` [s] (a fleet
        taken over: the clock ramps up from rest, :meth:`ControlPolicy.resume_mission`)."""
        self._next_mission = None
        rec = self.takeover
        if resume_at_s is not None and rec is not None and rec.perm is not None:
            self.ctrl.adopt_assignment(rec.perm)  # the slots the flight taken over flew
        self._open_recorder()
        if resume_at_s is None:
            self.control.start_mission(self._fleet_now())
        else:
            self.control.resume_mission(self._fleet_now(), resume_at_s)
            if self._resume_pace < 1.0:  # re-timed: what is left is flown slower
                self.control.clock.retime(self._fleet_now(), self._resume_pace)
                self._live_policy().governor.base_rate = self._resume_pace
        self._phases.go("mission")
        self._emit("mission_start", mission=self.mission.name, duration_s=self.mission.duration_s,
                   **({"resumed_at_s": round(resume_at_s, 3)} if resume_at_s is not None else {}))
        while True:
            self._check_loop()
            if self._abort is not None or self._next_mission is not None:
                return
            if self.control.clock.now(self._fleet_now()) >= self.mission.duration_s:
                break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._abort_event.wait(), 0.05)
        self._emit("mission_end", mission=self.mission.name)

    def _open_recorder(self) -> None:
        self._close_recorder()
        if self.log_dir is None:
            return
        d = self.log_dir if self._missions_flown == 0 else self.log_dir / f"{self._missions_flown + 1}-{self.mission.name}"
        self._recorder = FlightRecorder(d, self.mission.layout, sysid=[v.sysid for v in self.vehicles],
                                        plan=self.ctrl.plan())
        self._plan_written = False
        self._missions_flown += 1

    def _close_recorder(self) -> None:
        rec, self._recorder = self._recorder, None
        if rec is None:
            return
        policy = self._live_policy()
        follow = policy.follow
        live = self.stats.as_dict() | {
            "lost_events": int(policy.health.lost_count.sum()),
            # link anomalies: positions dropped as older than the newest, flagged as jumps
            "stale_dropped": sum(v.session.stale_dropped for v in self.vehicles),
            "position_jumps": sum(v.session.position_jumps for v in self.vehicles),
            # frames with a fleet vehicle's system id refused by MAVLink signing (forged,
            # replayed, unsigned where its key requires a signature)
            "signing": self.options.signing,
            "signature_failures": self._signature_failures(),
            # and everything else the link refused (bad frames, duplicates, intruders, strays)
            "link_anomalies": (self.fleet.protocol.link_anomalies().as_dict()
                               if self.fleet is not None else None),
            "vehicles": [{"uav": i, "name": v.name, "sysid": v.sysid, "autopilot": self._kinds[i].value,
                          "condition": policy.health.condition[i].value,
                          "stale_dropped": v.session.stale_dropped, "position_jumps": v.session.position_jumps,
                          "signature_failures": self._signature_failures(i),
                          "max_saturated_s": round(float(follow.worst_saturated_s[i]), 2),
                          "max_reference_lead_mps": round(float(follow.worst_lead_mps[i]), 2)}
                         for i, v in enumerate(self.vehicles)],
            "landing": self.landing.as_dict() if self.landing is not None else None,
            "resumed_from": ({"log": str(self.options.resume_from), "then": self.options.then,
                              "t_mission_s": self.resume_state.t_mission_s if self.resume_state else None,
                              "stage": self.resume_state.stage_name if self.resume_state else None}
                             if self.takeover is not None else None),
            "cannot_follow": [{"t": e.t_s, "uav": e.fields.get("uav"), "vehicle": e.fields.get("vehicle"),
                               "detail": e.fields.get("detail")} for e in self.events if e.kind == "cannot_follow"],
        }
        summary = rec.close(summarize_flight=rec.ticks > 0, extra={"live": live})  # writes summary.json
        if summary is not None:
            self.summary = summary
        if self.options.plots and rec.ticks > 1:
            from ..plotting import plot_flight
            try:
                plot_flight(rec.log_dir)
            except Exception as exc:  # a plot must not hide the flight's outcome
                self.printer.message(f"gcs-swarm: plotting failed: {exc}")

    # ---------------------------------------------------------------- the setpoint loop
    def _start_loop(self) -> None:
        if self._loop_task is None or self._loop_task.done():
            # Everything built so far (mission, controller, sessions) lives for the flight: move
            # it out of the cyclic collector's reach, so that a full collection in flight scans
            # only what the loop allocates (57 ms pauses at 1,000 UAVs before, which the
            # telemetry waited behind). Reference counting still frees everything as before;
            # _stop_loop unfreezes, so that a process flying many missions leaks no cycles.
            gc.collect()
            gc.freeze()
            self._froze_gc = True
            self._loop_task = asyncio.create_task(self._setpoint_loop(), name="gcs-swarm setpoint loop")

    async def _stop_loop(self) -> None:
        if self._froze_gc:
            self._froze_gc = False
            gc.unfreeze()
        task, self._loop_task = self._loop_task, None
        if task is not None and not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def _check_loop(self) -> None:
        task = self._loop_task
        if task is not None and task.done() and not task.cancelled() and task.exception() is not None:
            raise task.exception()  # type: ignore[misc]

    async def _guarded(self, aw: Any) -> Any:
        """Await ``aw`` but fail as soon as the setpoint loop fails."""
        fut = asyncio.ensure_future(aw)
        while True:
            done, _ = await asyncio.wait({fut}, timeout=0.1)
            if done:
                return fut.result()
            try:
                self._check_loop()
            except BaseException:
                fut.cancel()
                with contextlib.suppress(BaseException):
                    await fut
                raise

    async def _setpoint_loop(self) -> None:
        """Step the policy when telemetry arrives; send each vehicle one setpoint per sample.

        Phase-locked to the telemetry rather than to a free-running tick (whose latency is
        spread over a whole telemetry interval, p99 ~ T): the loop sleeps until a
        LOCAL_POSITION_NED arrives (:meth:`FleetLink.wait_samples`), yields one event-loop pass
        so the rest of the datagrams already in the sockets are parsed, then runs the
        controller for the whole fleet and sends setpoints only to the vehicles that reported
        since their last setpoint. So each vehicle gets one setpoint per sample, right after
        it, and the latency is the loop's own processing, not the phase between two clocks.

        Limits: two controller steps are at least ``1 / (rate_hz * substeps)`` seconds of fleet
        time (and :data:`_MIN_STEP_WALL_S` of wall time) apart, which bounds the CPU when
        samples trickle in at random phases (real fleets) at the cost of up to that much
        latency; a vehicle whose telemetry pauses still gets a setpoint every
        :data:`~gcs_swarm.flight.kernel.KEEPALIVE_PERIODS` control periods (from the extrapolated
        state) until it is marked lost. The *control frame* work (health, flight log row,
        status, the ``on_tick`` hook) runs once per control period on the fleet-time grid.
        """
        o = self.options
        period = 1.0 / o.rate_hz
        spacing = period / o.substeps
        fleet = self.fleet
        policy = self._live_policy()
        assert fleet is not None
        wall = self.clock.now
        self._overload.reset()
        t_frame = self._fleet_now()
        wall0 = wall()
        fleet0 = t_frame
        last_step = -math.inf
        last_wall = -math.inf
        while True:
            t = self._fleet_now()
            rate = self._clock_rate()
            due = policy.next_keepalive_s()
            wake_at = min(t_frame, due)  # fleet time when a step is due without new samples
            if t < wake_at and not fleet.has_new_samples():
                await fleet.wait_samples((wake_at - t) / rate)
                continue
            # a step is due: respect the minimum spacing, then take the burst in one pass
            wait = max((last_step + spacing - t) / rate, last_wall + _MIN_STEP_WALL_S - wall())
            if wait > 0:
                await asyncio.sleep(wait)
            await _take_burst(fleet)
            t = self._fleet_now()
            frame = t >= t_frame
            self._step(t, frame)
            last_step, last_wall = t, wall()
            if frame:
                late = t - t_frame
                steps = 1 + (math.floor(late / period) if late > period else 0)
                self.stats.skipped_ticks += steps - 1
                t_frame += steps * period
                if self.phase in ("formup", "mission") and self._sent_mask is not None:
                    flying = self._sent_mask
                    got = float(np.median(self.stats.setpoints[flying])) if flying.any() else math.nan
                    lags = self.stats.telemetry_lag_s
                    lag = lags[-1] if lags else math.nan
                    overload = self._overload.update(wall(), t, got, lag) if math.isfinite(got) else None
                    if overload is not None:
                        w = self._overload
                        self._emit("overloaded", setpoint_rate_fraction=round(w.rate_fraction, 3),
                                   telemetry_lag_s=round(w.lag_s, 3) if math.isfinite(w.lag_s) else None)
                        # no command can fly the swarm from here: the autopilots' own modes
                        # land (or hold) it (_emergency)
                        raise FlightError(overload)
                self.stats.fleet_s = t - fleet0
                self.stats.wall_s = wall() - wall0
                if self.on_tick is not None:
                    self.on_tick(self)
            await asyncio.sleep(0)

    def _step(self, fleet_s: float, frame: bool) -> None:
        """One step at fleet time ``fleet_s``: the policy decides, the runner sends and reports;
        ``frame``: also the once-per-period work (health, flight log, snapshot)."""
        fleet = self.fleet
        policy = self.policy
        assert fleet is not None and policy is not None
        c0 = self.clock.now()
        st = fleet.state()  # raises LinkError if the receiver died: never fly blind
        phase = self.phase
        cmd = policy.step(phase, fleet_s, st, frame=frame)
        self._sent_mask = cmd.mask
        send = cmd.send
        if send.any():
            if cmd.vel_ned_mps is not None:
                fleet.send_accel_setpoints(cmd.accel_ned_mps2, mask=send, vel_ned_mps=cmd.vel_ned_mps)
            else:
                fleet.send_accel_setpoints(cmd.accel_ned_mps2, mask=send)
        c1 = self.clock.now()
        for ev in cmd.events:
            self._record(ev)
        self._count(cmd, st, c1 - c0, fleet)
        if not frame:
            return
        self.stats.ticks += 1
        mask, age = cmd.mask, cmd.age_s
        lag = st.age_s[mask] - age[mask]
        if lag.size and np.isfinite(lag).any():
            self.stats.telemetry_lag_s.append(float(np.nanmedian(lag)))
        out = cmd.output
        if out is not None and self._recorder is not None:
            flying = cmd.flying
            rec_pos = np.where(flying[:, None], cmd.pos_ned_m, st.pos_ned_m - policy.offset_ned_m)
            self._recorder.record(cmd.t_mission_s, rec_pos, cmd.vel_meas_ned_mps, out,
                                  self.ctrl.stage_name(out.stage) or None, alive=flying)
            if not self._plan_written:  # slots are assigned on the first step of a live start
                self._recorder.set_plan(self.ctrl.plan())
                self._plan_written = True
                self._write_takeover()  # with them: what a ground station taking over needs
        self._update_snapshot(phase, cmd, st)

    def _count(self, cmd: LoopCommand, st: Any, step_s: float, fleet: FleetLink) -> None:
        """The loop's figures of one step (:class:`LoopStats`)."""
        s = self.stats
        send, fresh = cmd.send, cmd.fresh
        s.steps += 1
        s.setpoints += send
        s.keepalives += int(np.count_nonzero(send & ~fresh))
        if math.isfinite(cmd.max_gap_s):
            s.max_gap_fleet_s = max(s.max_gap_fleet_s, cmd.max_gap_s)
        s.tick_ms.append(step_s * 1e3)
        sent_fresh = send & fresh
        if sent_fresh.any():
            # from the arrival of its sample to the moment its own setpoint left
            rx_ms = (fleet.setpoint_sent_s[sent_fresh] - st.time_s + st.rx_age_s[sent_fresh]) * 1e3
            s.rx_to_send_ms.append(rx_ms.astype(np.float32))

    def _update_snapshot(self, phase: str, cmd: LoopCommand, st: Any) -> None:
        m = self.mission
        control = self.control
        policy = self._live_policy()
        t_m, pos, vel, flying, age = cmd.t_mission_s, cmd.pos_ned_m, cmd.vel_meas_ned_mps, cmd.flying, cmd.age_s
        out = cmd.output if cmd.output is not None else control.last_output
        stage = control.stage if phase == "mission" else -1
        progress = math.nan
        name = ""
        if stage >= 0 and math.isfinite(t_m):
            s = m.stages[stage]
            progress = (t_m - s.t_start_s) / s.duration_s if s.duration_s > 0 else 1.0
            name = s.name
        status_due = self.printer.due(phase)
        anomalies = None
        if status_due or self.on_tick is not None:
            gerr = group_errors(out.err_m, m.layout.group, flying) if (out is not None and stage >= 0) else []
            # computed once per frame by the kernel (form-up, mission); other phases here
            sep = cmd.min_separation_m if math.isfinite(cmd.min_separation_m) else min_separation(pos, flying)
            if self.fleet is not None:
                anomalies = self.fleet.protocol.link_anomalies()
        else:
            gerr, sep = [], math.nan
        fin = age[np.isfinite(age) & flying]
        max_age = float(fin.max()) if fin.size else math.nan
        counts = policy.health.counts() if policy.stream_mask is None else {"flying": int(flying.sum())}
        paused = control.clock.paused
        self._snapshot = LiveSnapshot(
            phase=phase, t_s=t_m, stage=stage, stage_name=name, stage_progress=progress,
            stage_count=len(m.stages), paused=paused, pos_ned_m=pos, vel_ned_mps=vel,
            flying=flying, conditions=counts, group_err_m=gerr, min_separation_m=sep,
            max_age_s=max_age, fleet_state=st,
            target_ned_m=out.target_ned_m if out is not None and stage >= 0 else None,
            link_anomalies=anomalies)
        if status_due:
            n = len(flying)
            lost = counts.get("lost", 0)
            self.printer.show(format_status(
                mission=m.name, phase=phase, t_s=t_m, duration_s=m.duration_s, stage=name,
                stage_index=stage, stages=len(m.stages), stage_progress=progress, group_err_m=gerr,
                flying=int(flying.sum()), total=n, lost=lost, excluded=n - int(flying.sum()) - lost,
                max_age_s=max_age, min_sep_m=sep, safety_radius_m=m.safety_radius_m,
                paused=paused, note=policy.follow.laggards(),
                stale_dropped=_total(getattr(st, "stale_dropped", None)),
                position_jumps=_total(getattr(st, "position_jumps", None)), anomalies=anomalies,
                signature_failures=self._signature_failures()), key=phase)

    def _signature_failures(self, index: int | None = None) -> int:
        """Frames with the fleet's system ids refused by signing so far (``index``: one vehicle's)."""
        fleet = self.fleet
        if fleet is None or fleet.signing is None or not self.vehicles:
            return 0
        counts = fleet.signature_failures()
        return int(counts.sum() if index is None else counts[index])

    def snapshot(self) -> LiveSnapshot | None:
        """The state at the last tick (None before the setpoint loop ran)."""
        return self._snapshot

    # ---------------------------------------------------------------- operator commands
    def pause(self) -> None:
        """Hold position: the mission clock stops, every vehicle holds where it is."""
        if self.phase != "mission":
            raise FlightError(f"pause: no mission is running (phase {self.phase})")
        self.control.pause(self._fleet_now())
        self._record_control_events()

    def resume(self) -> None:
        """Run the mission clock again from where it stopped.

        The swarm held still while paused, so the mission clock ramps back up (its rate from
        0 to 1) over the time the route takes to accelerate from rest to cruise speed
        (``speed_mps / accel_mps2``): the leader's reference starts again as it started the
        mission, not at cruise speed, and the formation follows without a jolt. The mission
        then ends that many seconds / 2 later than it would have."""
        if self.phase != "mission":
            raise FlightError(f"resume: no mission is running (phase {self.phase})")
        self.control.resume(self._fleet_now())
        self._record_control_events()

    def next_stage(self) -> int:
        """Jump the mission clock to the next stage's start; returns its index."""
        if self.phase != "mission":
            raise FlightError(f"next_stage: no mission is running (phase {self.phase})")
        index = self.control.next_stage(self._fleet_now())
        self._record_control_events()
        return index

    def abort(self, action: Literal["land", "rtl", "hold"] = "land") -> None:
        """Stop the mission; every vehicle lands where it is (``land``), returns to launch
        (``rtl``) or holds position in the autopilot's hold mode (``hold``)."""
        if action not in ("land", "rtl", "hold"):
            raise FlightError(f"abort: action must be 'land', 'rtl' or 'hold', got {action!r}")
        self._abort = action
        self._abort_event.set()
        self._emit("abort", action=action)

    def load_mission(self, path: str | os.PathLike[str] | Mission) -> Mission:
        """Fly another mission (same fleet size) from where the swarm is now; its frame's origin
        is the leader's current position (at its ground height). Raises MissionError / FlightError.

        Loading a file takes 0.1-0.4 s (feasibility checks): a caller inside the setpoint loop
        loads it in another process (a thread would hold the GIL) and passes the Mission."""
        mission = path if isinstance(path, Mission) else load_mission(Path(path))
        if mission.layout.size != self.mission.layout.size:
            where = mission.name if isinstance(path, Mission) else path
            raise FlightError(f"load_mission {where}: needs {mission.layout.size} vehicles, the fleet has "
                              f"{self.mission.layout.size}")
        if self.phase != "mission":
            raise FlightError(f"load_mission: no mission is running (phase {self.phase})")
        self._next_mission = mission
        self._abort_event.set()
        return mission

    def _start_next_mission(self) -> None:
        mission = self._next_mission
        policy = self._live_policy()
        assert mission is not None and self._snapshot is not None
        self._abort_event.clear()
        lead = self._snapshot.pos_ned_m[0]
        if np.isfinite(lead).all():
            policy.offset_ned_m = policy.offset_ned_m + np.array([lead[0], lead[1], 0.0])
        self.mission = mission
        self.control.set_mission(mission)
        self._emit("mission_loaded", mission=mission.name)

    # ---------------------------------------------------------------- landing
    async def _finish(self, action: str) -> None:
        """Stop the setpoints and land (or hold / RTL) every vehicle, retried until each is
        confirmed (:func:`gcs_swarm.live.landing.bring_down`, within ``land_timeout_s``); the
        vehicles not confirmed are in :attr:`landing` and its line."""
        self._phases.go("landing")
        await self._stop_loop()
        report = await self._bring_down(action, self.options.land_timeout_s)
        if action in ("land", "rtl"):
            self._emit("landed" if action == "land" else "returned", vehicles=len(report.confirmed))
        await self.failsafe.restore(self.vehicles)
        if not report.ok:
            self.printer.message(f"gcs-swarm: {report.line}")

    async def _bring_down(self, action: str, timeout_s: float, *, wait_disarmed: bool = True) -> LandingReport:
        """Land / RTL / hold every vehicle until confirmed or ``timeout_s`` [s, fleet time]."""
        holds = [_HOLD_MODE.get(v.session.autopilot, "BRAKE") for v in self.vehicles]  # type: ignore[arg-type]
        report = await bring_down(self.vehicles, action, hold_modes=holds, deadline_s=self._fleet_now() + timeout_s,
                                  now=self._fleet_now, sleep=self._sleep_fleet, wait_disarmed=wait_disarmed)
        self.landing = report
        return report

    async def _emergency(self, exc: BaseException) -> None:
        """On any failure: no more setpoints, then land (or hold) whatever is armed (each
        retried until its mode is confirmed, for at most 30 s of fleet time)."""
        await self._stop_loop()
        if self.fleet is None or not self.vehicles:
            return
        self.printer.message(f"gcs-swarm: {type(exc).__name__}: {exc}; "
                             f"{'landing' if self.options.on_exit == 'land' else 'holding'} every vehicle")
        try:  # 30 s of fleet time; a try in flight may add its own resends (at most 45 s of ours)
            report = await asyncio.wait_for(
                asyncio.shield(self._bring_down(self.options.on_exit, 30.0, wait_disarmed=False)), 45.0)
            if not report.ok:
                self.printer.message(f"gcs-swarm: {report.line}")
        except (asyncio.CancelledError, Exception) as err:
            self.printer.message(f"gcs-swarm: land/hold commands did not finish: {err!r}")
        with contextlib.suppress(Exception):  # the disarmed get their values back; the rest keep it
            await asyncio.wait_for(asyncio.shield(self.failsafe.restore(self.vehicles)), 15.0)


def _total(counts: NDArray[np.int64] | None) -> int:
    """A per-vehicle counter of the fleet's snapshot, summed (0 when it has none)."""
    return 0 if counts is None else int(counts.sum())


def _id_ranges(ids: Sequence[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3,7"``."""
    out: list[str] = []
    start = prev = None
    for x in ids:
        if start is not None and x == prev + 1:  # type: ignore[operator]
            prev = x
            continue
        if start is not None:
            out.append(f"{start}-{prev}" if prev != start else f"{start}")
        start = prev = x
    if start is not None:
        out.append(f"{start}-{prev}" if prev != start else f"{start}")
    return ",".join(out)

