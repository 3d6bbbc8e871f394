"""The in-memory flight: the flight kernel flying a plant at the control rate, with no MAVLink.

:class:`InMemoryFlight` is what ``gcs-swarm simulate`` and the closed-loop prediction of
``gcs-swarm check`` fly. At every control tick it hands the kernel
(:class:`~gcs_swarm.flight.kernel.FlightKernel`, the same object the live runner steps) a
telemetry table built from what the plant reports, sends the kernel's setpoints to the plant,
lets an observer see the tick, and flies the plant for one control period::

    for k in range(ticks):                       # t = k / rate_hz, 0 <= t <= mission.duration_s
        st = telemetry(plant.reported(t - telemetry_delay))
        cmd = kernel.step("mission", t, st, frame=True)
        plant.command(cmd), after the setpoint delay    # the last setpoints until then
        observer(InMemoryTick(t, k, cmd, plant))
        plant.advance(1 / rate_hz)

so a command is held for a whole period, as on a real link (zero-order hold), and a fixed step
is what the prescribed-time gains need (an adaptive solver would shrink its step without end as
the gains grow toward a deadline). The telemetry's age and the setpoints' delay are the link
(:class:`LinkDelay`), rounded to the plant's physics step. The mission frame is the common
frame of the flight (offset zero), every vehicle is flown from the first tick (its mode is its
flying mode, armed, its telemetry fresh), and the mission clock reads ``t``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..autopilots import PX4, profile_for
from ..clock import cpu_cost_s
from ..link.protocol import FleetTelemetry
from .kernel import FlightKernel, LoopCommand
from .plants import Plant, kernel_autopilot
from .policy import ControlPolicy, LiveEvent

if TYPE_CHECKING:
    from ..mission import Mission

__all__ = ["InMemoryFlight", "InMemoryTick", "LinkDelay"]

FloatArray = NDArray[np.float64]

@dataclass(frozen=True, slots=True)
class LinkDelay:
    """The link of an in-memory flight [s, vehicle time]: how old a sample is when the ground
    station uses it, and how long a setpoint takes to reach the vehicle (0: at once)."""

    telemetry_s: float = 0.0
    setpoint_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("telemetry_s", "setpoint_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 2.0):
                raise ValueError(f"LinkDelay.{name} must be within 0..2 s, got {v!r}")


@dataclass(frozen=True, slots=True)
class InMemoryTick:
    """One control tick of an in-memory flight, as the observer sees it (after the setpoints
    were sent, before the plant flew the period): mission time ``t_s`` [s], the kernel's
    command (``cmd.output`` is the controller's) and the plant (its ``truth()``)."""

    t_s: float
    index: int
    cmd: LoopCommand
    plant: Plant


class InMemoryFlight:
    """Fly ``mission`` on ``plant`` through the flight kernel (see the module docstring).

    Parameters
    ----------
    mission : Mission
    plant : Plant
        Hovering at the mission's start positions (:func:`~gcs_swarm.flight.plants.make_plant`).
    time_scaling : bool
        The controller's prescribed-time scaling.
    setpoints : {"velaccel", "accel"}
        What each setpoint carries (as ``fly --setpoints``).
    link : LinkDelay
    rate_hz : float, optional
        Control rate [Hz]; default the mission's.
    px4_drag_per_s : float
        The drag feed-forward a PX4 plant gets (as ``fly --px4-drag``).
    resume_at_s : float, optional
        Start the mission at this mission time, as a takeover does (the clock ramped up from
        rest, :meth:`~gcs_swarm.flight.policy.ControlPolicy.resume_mission`), the plant at rest
        where it stands; default the mission's start.
    pace : float
        The mission clock's pace once started (1: normal; a takeover re-timed slower).
    perm : array_like of int, optional
        The slot assignment to fly (a takeover's); default the controller's own.
    """

    def __init__(self, mission: Mission, plant: Plant, *, time_scaling: bool = True,
                 setpoints: str = "velaccel", link: LinkDelay | None = None,
                 rate_hz: float | None = None, px4_drag_per_s: float = PX4.drag_feedforward_per_s,
                 resume_at_s: float | None = None, pace: float = 1.0, perm: Any = None) -> None:
        rate = float(mission.control_rate_hz if rate_hz is None else rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"InMemoryFlight: rate_hz must be a positive number, got {rate_hz!r}")
        if setpoints not in ("velaccel", "accel"):
            raise ValueError(f"InMemoryFlight: setpoints must be 'velaccel' or 'accel', got {setpoints!r}")
        n = mission.layout.size
        if plant.count != n:
            raise ValueError(f"InMemoryFlight: the plant has {plant.count} vehicles, mission {mission.name} {n}")
        self.mission = mission
        self.plant = plant
        self.rate_hz = rate
        self.link = link or LinkDelay()
        profile = profile_for(kernel_autopilot(plant.name))
        self.control = ControlPolicy(mission, time_scaling=time_scaling)
        self.kernel = FlightKernel(
            self.control, names=[f"uav{i}" for i in range(n)], flying_modes=[profile.flying_mode] * n,
            px4=np.full(n, profile is PX4), offset_ned_m=np.zeros(3), rate_hz=rate,
            stale_s=max(1.0, 2.0 / rate), setpoints=setpoints,  # type: ignore[arg-type]
            px4_drag_per_s=px4_drag_per_s)
        self.resume_at_s = resume_at_s
        self.pace = float(pace)
        if perm is not None:
            self.control.ctrl.adopt_assignment(perm)
        self.kernel.governor.base_rate = self.pace
        self._modes = [profile.flying_mode] * n
        self._armed = np.ones(n, dtype=bool)
        #: wall seconds spent in the kernel's steps so far (benchmarks)
        self.kernel_s = 0.0
        #: the kernel's events (stage starts, health, follow and governor decisions)
        self.events: list[LiveEvent] = []

    @property
    def ticks(self) -> int:
        """Control ticks of the whole mission: every ``t = k / rate_hz <= duration_s``."""
        # the small slack keeps the last tick when duration * rate is an integer computed with
        # rounding error
        return math.floor(self.mission.duration_s * self.rate_hz + 1e-9) + 1

    def run(self, observer: Callable[[InMemoryTick], None] | None = None, *, ticks: int | None = None) -> None:
        """Fly ``ticks`` control ticks (default the whole mission: until its clock, which the
        governor may slow or hold, has passed its duration), calling ``observer`` at each."""
        dt = 1.0 / self.rate_hz
        n = self.mission.layout.size
        plant = self.plant
        kernel = self.kernel
        lag = max(0, round(self.link.telemetry_s * self.rate_hz))
        age = np.full(n, lag * dt)
        zero = np.zeros(n)
        up = self.link.setpoint_s
        history: deque[tuple[FloatArray, FloatArray]] = deque(maxlen=lag + 1)
        # setpoints on their way: (fleet time they reach the vehicles, send, accel, vel)
        pending: deque[tuple[float, NDArray[np.bool_], FloatArray, FloatArray | None]] = deque()
        if self.resume_at_s is None:
            self.control.start_mission(0.0)
            t_begin = 0.0
        else:
            self.control.resume_mission(0.0, self.resume_at_s)
            t_begin = self.resume_at_s
        if self.pace < 1.0:
            self.control.clock.retime(0.0, self.pace)
        # the whole mission: its clock may run slower than the vehicles' (the governor), so up
        # to four times its ticks of fleet time, until the mission clock reaches the end
        left = max(1, math.floor((self.mission.duration_s - t_begin) * self.rate_hz + 1e-9) + 1)
        total = math.ceil(4 * left / min(1.0, self.pace)) + round(60.0 * self.rate_hz) if ticks is None else int(ticks)
        flown = 0.0  # the plant's time
        end_s = self.mission.duration_s
        for k in range(total):
            if ticks is None and k >= left and self.control.clock.now(k * dt) > end_s + 1e-9:
                break
            t = k * dt
            p, v = plant.reported(t)
            history.append((p.copy(), v.copy()) if lag else (p, v))
            p_seen, v_seen = history[0]
            st = FleetTelemetry(pos_ned_m=p_seen, vel_ned_mps=v_seen, age_s=age, rx_age_s=zero,
                                mode=self._modes, armed=self._armed, time_s=t,
                                samples=np.full(n, k + 1, dtype=np.int64), stamp_s=np.full(n, t - lag * dt))
            c0 = cpu_cost_s()
            cmd = kernel.step("mission", t, st, frame=True)
            self.kernel_s += cpu_cost_s() - c0
            self.events.extend(cmd.events)
            vel = cmd.vel_ned_mps
            if up > 0:
                pending.append((t + up, cmd.send.copy(), cmd.accel_ned_mps2.copy(),
                                None if vel is None else vel.copy()))
            else:
                plant.command(cmd.send, cmd.accel_ned_mps2, vel)
            if observer is not None:
                observer(InMemoryTick(t, k, cmd, plant))
            end = t + dt
            while pending and pending[0][0] < end - 1e-9:
                at, send, acc, vref = pending.popleft()
                if at > flown + 1e-9:
                    plant.advance(at - flown)
                    flown = at
                plant.command(send, acc, vref)
            plant.advance(end - flown)
            flown = end
