"""The flight itself: take-off, form-up and the mission, each one phase of the runner.

:meth:`FlightPhases._take_off` (ArduPilot GUIDED, arm, NAV_TAKEOFF; PX4 a setpoint stream,
OFFBOARD, arm), :meth:`~FlightPhases._form_up` (every vehicle to its start point at altitude,
inside the collision guard) and :meth:`~FlightPhases._fly_mission` (the mission clock from the
start, or from where a flight taken over ended, until the end, an abort or another mission).
The setpoint loop flies them; these set the targets, send the commands and wait. The phases
change only along :data:`gcs_swarm.live.phases.TRANSITIONS`.
"""

from __future__ import annotations

import asyncio
import contextlib

import numpy as np

from ..autopilots import profile_for
from ..errors import FlightError
from ..flight.goto import settled
from ..link import FleetVehicle
from ..link.together import all_or_cancel
from .field_safety import FieldSafety
from .startup import take_off

__all__ = ["FlightPhases"]

class FlightPhases(FieldSafety):
    """Take-off, form-up and the mission (see the module)."""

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
        profiles = [profile_for(k) for k in self._kinds]
        streamed = np.array([p.takeoff == "stream" for p in profiles])
        commanded = ~streamed
        if streamed.any():
            # PX4: a setpoint stream first (hold where it stands), then OFFBOARD, then arm.
            control.hold_ned_m = self._ground_m.copy()
            policy.stream_mask = streamed.copy()
            self._start_loop()
            await self._sleep_fleet(max(p.mode_entry_stream_s for p in profiles if p.takeoff == "stream"))
            self._check_loop()
        ap = [v for v, a in zip(self.vehicles, commanded, strict=True) if a]
        p4 = [v for v, p in zip(self.vehicles, streamed, strict=True) if p]

        async def by_command(v: FleetVehicle) -> None:
            mode = profiles[v.index].flying_mode
            await v.set_mode(mode)
            await v.arm(mode=mode, timeout_s=o.arm_timeout_s)
            # climb from its own ground to the mission altitude above the leader's start
            def climbing() -> bool:
                z = fleet.state().pos_ned_m[v.index, 2] - offset_m[2]
                return bool(z < self._ground_m[v.index, 2] - 0.3)

            # retried until it climbs (a lost ACK is not a failure: gcs_swarm.live.startup)
            await take_off(v, max(1.0, alt + float(self._ground_m[v.index, 2])), mode=mode,
                           climbing=climbing, arm_timeout_s=o.arm_timeout_s)

        async def on_the_stream(v: FleetVehicle) -> None:
            mode = profiles[v.index].flying_mode
            await v.set_mode(mode)
            await v.arm(mode=mode, timeout_s=o.arm_timeout_s)

        # one failure cancels the rest (nothing of a failed start-up reaches a vehicle that lands)
        await self._guarded(all_or_cancel(*(by_command(v) for v in ap), *(on_the_stream(v) for v in p4)))
        self._emit("armed", vehicles=n)
        if streamed.any():  # the PX4 stream climbs them now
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
            self._field_tick()  # batteries and the fence (gcs_swarm.live.field_safety)
            if self._abort is not None or self._next_mission is not None:
                return
            if self.control.clock.now(self._fleet_now()) >= self.mission.duration_s:
                break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._abort_event.wait(), 0.05)
        self._emit("mission_end", mission=self.mission.name)
