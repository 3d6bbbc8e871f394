"""The loop policy: what the ground station commands at one step (pure: no I/O, no clock).

Two layers, both deterministic state machines that take the time as an argument (h11's shape):

* :class:`ControlPolicy` is *what the controller does*: phase, fleet time and the fleet's state
  (mission frame) in, accelerations out. In the mission the swarm controller flies the mission
  clock (:class:`~gcs_swarm.live.timing.MissionClock`: pause, ramped resume, jumps); before it
  (take-off, form-up) and while paused, :func:`~gcs_swarm.live.formup.goto_accel` flies every
  vehicle to its target inside the controller's collision guard. The offline flight
  (:func:`gcs_swarm.offline.simulate`) and the live loop both call it.
* :class:`LoopPolicy` is the live step around it: a :class:`~gcs_swarm.link.FleetTelemetry` in;
  the consistent velocity (PX4), the telemetry's age compensated, the health verdict (who is
  flown), the control policy, who gets a setpoint now (a new sample or a keepalive owed), the
  velocity reference of the ``velaccel`` setpoints and the follow monitor; a
  :class:`LoopCommand` (what to send to whom, and the events) out.

The runner (:class:`gcs_swarm.live.MissionRunner`) keeps the scheduling and the I/O: when to
step, sending, the flight log, the status line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..control import SwarmController
from ..control.feedforward import DRAG_FEEDFORWARD_PER_S, VelocityReference, lead_limit_mps
from ..errors import ControllerError, FlightError
from .estimate import ConsistentVelocity
from .following import FollowMonitor
from .formup import goto_accel
from .health import HealthTracker
from .timing import MissionClock

if TYPE_CHECKING:
    from ..control.controller import ControlOutput
    from ..link import FleetTelemetry
    from ..mission import Mission

__all__ = ["FORMUP_SPEED_MPS", "KEEPALIVE_PERIODS", "ControlPolicy", "LiveEvent", "LoopCommand", "LoopPolicy"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: top speed to the start points (and while paused) [m/s], under the mission's limit
FORMUP_SPEED_MPS = 3.0
# A vehicle whose telemetry pauses still gets a setpoint (from its extrapolated state) this
# many control periods after its last one, until it is marked lost (far under GUID_TIMEOUT 3 s
# and PX4's COM_OF_LOSS_T 1 s; more than one period so that a sample a little late does not
# draw two setpoints).
KEEPALIVE_PERIODS = 1.5
# The phases in which the controller's collision guard runs around the go-to law (the take-off
# climb is left to each autopilot's own path, as it was before the policy existed).
_GUARDED = ("takeover", "formup", "mission")
# phases whose vehicles are judged on following their commands (not the takeover's hold: a
# vehicle is still in its failsafe's mode until it is switched back)
_FOLLOWED = ("formup", "mission")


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
        if phase in _GUARDED:
            # the mission's collision avoidance around it: vehicles start wherever they are and
            # their straight paths to the start points may cross (lost ones are obstacles); the
            # hold while paused keeps it too
            accel = self.ctrl.guard(pos_ned_m, vel_ned_mps, accel, alive=flying, closing_speed_mps=2.0 * speed,
                                    pos_uncertainty_m=pos_uncertainty_m)
        return accel, None, t_m


@dataclass(frozen=True, slots=True)
class LoopCommand:
    """What one live step decided (arrays are the policy's own: read, do not keep or modify).

    Attributes
    ----------
    send : ndarray of bool, shape (N,)
        Who gets a setpoint now (a new sample since its last one, or a keepalive owed).
    fresh : ndarray of bool, shape (N,)
        Who has a new sample since its last setpoint.
    accel_ned_mps2 : ndarray, shape (N, 3)
        The acceleration to send [m/s^2; mission NED = common NED rotated by nothing]: the
        command, or its feed-forward with ``vel_ned_mps`` (rows outside ``send``: anything).
    vel_ned_mps : ndarray (N, 3) or None
        The velocity reference of ``velaccel`` setpoints [m/s; NED] (None: acceleration only,
        or nobody is sent one).
    pos_ned_m, vel_meas_ned_mps : ndarray, shape (N, 3)
        The state the step used [m, m/s; mission NED] (age-compensated; velocity consistent).
    flying : ndarray of bool, shape (N,)
        Who the controller flew (fresh telemetry and, outside the PX4 stream, healthy).
    mask : ndarray of bool, shape (N,)
        Who may get setpoints now (``send`` is within it).
    age_s : ndarray, shape (N,)
        Telemetry age [s, vehicle time] by the ground station's receive time.
    output : ControlOutput or None
        The controller's output (a running mission only).
    t_mission_s : float
        Mission time (NaN before the mission).
    max_gap_s : float
        The longest fleet time since the last setpoint among those sent now, in form-up and
        mission (NaN otherwise or when none had one).
    events : list of LiveEvent
        Health, stage and follow events of this step.
    """

    send: BoolArray
    fresh: BoolArray
    accel_ned_mps2: FloatArray
    vel_ned_mps: FloatArray | None
    pos_ned_m: FloatArray
    vel_meas_ned_mps: FloatArray
    flying: BoolArray
    mask: BoolArray
    age_s: FloatArray
    output: ControlOutput | None
    t_mission_s: float
    max_gap_s: float
    events: list[LiveEvent]


class LoopPolicy:
    """The live step (see the module docstring): a fleet state in, a :class:`LoopCommand` out.

    Parameters
    ----------
    control : ControlPolicy
    names : list of str
        Vehicle names (events, health).
    flying_modes : list of str
        Per vehicle, the mode it is flown in (``GUIDED`` / ``OFFBOARD``).
    px4 : ndarray of bool, shape (N,)
        PX4 vehicles: their velocities are made consistent with their positions
        (:class:`~gcs_swarm.live.estimate.ConsistentVelocity`) and they get ``px4_drag_per_s``.
    offset_ned_m : ndarray, shape (3,)
        The mission frame's origin in the common NED frame [m].
    rate_hz : float
        Control rate [Hz, fleet time] (keepalive period, age bound).
    stale_s : float
        Telemetry older than this [s, vehicle time] is not flown.
    setpoints : {"velaccel", "accel"}
    px4_drag_per_s : float
        Drag feed-forward of PX4 vehicles [1/s] (ArduPilot's is its own default).
    """

    def __init__(self, control: ControlPolicy, *, names: Sequence[str], flying_modes: Sequence[str],
                 px4: BoolArray, offset_ned_m: FloatArray, rate_hz: float, stale_s: float,
                 setpoints: Literal["velaccel", "accel"] = "velaccel",
                 px4_drag_per_s: float = DRAG_FEEDFORWARD_PER_S["px4"]) -> None:
        n = len(names)
        px4 = np.asarray(px4, dtype=bool)
        if len(flying_modes) != n or px4.shape != (n,):
            raise ValueError(f"LoopPolicy: {n} names, {len(flying_modes)} modes, px4 of shape {px4.shape}")
        if setpoints not in ("velaccel", "accel"):
            raise ValueError(f"LoopPolicy: setpoints must be 'velaccel' or 'accel', got {setpoints!r}")
        self.control = control
        self.rate_hz = float(rate_hz)
        self.stale_s = float(stale_s)
        self.keepalive_s = KEEPALIVE_PERIODS / self.rate_hz
        self.setpoints = setpoints
        self.offset_ned_m = np.asarray(offset_ned_m, dtype=np.float64)
        self.health = HealthTracker(list(names), list(flying_modes), stale_s=stale_s)
        lim = control.mission.limits
        drag = np.where(px4, px4_drag_per_s, DRAG_FEEDFORWARD_PER_S["ardupilot"])
        self.vref = VelocityReference(n, max_speed_mps=lim.max_speed_mps,
                                      max_lead_mps=lead_limit_mps(lim.max_accel_mps2), drag_per_s=drag)
        self.follow = FollowMonitor(list(names), max_accel_mps2=lim.max_accel_mps2,
                                    lead_limit_mps=lead_limit_mps(lim.max_accel_mps2))
        # only where the estimator is known to disagree with itself: PX4 (its SIH recordings);
        # ArduCopter's velocity and position agree, and differentiating noise gains nothing
        self._vcons_on = px4.copy()
        self._vcons = ConsistentVelocity(n)
        self._vcons_samples = np.zeros(n, dtype=np.int64)
        #: who gets setpoints outside the health verdict (the PX4 stream before arming), or None
        self.stream_mask: BoolArray | None = None
        self._flying: BoolArray | None = None  # the health verdict, per frame
        self._send_mask: BoolArray | None = None  # who could get setpoints at the last step
        #: fleet time of each one's last setpoint [s] (NaN: never) and its sample count then
        self.last_setpoint_s = np.full(n, np.nan)
        self._sp_samples = np.zeros(n, dtype=np.int64)

    def next_keepalive_s(self) -> float:
        """Fleet time [s] at which the first vehicle that gets setpoints is owed one by keepalive
        (inf: nobody)."""
        mask = self._send_mask
        if mask is None or not mask.any():
            return math.inf
        sel = self.last_setpoint_s[mask]
        return float(np.min(np.where(np.isfinite(sel), sel, -math.inf))) + self.keepalive_s

    def step(self, phase: str, fleet_s: float, st: FleetTelemetry, *, frame: bool) -> LoopCommand:
        """One step at fleet time ``fleet_s`` [s] from the fleet state ``st``; ``frame``: the
        once-per-control-period work too (health verdict, follow monitor).

        The policy assumes the command it returns is sent (it counts the setpoints)."""
        ctl = self.control
        rate_hz = self.rate_hz
        stale_s = self.stale_s
        # Staleness: ground-station time since the last sample, in vehicle seconds. (The age on
        # the vehicle's own clock also holds the link latency, but a simulator that fell behind
        # and slowed its clock makes it too large until the clock fit catches up.)
        age = st.rx_age_s * st.clock_rate if st.clock_rate is not None else st.rx_age_s
        fresh_age = np.clip(np.fmin(np.nan_to_num(st.age_s, nan=0.0), age + 2.0 / rate_hz), 0.0, stale_s)
        # the velocity of the position the controller regulates (estimators' velocities can be
        # biased against their own positions: gcs_swarm.live.estimate)
        vel = st.vel_ned_mps
        if self._vcons_on.any():
            stamps = st.stamp_s if st.stamp_s is not None else fleet_s - np.nan_to_num(st.age_s, nan=0.0)
            vel = self._vcons.update(stamps, st.pos_ned_m, vel, (st.samples > self._vcons_samples) & self._vcons_on)
            self._vcons_samples = st.samples.copy()
        # compensate the telemetry's age: where the vehicle is now, not when it reported
        pos = st.pos_ned_m + vel * fresh_age[:, None] - self.offset_ned_m
        events: list[LiveEvent] = []
        if self.stream_mask is not None:
            mask = self.stream_mask & np.isfinite(age) & (age < stale_s)
            flying = mask
        else:
            if frame or self._flying is None:
                clock = ctl.clock
                t_ev = clock.now(fleet_s) if clock.started else math.nan
                events.extend(LiveEvent(t_ev, ev.kind, {"uav": ev.uav, "vehicle": ev.name, "detail": ev.detail})
                              for ev in self.health.update(t_ev, age, st.mode, st.armed))
                self._flying = self.health.flying.copy()
            flying = self._flying & np.isfinite(age) & (age < stale_s)
            mask = flying
        self._send_mask = mask
        accel, out, t_m = ctl.accel(phase, fleet_s, pos, vel, flying)
        events.extend(ctl.take_events())
        # who gets a setpoint now: a new sample since its last setpoint, or owed a keepalive
        fresh = st.samples > self._sp_samples
        last = self.last_setpoint_s
        owed = ~(fleet_s - last < self.keepalive_s - 1e-9)  # NaN (never sent): owed
        send = mask & (fresh | owed)
        a_send = accel
        v_ref = None
        if send.any():
            a_send = np.where(send[:, None], accel, 0.0)
            if self.setpoints == "velaccel":
                # the reference moves on with what each was last sent, from its measured velocity
                v_ref, a_send = self.vref.update(fleet_s, a_send, vel, send)
                if self._vcons_on.any():
                    # sent in the autopilot's own velocity frame: it flies its estimate, which
                    # moves the position it reports at the setpoint plus the bias
                    v_ref = v_ref - np.where(self._vcons_on[:, None], self._vcons.bias_mps, 0.0)
        max_gap = math.nan
        if phase in _GUARDED:
            gap = fleet_s - last[send]
            if gap.size and np.isfinite(gap).any():
                max_gap = float(np.nanmax(gap))
        last[send] = fleet_s
        self._sp_samples[send] = st.samples[send]
        if frame and phase in _FOLLOWED:
            sat = out.saturated if (out is not None and phase == "mission") else None
            lead = self.vref.lead_mps if self.setpoints == "velaccel" else None
            t_ev = ctl.clock.now(fleet_s) if ctl.clock.started else math.nan
            events.extend(LiveEvent(t_ev, fev.kind, {"uav": fev.uav, "vehicle": fev.name, "detail": fev.detail})
                          for fev in self.follow.update(fleet_s, flying, sat, lead))
        return LoopCommand(send=send, fresh=fresh, accel_ned_mps2=a_send, vel_ned_mps=v_ref, pos_ned_m=pos,
                           vel_meas_ned_mps=vel, flying=flying, mask=mask, age_s=age, output=out,
                           t_mission_s=t_m, max_gap_s=max_gap, events=events)
