"""What flies the setpoints of an in-memory flight: the ideal airframe or an autopilot's model.

A plant is a fleet that takes the flight kernel's setpoints and reports its state back, with no
MAVLink in between (Crazyswarm2's backend behind ``step``):

* :class:`IdealPlant` is the paper's double integrator (Eq. 1) with the mission's airframe
  (:class:`gcs_swarm.dynamics.PointMassModel`: acceleration and speed limits, lag): it flies
  the commanded acceleration, whatever the setpoint scheme;
* :class:`AutopilotPlant` is vehicle-sim's model of ArduCopter or PX4
  (:class:`vehicle_sim.state.FleetState`: the autopilot's own position controller,
  :mod:`vehicle_sim.poscontrol`, fitted to recordings of the real autopilots, flying its fitted
  airframe), which receives the setpoints the live ground station sends (velocity +
  acceleration, or acceleration alone) and flies them as the autopilot would.

Both are vectorised over the fleet; positions are in the mission's NED frame [m] (every vehicle's
EKF origin is the mission frame's origin), velocities [m/s], accelerations [m/s^2]. The names
of the plants are the autopilot words ``fly`` and ``vehicle-sim`` use: ``ideal``,
``arducopter`` (HEARTBEAT's ``ardupilot``) and ``px4``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..autopilots import ARDUCOPTER, PROFILES
from ..dynamics import Disturbance, PointMassModel, VehicleLimits

__all__ = ["PLANTS", "PREDICTION_PHYSICS_HZ", "AutopilotPlant", "IdealPlant", "Plant", "kernel_autopilot", "make_plant"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: The plants an in-memory flight can fly, by the word ``check`` / ``simulate --autopilot`` take.
PLANTS = ("arducopter", "px4", "ideal")


def kernel_autopilot(plant: str) -> str:
    """The autopilot kind the flight kernel flies a plant as (HEARTBEAT's words: ``ardupilot`` or
    ``px4``): it decides the setpoints' feed-forward and PX4's velocity consistency. The ideal
    airframe is flown as ArduCopter is (no drag feed-forward, velocities taken as reported)."""
    if plant not in PLANTS:
        raise ValueError(f"plant must be one of {', '.join(PLANTS)}, got {plant!r}")
    return next((p.kind.value for p in PROFILES.values() if p.plant == plant), ARDUCOPTER.kind.value)


class Plant(Protocol):
    """A fleet that flies setpoints (see the module docstring)."""

    name: str
    count: int

    def reported(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Position [m; mission NED] and velocity [m/s] as the vehicles report them at ``t_s``."""
        ...

    def truth(self) -> tuple[FloatArray, FloatArray]:
        """Where the vehicles really are, and how fast [m, m/s; mission NED]."""
        ...

    def command(self, send: BoolArray, accel_ned_mps2: FloatArray, vel_ned_mps: FloatArray | None) -> None:
        """The setpoints to the vehicles where ``send``: velocity + acceleration when
        ``vel_ned_mps`` is given, acceleration alone otherwise (the others keep theirs)."""
        ...

    def advance(self, dt_s: float) -> None:
        """Fly ``dt_s`` seconds."""
        ...


class IdealPlant:
    """The paper's double integrator with the mission's airframe limits and lag.

    It flies the acceleration of the last setpoint each vehicle got (zero-order hold); a
    velocity sent beside it is the integral of what it flies and changes nothing.
    """

    name = "ideal"

    def __init__(self, pos_ned_m: ArrayLike, limits: VehicleLimits, *,
                 disturbance: Disturbance | None = None) -> None:
        self.model = PointMassModel.at_rest(pos_ned_m, limits, disturbance=disturbance)
        self.count = self.model.count
        self._acc = np.zeros((self.count, 3))

    def reported(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        return self.model.pos_ned_m, self.model.vel_ned_mps

    def truth(self) -> tuple[FloatArray, FloatArray]:
        return self.model.pos_ned_m, self.model.vel_ned_mps

    def command(self, send: BoolArray, accel_ned_mps2: FloatArray, vel_ned_mps: FloatArray | None) -> None:
        self._acc[send] = accel_ned_mps2[send]

    def advance(self, dt_s: float) -> None:
        self.model.step(self._acc, dt_s)


class AutopilotPlant:
    """vehicle-sim's ArduCopter or PX4 (position controller and airframe) flying in free air.

    Parameters
    ----------
    autopilot : "arducopter" or "px4"
    pos_ned_m : array_like, shape (N, 3)
        Where the fleet hovers at the start [m; mission NED].
    disturbance : Disturbance, optional
        Wind and gusts on the airframe.
    estimator_drift : bool
        Fly the autopilot's estimator error as vehicle-sim does (PX4 SIH's wandering velocity,
        :data:`vehicle_sim.poscontrol.VELOCITY_BIAS`); off, the vehicles report the truth.
    physics_rate_hz : float
        The position controller's and the airframe's rate (vehicle-sim's default, 100 Hz).
    seed : int or None
        Seed of the estimator error and the gusts.
    """

    def __init__(self, autopilot: str, pos_ned_m: ArrayLike, *, disturbance: Disturbance | None = None,
                 estimator_drift: bool = False, physics_rate_hz: float = 100.0,
                 seed: int | None = None) -> None:
        from vehicle_sim.homes import DEFAULT_HOME
        from vehicle_sim.state import FleetState

        if autopilot not in ("arducopter", "px4"):
            raise ValueError(f"AutopilotPlant: autopilot must be 'arducopter' or 'px4', got {autopilot!r}")
        self.name = autopilot
        pos = np.array(pos_ned_m, dtype=np.float64).reshape(-1, 3)
        n = pos.shape[0]
        self.count = n
        flavour = "px4" if autopilot == "px4" else "ardupilot"
        self.state = fs = FleetState(np.tile(DEFAULT_HOME, (n, 1)), autopilot=flavour, disturbance=disturbance,
                                     vel_bias_mps=None if estimator_drift else 0.0, seed=seed)
        m = fs.model
        m.ground_down_m[:] = np.inf  # free flight, like the ideal plant
        m.pos_ned_m[:] = pos
        fs.armed[:] = True
        # hovering where it is, as after the form-up: a velocity setpoint of zero
        fs.set_targets_many(np.arange(n), vel=np.zeros((n, 3)), acc=np.zeros((n, 3)))
        self._physics_dt = 1.0 / float(physics_rate_hz)
        self._t = 0.0

    def reported(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        return self.state.reported(self._t)

    def truth(self) -> tuple[FloatArray, FloatArray]:
        m = self.state.model
        return m.pos_ned_m, m.vel_ned_mps

    def command(self, send: BoolArray, accel_ned_mps2: FloatArray, vel_ned_mps: FloatArray | None) -> None:
        if not send.any():
            return
        if vel_ned_mps is not None:
            self.state.set_targets_many(send, vel=vel_ned_mps[send], acc=accel_ned_mps2[send])
        else:
            self.state.set_targets_many(send, acc=accel_ned_mps2[send])

    def advance(self, dt_s: float) -> None:
        steps = max(1, round(dt_s / self._physics_dt))
        h = dt_s / steps
        for _ in range(steps):
            self.state.step(h)
        self._t += dt_s


#: The physics rate of the closed-loop prediction's autopilot models [Hz]: half vehicle-sim's
#: (its position controllers and airframes step at 100 Hz), twice as fast to fly; quick_demo and
#: seven_real on ArduCopter's and PX4's models give every deadline error within 1 mm of 100 Hz.
PREDICTION_PHYSICS_HZ = 50.0


def make_plant(name: str, pos_ned_m: ArrayLike, limits: VehicleLimits, *,
               disturbance: Disturbance | None = None, estimator_drift: bool = False,
               seed: int | None = None, physics_rate_hz: float = 100.0) -> Plant:
    """The plant called ``name`` (one of :data:`PLANTS`) hovering at ``pos_ned_m`` (N, 3) [m];
    ``limits`` is the mission's airframe, which the ideal plant flies (the autopilots fly their
    own fitted airframes, at ``physics_rate_hz``)."""
    if name == "ideal":
        return IdealPlant(pos_ned_m, limits, disturbance=disturbance)
    if name in ("arducopter", "px4"):
        return AutopilotPlant(name, pos_ned_m, disturbance=disturbance, estimator_drift=estimator_drift, seed=seed,
                              physics_rate_hz=physics_rate_hz)
    raise ValueError(f"plant must be one of {', '.join(PLANTS)}, got {name!r}")
