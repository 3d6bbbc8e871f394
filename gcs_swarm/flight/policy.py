"""What the controller does at one step, by phase (pure: no I/O, no clock).

:class:`ControlPolicy`: phase, fleet time and the fleet's state (mission frame) in, accelerations
out. In the mission the swarm controller flies the mission clock
(:class:`~gcs_swarm.flight.timing.MissionClock`: pause, ramped resume, jumps); before it
(take-off, form-up) and while paused, :func:`~gcs_swarm.flight.goto.goto_accel` flies every
vehicle to its target inside the controller's collision guard. The flight kernel
(:class:`gcs_swarm.flight.kernel.FlightKernel`) steps it, live and in memory alike.
"""


from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..control import SwarmController
from ..errors import ControllerError, FlightError
from .goto import goto_accel
from .timing import MissionClock

if TYPE_CHECKING:
    from ..control.controller import ControlOutput
    from ..mission import Mission

__all__ = ["FORMUP_SPEED_MPS", "GUARDED_PHASES", "ControlPolicy", "LiveEvent"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: top speed to the start points (and while paused) [m/s], under the mission's limit
FORMUP_SPEED_MPS = 3.0
# The phases in which the controller's collision guard runs around the go-to law (the take-off
# climb is left to each autopilot's own path, as it was before the policy existed).
GUARDED_PHASES = ("takeover", "formup", "mission")


@dataclass(frozen=True, slots=True)
class LiveEvent:
    """Something that happened: ``kind`` (``stage_start``, ``vehicle_lost``...), when and details."""

    t_s: float  # mission time (NaN before the mission clock runs)
    kind: str
    fields: dict[str, Any]

    def __str__(self) -> str:
        detail = " ".join(f"{k}={v}" for k, v in self.fields.items())
        when = f"t={self.t_s:.1f}s " if math.isfinite(self.t_s) else ""
        return f"{when}{self.kind} {detail}".rstrip()


class ControlPolicy:
    """The accelerations of one step, by phase (see the module docstring).

    Parameters
    ----------
    mission : Mission
        What is flown; its limits bound the go-to law.
    time_scaling : bool
        The controller's prescribed-time scaling (:class:`SwarmController`).
    clock : MissionClock, optional
        Mission time from fleet time (a new one by default). The offline flight starts it at
        fleet time 0, so that mission time *is* its fixed-step time.

    Attributes
    ----------
    target_ned_m : ndarray (N, 3) or None
        Where the go-to law flies the fleet before the mission [m; mission NED] (the start
        points at altitude).
    hold_ned_m : ndarray (N, 3) or None
        Where it holds instead (on the ground while PX4 streams; where a pause found them:
        set from the positions at the first paused step).
    stage : int
        The controller's stage at the last mission step (-1 before one).
    last_output : ControlOutput or None
        The controller's output of the last mission step.
    """

    def __init__(self, mission: Mission, *, time_scaling: bool = True, clock: MissionClock | None = None) -> None:
        self.clock = clock if clock is not None else MissionClock()
        self.target_ned_m: FloatArray | None = None
        self.hold_ned_m: FloatArray | None = None
        self._events: list[LiveEvent] = []
        self._time_scaling = time_scaling
        self.set_mission(mission)

    def set_mission(self, mission: Mission) -> None:
        """Fly ``mission`` from its first stage (a new controller; the clock is left alone)."""
        self.mission = mission
        self.ctrl = SwarmController(mission, time_scaling=self._time_scaling)
        self.stage = -1
        self.last_output: ControlOutput | None = None
        lim = mission.limits
        self._goto_speed_mps = min(FORMUP_SPEED_MPS, lim.max_speed_mps)
        self._goto_accel_mps2 = 0.5 * lim.max_accel_mps2

    # ---------------------------------------------------------------- events
    def _event(self, fleet_s: float, kind: str, **fields: Any) -> None:
        t = self.clock.now(fleet_s) if self.clock.started else math.nan
        self._events.append(LiveEvent(t, kind, fields))

    def take_events(self) -> list[LiveEvent]:
        """The events since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    # ---------------------------------------------------------------- operator commands
    def start_mission(self, fleet_s: float) -> None:
        """The mission clock reads 0 at fleet time ``fleet_s`` [s]."""
        self.stage = -1
        self.clock.start(fleet_s, 0.0)

    def resume_mission(self, fleet_s: float, t_mission_s: float) -> float:
        """Run the mission from mission time ``t_mission_s`` [s] (a fleet taken over after a
        ground-station crash, standing still where the log ended): the clock starts there paused
        and is resumed at once, ramped up from rest as after a pause (:meth:`resume`). Returns
        the ramp [s, fleet time]."""
        if not (math.isfinite(t_mission_s) and t_mission_s >= 0.0):
            raise FlightError(f"resume_mission: mission time must be a number >= 0, got {t_mission_s!r}")
        self.stage = -1
        self.clock.start(fleet_s, t_mission_s)
        self.clock.pause(fleet_s)
        self.resume(fleet_s)
        return self._resume_ramp_s()

    def _resume_ramp_s(self) -> float:
        """The time [s, fleet time] the route takes to accelerate from rest to cruise speed (at
        most 30 s): how long a resume ramps the mission clock up."""
        route = self.mission.route
        ramp = route.speed_mps / route.accel_mps2 if route.accel_mps2 > 0 else 0.0
        return min(max(ramp, 0.0), 30.0)

    def pause(self, fleet_s: float) -> bool:
        """Stop the mission clock; the fleet holds where the next step finds it. False if it
        was already paused."""
        if self.clock.paused:
            return False
        self.clock.pause(fleet_s)
        self.hold_ned_m = None  # set from the positions at the next step
        self._event(fleet_s, "paused")
        return True

    def resume(self, fleet_s: float) -> bool:
        """Run the mission clock again, its rate ramped from 0 to 1 over the time the route
        takes to accelerate from rest to cruise speed (``speed_mps / accel_mps2``, at most
        30 s): the leader's reference starts again as it started the mission, not at cruise
        speed. False if it was not paused."""
        if not self.clock.paused:
            return False
        ramp = self._resume_ramp_s()
        self.clock.resume(fleet_s, ramp_s=ramp)
        self.hold_ned_m = None
        self._event(fleet_s, "resumed", ramp_s=round(ramp, 2))
        return True

    def next_stage(self, fleet_s: float) -> int:
        """Jump the mission clock to the next stage's start; its index. Raises FlightError on
        the last stage."""
        t = self.clock.now(fleet_s)
        later = [s for s in self.mission.stages if s.t_start_s > t + 1e-9]
        if not later:
            raise FlightError(f"next_stage: {self.mission.stages[-1].name!r} is the last stage")
        self.clock.jump(fleet_s, later[0].t_start_s)
        self._event(fleet_s, "next_stage", stage=later[0].index, name=later[0].name)
        return later[0].index

    # ---------------------------------------------------------------- the step
    def accel(self, phase: str, fleet_s: float, pos_ned_m: FloatArray, vel_ned_mps: FloatArray,
              flying: BoolArray | None = None, *,
              pos_uncertainty_m: FloatArray | None = None) -> tuple[FloatArray, ControlOutput | None, float]:
        """The accelerations of one step [m/s^2; mission NED] (N, 3).

        Parameters
        ----------
        phase : str
            ``"mission"`` flies the controller on the mission clock (or holds while paused);
            any other phase flies the go-to law to :attr:`hold_ned_m` or :attr:`target_ned_m`,
            inside the collision guard in ``"formup"``.
        fleet_s : float
            Fleet time [s].
        pos_ned_m, vel_ned_mps : ndarray, shape (N, 3)
            The fleet's state [m, m/s; mission NED].
        flying : ndarray of bool, shape (N,), optional
            Who is flown (the others are obstacles); None: everyone (the offline flight).
        pos_uncertainty_m : ndarray, shape (N,), optional
            How far each position may be off [m] (old telemetry): widens its pairs' margins
            (:meth:`gcs_swarm.control.SwarmController.step`). None: exact (the offline flight).

        Returns
        -------
        accel_ned_mps2, output, t_mission_s
            The commands, the controller's output (None outside a running mission) and the
            mission time (NaN before the mission).

        Raises
        ------
        FlightError
            In the mission, nobody is flying.
        ControllerError
            The controller failed (any error in it is wrapped).
        """
        clock = self.clock
        if phase == "mission" and not clock.paused:
            t_m = clock.now(fleet_s)
            if flying is not None and not flying.any():
                raise FlightError("every vehicle is lost or out of GUIDED/OFFBOARD: stopping the mission")
            r, r_dot = clock.rate(fleet_s)
            try:
                out = self.ctrl.step(t_m, pos_ned_m, vel_ned_mps, alive=flying, time_rate=r, time_rate_dot=r_dot,
                                     pos_uncertainty_m=pos_uncertainty_m)
            except ControllerError:
                raise
            except Exception as exc:  # any controller failure stops the setpoints
                raise ControllerError(f"controller failed at t={t_m:.2f} s: {type(exc).__name__}: {exc}") from exc
            self.last_output = out
            if out.stage != self.stage:
                self.stage = out.stage
                if out.stage >= 0:
                    self._event(fleet_s, "stage_start", stage=out.stage, name=self.ctrl.stage_name(out.stage))
            return out.accel_ned_mps2, out, t_m
        t_m = math.nan
        if phase == "mission":  # paused: hold where the pause found them
            t_m = clock.now(fleet_s)
            if self.hold_ned_m is None:
                self.hold_ned_m = np.where(np.isfinite(pos_ned_m), pos_ned_m, 0.0)
        target = self.hold_ned_m if self.hold_ned_m is not None else self.target_ned_m
        if target is None:
            raise FlightError(f"phase {phase}: no target to fly to (set target_ned_m or hold_ned_m first)")
        speed = self._goto_speed_mps
        accel = goto_accel(pos_ned_m, vel_ned_mps, target, max_speed_mps=speed, max_accel_mps2=self._goto_accel_mps2)
        if phase in GUARDED_PHASES:
            # the mission's collision avoidance around it: vehicles start wherever they are and
            # their straight paths to the start points may cross (lost ones are obstacles); the
            # hold while paused keeps it too
            accel = self.ctrl.guard(pos_ned_m, vel_ned_mps, accel, alive=flying, closing_speed_mps=2.0 * speed,
                                    pos_uncertainty_m=pos_uncertainty_m)
        return accel, None, t_m


