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

The runner is built in floors, one concern each, every one on those below it: its state, events
and clock (:mod:`~gcs_swarm.live.runner_base`), the flight log and the takeover record
(:mod:`~gcs_swarm.live.flight_records`), the setpoint loop (:mod:`~gcs_swarm.live.setpoint_loop`),
taking a fleet over (:mod:`~gcs_swarm.live.taking_over`), the start-up
(:mod:`~gcs_swarm.live.preflight`), take-off, form-up and the mission
(:mod:`~gcs_swarm.live.flight_phases`); this module is the top: the sequence (:meth:`MissionRunner.run`),
the operator's commands and the landing. The fly options and their checks are
:mod:`gcs_swarm.live.options`'s, the snapshot and stats the loop publishes
:mod:`gcs_swarm.live.loop_stats`'s; what a step decides is in :mod:`gcs_swarm.flight`, the
phases' table in :mod:`gcs_swarm.live.phases`, landing and start-up retries in
:mod:`~gcs_swarm.live.landing` / :mod:`~gcs_swarm.live.startup`, the takeover record, the log's
last tick and the vehicle matching in :mod:`~gcs_swarm.live.takeover`.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import FlightError, GcsSwarmError
from ..link import FleetLink, GateLimits
from ..link.signing import LinkSigning, default_key_path, load_keys
from ..mission import Mission, load_mission
from ..mission.geo import fixed_origin
from .fleet_actions import FleetActions

__all__ = ["MissionRunner"]


class MissionRunner(FleetActions):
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

    on_tick: Callable[[MissionRunner], None] | None  # the hook, called with the runner after every tick

    # ---------------------------------------------------- the sequence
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
        elif (anchor := fixed_origin(self.mission)) is not None:
            kwargs.setdefault("origin", anchor)  # the mission's origin on the Earth: positions are mission NED
        try:
            async with FleetLink.connect(self._connect, expected=expected, forward=o.forward,
                                         outputs=o.outputs,
                                         **kwargs) as fleet:
                self.fleet = fleet
                if fleet.pump.outputs is not None:  # someone tried to fly the fleet from an --out
                    fleet.pump.outputs.notify_refused(lambda out, name, src: self.printer.message(
                        f"gcs-swarm: --out {out.spec} refused {name} from system {src}"
                        + ("" if out.spec.rw else " (a read-only output; ,rw lets one command)")))
                try:
                    await self._prepare()
                    # the vehicles' own failsafe for a dead ground station, before they fly
                    await self.failsafe.apply(self.vehicles, self._kinds)
                    if rec is not None:  # a landing restores what the vehicles had before the first flight
                        self._adopt_failsafe(rec)
                    else:  # energy, battery backstop, geofence (gcs_swarm.live.field_safety)
                        await self._field_preflight()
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
                    phase = self.phase
                    if phase != "done":
                        self._phases.go("failed")
                    await self._emergency(exc, phase)
                    raise
                finally:
                    self._close_recorder()
        finally:
            self.printer.close()
        return self.summary

    # ----------------------------------------------- operator commands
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

    # --------------------------------------------------------- landing
    async def _finish(self, action: str) -> None:
        """Stop the setpoints and land (or hold / RTL) every vehicle, retried until each is
        confirmed (:func:`gcs_swarm.live.landing.bring_down`, within ``land_timeout_s``); the
        vehicles not confirmed are in :attr:`landing` and its line."""
        self._phases.go("landing")
        await self._stop_loop()
        # fleet-wide actions given meanwhile are carried out in turn (gcs_swarm.live.fleet_actions)
        report = await self._carry_out(action, self.options.land_timeout_s)
        if report.action in ("land", "rtl"):
            self._emit("landed" if report.action == "land" else "returned", vehicles=len(report.confirmed))
        await self.failsafe.restore(self.vehicles)
        await self._field_restore()
        if not report.ok:
            self.printer.message(f"gcs-swarm: {report.line}")

    async def _emergency(self, exc: BaseException, phase: str = "") -> None:
        """On any failure: no more setpoints, then land (or hold) whatever is armed (each
        retried until its mode is confirmed, for at most 30 s of fleet time); what happened
        is said in words (an interrupt, the error's own message), not as an exception's name."""
        await self._stop_loop()
        if self.fleet is None or not self.vehicles:
            return
        doing = "landing" if self.options.on_exit == "land" else "holding"
        self.printer.message(f"gcs-swarm: {_what_stopped(exc, phase)}; {doing} every vehicle")
        try:  # 30 s of fleet time; a try in flight may add its own resends (at most 45 s of ours)
            report = await asyncio.wait_for(
                asyncio.shield(self._bring_down(self.options.on_exit, 30.0, wait_disarmed=False)), 45.0)
            if not report.ok:
                self.printer.message(f"gcs-swarm: {report.line}")
        except TimeoutError:
            self.printer.message(f"gcs-swarm: {doing} was not confirmed within 45 s; check every vehicle")
        except asyncio.CancelledError:
            self.printer.message(f"gcs-swarm: {doing} was interrupted before every vehicle confirmed it; "
                                 "check every vehicle")
        except Exception as err:
            self.printer.message(f"gcs-swarm: {doing} failed ({_what_stopped(err, phase)}); check every vehicle")
        with contextlib.suppress(Exception):  # the disarmed get their values back; the rest keep it
            await asyncio.wait_for(asyncio.shield(self.failsafe.restore(self.vehicles)), 15.0)
        with contextlib.suppress(Exception):
            await asyncio.wait_for(asyncio.shield(self._field_restore()), 15.0)


def _what_stopped(exc: BaseException, phase: str) -> str:
    """Why the flight stopped, for the operator: an interrupt (Ctrl-C, SIGTERM: the task
    cancelled) in which phase, our own error's message, or an unexpected error with its type
    (a bug: its name helps the report)."""
    during = f" during {phase}" if phase else ""
    if isinstance(exc, (asyncio.CancelledError, KeyboardInterrupt)):
        return f"interrupted (Ctrl-C or SIGTERM){during}"
    if isinstance(exc, GcsSwarmError):
        return f"stopped{during}: {exc}"
    return f"unexpected error{during}: {type(exc).__name__}: {exc}"
