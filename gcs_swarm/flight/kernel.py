"""The flight kernel: what the ground station commands at one step (pure: no I/O, no clock).

:class:`FlightKernel` is the one step every flight takes, live over MAVLink
(:class:`gcs_swarm.live.MissionRunner`) and in memory (:func:`gcs_swarm.flight.fly.fly`, which
``gcs-swarm simulate`` and ``gcs-swarm check`` use): a :class:`~gcs_swarm.link.FleetTelemetry`
in; the consistent velocity (PX4), the telemetry's age compensated, the health verdict (who is
flown), the control policy (:class:`~gcs_swarm.flight.policy.ControlPolicy`), who gets a
setpoint now (a new sample or a keepalive owed), the velocity reference of the ``velaccel``
setpoints and the follow monitor; a :class:`LoopCommand` (what to send to whom, and the
events) out. A deterministic state machine that takes the time as an argument (h11's shape).

The runner keeps the scheduling and the I/O: when to step, sending, the flight log, the status
line; the in-memory flight keeps the plant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..autopilots import ARDUCOPTER, PX4
from ..compiled import SMALL_FLEET_MAX, min_clearance_where, separation_small, warm_up
from ..control.feedforward import VelocityReference, lead_limit_mps
from ..errors import FlightError
from .estimate import ConsistentVelocity
from .following import FollowMonitor
from .governor import BANDWIDTH, FlightGovernor, GovernorAction
from .health import HealthTracker
from .policy import GUARDED_PHASES, ControlPolicy, LiveEvent

if TYPE_CHECKING:
    from ..control.controller import ControlOutput
    from ..link import FleetTelemetry

__all__ = ["KEEPALIVE_PERIODS", "FlightKernel", "LoopCommand", "separation_and_clearance",
           "separation_and_clearance_kdtree"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# A vehicle whose telemetry pauses still gets a setpoint (from its extrapolated state) this
# many control periods after its last one, until it is marked lost (far under GUID_TIMEOUT 3 s
# and PX4's COM_OF_LOSS_T 1 s; more than one period so that a sample a little late does not
# draw two setpoints).
KEEPALIVE_PERIODS = 1.5
# phases whose vehicles are judged on following their commands (not the takeover's hold: a
# vehicle is still in its failsafe's mode until it is switched back)
_FOLLOWED = ("formup", "mission")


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
        Health, stage, follow and governor events of this step.
    min_separation_m, min_clearance_m : float
        At a control frame: the smallest distance between two vehicles one of which flies, and
        from a flying vehicle to an obstacle's surface [m] (inf: none), computed once for the
        governor, the status line and the snapshot (NaN between frames).
    closest_pair : (int, int), None or True
        At those frames, from the same search: the closest two flying vehicles ``(i, j)``,
        i < j (what the web view names), None with fewer than two flying; True when the
        closest vehicle to a flying one is not flying, or between frames (not known: whoever
        needs the flying pair finds it).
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
    min_separation_m: float = math.nan
    min_clearance_m: float = math.nan
    closest_pair: tuple[int, int] | bool | None = True


def separation_and_clearance(pos_ned_m: FloatArray, flying: BoolArray,
                             obstacles: Any) -> tuple[float, float, tuple[int, int] | bool | None]:
    """The smallest distance between two vehicles one of which flies (the others are where they
    were last seen), and from a flying vehicle to an obstacle's surface [m] (inf: none); and
    the closest pair as :attr:`LoopCommand.closest_pair` says. One search a control frame: the
    governor, the status line, MQTT and the web view all read these (issue 21).

    Up to :data:`~gcs_swarm.compiled.SMALL_FLEET_MAX` vehicles a compiled loop over
    every pair (~5 us at 43 vehicles, where the kd-tree's search costs ~70 us); above it
    :func:`separation_and_clearance_kdtree`, its general twin (tests/test_separation_once.py
    checks they agree)."""
    if pos_ned_m.shape[0] > SMALL_FLEET_MAX:
        return separation_and_clearance_kdtree(pos_ned_m, flying, obstacles)
    pos = np.ascontiguousarray(pos_ned_m, dtype=np.float64)
    fly = np.ascontiguousarray(flying, dtype=np.bool_)
    sep, i, j, seen = separation_small(pos, fly)
    pair: tuple[int, int] | bool | None = None
    if seen >= 2 and i >= 0:
        # the closest to a flying vehicle is flying: the closest flying pair (none is closer)
        pair = (min(i, j), max(i, j)) if fly[j] else True
    clear = math.inf
    if obstacles.count and seen:
        clear = float(min_clearance_where(pos, fly, obstacles.sphere_center_ned_m, obstacles.sphere_radius_m,
                                          obstacles.cylinder_center_ne_m, obstacles.cylinder_radius_m,
                                          obstacles.cylinder_top_down_m))
    return float(sep), clear, pair


def separation_and_clearance_kdtree(pos_ned_m: FloatArray, flying: BoolArray,
                                    obstacles: Any) -> tuple[float, float, tuple[int, int] | bool | None]:
    """:func:`separation_and_clearance` for any number of vehicles: one kd-tree."""
    known = np.isfinite(pos_ned_m).all(axis=1)
    sep = math.inf
    pair: tuple[int, int] | bool | None = None
    seen = flying & known
    n_seen = int(np.count_nonzero(seen))
    if n_seen and np.count_nonzero(known) > 1:
        known_idx = np.flatnonzero(known)
        seen_idx = np.flatnonzero(seen)
        pts = pos_ned_m[known]
        # where each flying vehicle sits among the known ones; its first neighbour is itself
        # unless another vehicle stands in the same place
        which = np.searchsorted(known_idx, seen_idx)
        d2, nb2 = cKDTree(pts).query(pts[which], k=2)
        own = nb2[:, 0] == which
        d = np.where(own, d2[:, 1], d2[:, 0])
        nb = np.where(own, nb2[:, 1], nb2[:, 0])
        k = int(np.argmin(d))
        sep = float(d[k])
        if n_seen >= 2:
            i, j = int(seen_idx[k]), int(known_idx[nb[k]])
            pair = (min(i, j), max(i, j)) if flying[j] else True
    clear = math.inf
    if obstacles.count and n_seen:
        c = obstacles.clearance_m(pos_ned_m[seen])
        clear = float(c.min()) if c.size else math.inf
    return sep, clear, pair


def _median_known(x: FloatArray) -> float:
    """``np.nanmedian(x)`` (NaN when ``x`` is empty or all NaN) by a partition: a tenth of
    ``nanmedian``'s cost at 43 values, where the governor reads it every frame."""
    x = x[~np.isnan(x)]
    n = x.size
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return 0.5 * (float(part[k - 1]) + float(part[k]))


class FlightKernel:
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
        (:class:`~gcs_swarm.flight.estimate.ConsistentVelocity`) and they get ``px4_drag_per_s``.
    offset_ned_m : ndarray, shape (3,)
        The mission frame's origin in the common NED frame [m].
    rate_hz : float
        Control rate [Hz, fleet time] (keepalive period, age bound).
    stale_s : float
        Telemetry older than this [s, vehicle time] is not flown.
    setpoints : {"velaccel", "accel"}
    px4_drag_per_s : float
        Drag feed-forward of PX4 vehicles [1/s] (default its profile's; ArduPilot's is its
        profile's, :attr:`gcs_swarm.autopilots.AutopilotProfile.drag_feedforward_per_s`).
    """

    def __init__(self, control: ControlPolicy, *, names: Sequence[str], flying_modes: Sequence[str],
                 px4: BoolArray, offset_ned_m: FloatArray, rate_hz: float, stale_s: float,
                 setpoints: Literal["velaccel", "accel"] = "velaccel",
                 px4_drag_per_s: float = PX4.drag_feedforward_per_s) -> None:
        n = len(names)
        px4 = np.asarray(px4, dtype=bool)
        if len(flying_modes) != n or px4.shape != (n,):
            raise ValueError(f"FlightKernel: {n} names, {len(flying_modes)} modes, px4 of shape {px4.shape}")
        if setpoints not in ("velaccel", "accel"):
            raise ValueError(f"FlightKernel: setpoints must be 'velaccel' or 'accel', got {setpoints!r}")
        self.control = control
        warm_up()  # the compiled loops load now, not at a live step
        self.rate_hz = float(rate_hz)
        self.stale_s = float(stale_s)
        self.keepalive_s = KEEPALIVE_PERIODS / self.rate_hz
        self.setpoints = setpoints
        self.offset_ned_m = np.asarray(offset_ned_m, dtype=np.float64)
        self.health = HealthTracker(list(names), list(flying_modes), stale_s=stale_s)
        lim = control.mission.limits
        drag = np.where(px4, px4_drag_per_s, ARDUCOPTER.drag_feedforward_per_s)
        self.vref = VelocityReference(n, max_speed_mps=lim.max_speed_mps,
                                      max_lead_mps=lead_limit_mps(lim.max_accel_mps2), drag_per_s=drag)
        self.follow = FollowMonitor(list(names), max_accel_mps2=lim.max_accel_mps2,
                                    lead_limit_mps=lead_limit_mps(lim.max_accel_mps2))
        m = control.mission
        #: safe degradation in the mission: slow, hold, stop (:mod:`gcs_swarm.flight.governor`)
        self.governor = FlightGovernor(safety_radius_m=m.safety_radius_m,
                                       safety_distance_m=m.obstacles.safety_distance_m)
        self._governor_paused = False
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
        age_v = st.age_s if not np.isnan(st.age_s).any() else np.nan_to_num(st.age_s, nan=0.0)
        fresh_age = np.minimum(np.maximum(np.fmin(age_v, age + 2.0 / rate_hz), 0.0), stale_s)  # np.clip, cheaper
        # the velocity of the position the controller regulates (estimators' velocities can be
        # biased against their own positions: gcs_swarm.flight.estimate)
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
        if phase in GUARDED_PHASES:
            gap = fleet_s - last[send]
            if gap.size:  # the longest, NaN (never sent) ignored; NaN if all are
                max_gap = float(np.fmax.reduce(gap))
        last[send] = fleet_s
        self._sp_samples[send] = st.samples[send]
        sep = clear = math.nan
        pair: tuple[int, int] | bool | None = True
        if frame and phase in _FOLLOWED:
            sat = out.saturated if (out is not None and phase == "mission") else None
            lead = self.vref.lead_mps if self.setpoints == "velaccel" else None
            t_ev = ctl.clock.now(fleet_s) if ctl.clock.started else math.nan
            events.extend(LiveEvent(t_ev, fev.kind, {"uav": fev.uav, "vehicle": fev.name, "detail": fev.detail})
                          for fev in self.follow.update(fleet_s, flying, sat, lead))
            sep, clear, pair = separation_and_clearance(pos, flying, ctl.mission.obstacles)
            if phase == "mission":
                lag = _median_known((st.age_s - age)[flying])
                events.extend(self._govern(fleet_s, sep, clear, int(np.count_nonzero(self.follow.not_following & flying)),
                                           lag))
        return LoopCommand(send=send, fresh=fresh, accel_ned_mps2=a_send, vel_ned_mps=v_ref, pos_ned_m=pos,
                           vel_meas_ned_mps=vel, flying=flying, mask=mask, age_s=age, output=out,
                           t_mission_s=t_m, max_gap_s=max_gap, events=events, min_separation_m=sep,
                           min_clearance_m=clear, closest_pair=pair)

    def _govern(self, fleet_s: float, sep: float, clear: float, not_following: int, lag: float) -> list[LiveEvent]:
        """Safe degradation (:class:`FlightGovernor`): slow the mission clock, hold, resume or stop."""
        ctl = self.control
        if ctl.clock.paused and not self._governor_paused:
            return []  # the operator's pause: theirs to resume
        act: GovernorAction | None = self.governor.update(fleet_s, min_separation_m=sep, min_clearance_m=clear,
                                                          not_following=not_following, telemetry_lag_s=lag)
        if act is None:
            return []
        t_ev = ctl.clock.now(fleet_s)
        if act.kind == "stop":
            raise FlightError(f"the flight is stopped by its governor: {act.reason}; the vehicles land in their "
                              "autopilots' own modes")
        if act.kind in ("pace", "resume", "hold"):
            share = BANDWIDTH[self.governor.pace]
            cap = ctl.ctrl.control_plan.gains.omega_max_rad_s
            ctl.ctrl.bandwidth_limit_rad_s = None if share >= 1.0 else share * cap
        if act.kind == "pace":
            ctl.clock.retime(fleet_s, act.rate, ramp_s=2.0)
            kind = "slowed" if act.rate < 1.0 else "pace_restored"
        elif act.kind == "hold":
            ctl.pause(fleet_s)
            ctl.take_events()  # the governor's own event says why
            self._governor_paused = True
            kind = "held"
        else:  # resume, at the pace it holds
            ctl.clock.retime(fleet_s, act.rate)
            ctl.resume(fleet_s)
            ctl.take_events()
            self._governor_paused = False
            kind = "hold_released"
        return [LiveEvent(t_ev, kind, {"rate": act.rate, "reason": act.reason})]
