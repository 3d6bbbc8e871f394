"""The one vehicle dynamics model of the project.

A multirotor seen from its ground station is, to a good approximation, the paper's double
integrator (Eq. 1), ``q' = p, p' = u``, with three real-world corrections that a ground-station
controller must survive:

* an **acceleration limit**: the commanded acceleration is saturated to ``max_accel_mps2``
  in norm, preserving its direction (a tilt limit on a real airframe);
* a **first-order lag** with time constant ``accel_lag_s`` between the commanded and the
  achieved acceleration (attitude and motor dynamics: a real airframe does not jump);
* a **speed limit** ``max_speed_mps`` on the norm of the velocity (the autopilot's
  WPNAV/MPC speed limit);
* optional **air drag** on the velocity through the air ``v_air = v - w`` (``w`` the wind):
  linear ``drag_per_s * v_air`` and quadratic ``quadratic_drag_per_m * |v_air| v_air`` beyond
  what the vehicle was asked (PX4 SIH's airframe has a linear one, and with acceleration-only
  setpoints no PX4 loop compensates it; ArduCopter SITL's frame model has both, which its
  velocity loop carries).

Optional disturbances (:class:`Disturbance`): a wind, steady plus turbulence as ArduPilot's SITL
makes it (``SIM_WIND_SPD`` / ``SIM_WIND_DIR`` / ``SIM_WIND_TURB``: a turbulence speed low-passed
at 0.04 s, in a random direction every step), which acts through the air drag; and, for tests, a
constant disturbance acceleration plus white gusts.

The model is vectorised over ``N`` vehicles: every state is an ``(N, 3)`` array in a local
NED frame [m, m/s, m/s^2]. It does no I/O and has no clock of its own; the caller passes
``dt_s``. The simulator (``vehicle_sim``) steps it at its physics rate and the ground
station's offline flight (``gcs_swarm``) steps it at its control rate, so both fly the
same airframe.

Integration: the achieved acceleration is held constant over a step and the position is
advanced exactly for constant acceleration (``q += p dt + a dt^2 / 2``), which is exact for
the double integrator and stable for any ``dt``. The lag is integrated exactly too
(``a += (a_cmd - a) (1 - exp(-dt / tau))``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .compiled import point_mass_step_calm

__all__ = ["Disturbance", "PointMassModel", "VehicleLimits", "saturate_norm"]

FloatArray = NDArray[np.float64]


def saturate_norm(vectors: ArrayLike, limit: ArrayLike) -> FloatArray:
    """Scale each row of ``vectors`` down to at most ``limit`` in 2-norm, keeping its direction.

    Parameters
    ----------
    vectors : array_like, shape (N, 3) or (3,)
        The vectors to saturate (any unit).
    limit : float or array_like, shape (N,)
        The largest norm allowed per row, in the unit of ``vectors``; must be >= 0.

    Returns
    -------
    ndarray
        A new array of the shape of ``vectors``; rows already within the limit are unchanged.
    """
    v = np.asarray(vectors, dtype=np.float64)
    lim = np.asarray(limit, dtype=np.float64)
    if lim.ndim == 0:
        # the common case (one limit for every row), kept cheap: the loops call it every tick
        if lim < 0:
            raise ValueError(f"saturate_norm: limit must be >= 0, got {float(lim)}")
        n2 = np.einsum("...i,...i->...", v, v)
        over = n2 > lim * lim
        if not over.any():
            return v.copy()
        norm = np.sqrt(n2)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(over, lim / np.where(norm > 0, norm, 1.0), 1.0)
        return v * scale[..., None]
    if np.any(lim < 0):
        raise ValueError(f"saturate_norm: limit must be >= 0, got {lim.min()}")
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    lim_b = lim[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(norm > lim_b, lim_b / np.where(norm > 0, norm, 1.0), 1.0)
    return v * scale


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """Physical limits of one airframe type (SI units).

    Attributes
    ----------
    max_accel_mps2 : float
        Largest achievable acceleration norm [m/s^2] (ArduCopter's default tilt limit of
        30 deg gives about g * tan(30 deg) = 5.7 m/s^2 horizontally; 5.0 is a sound default).
    max_speed_mps : float
        Largest speed norm [m/s].
    accel_lag_s : float
        Time constant of the first-order lag from commanded to achieved acceleration [s].
    drag_per_s : float
        Linear air drag [1/s]: ``a = a_achieved - drag_per_s * v_air`` (0: none).
    quadratic_drag_per_m : float
        Quadratic air drag [1/m]: ``- quadratic_drag_per_m * |v_air| v_air`` (0: none).
    """

    max_accel_mps2: float = 5.0
    max_speed_mps: float = 20.0
    accel_lag_s: float = 0.15
    drag_per_s: float = 0.0
    quadratic_drag_per_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("max_accel_mps2", "max_speed_mps"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"VehicleLimits.{name} must be a positive number, got {value!r}")
        for name in ("accel_lag_s", "drag_per_s", "quadratic_drag_per_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"VehicleLimits.{name} must be >= 0, got {value!r}")


#: ArduPilot SITL's turbulence: ``SIM_WIND_TURB`` scaled by 10 through an IIR of coefficient
#: 0.98 at its physics rate, a standard deviation of ~SIM_WIND_TURB
#: (``libraries/SITL/SIM_Aircraft.cpp``, ``update_wind``). Its time constant fitted to ArduCopter
#: SITL hovering in SIM_WIND_SPD 5, SIM_WIND_TURB 2 (vz's high-frequency std 0.045 m/s recorded,
#: 0.052 m/s here at 0.01 s; 0.084 m/s at the 0.04 s that a 1.2 kHz rate would give).
TURBULENCE_TAU_S = 0.01
_TURB_DIRECTIONS = 8


@dataclass(frozen=True, slots=True)
class Disturbance:
    """External disturbance acting on every vehicle.

    Attributes
    ----------
    wind_speed_mps : float
        Steady wind speed [m/s] (ArduPilot SITL's ``SIM_WIND_SPD``).
    wind_from_deg : float
        Where the wind blows *from* [deg clockwise from north] (``SIM_WIND_DIR``: 0 is a north
        wind, the air moving south).
    turbulence_mps : float
        Turbulence intensity [m/s] (``SIM_WIND_TURB``): a horizontal speed of about that standard
        deviation, low-passed with :data:`TURBULENCE_TAU_S`, in a new random direction at every
        step of SITL's 1.2 kHz physics (so it acts through the mean of the drag over directions,
        whatever the step here), and a vertical one likewise; drawn per vehicle.
    wind_accel_ned_mps2 : tuple of 3 floats
        A constant disturbance acceleration [m/s^2; NED] (tests and fits: a bias no wind explains).
    gust_std_mps2 : float
        Standard deviation of white gust acceleration per axis [m/s^2], drawn each step.
    seed : int or None
        Seed of the turbulence and gust generator (reproducible runs).

    The wind acts through the airframe's air drag (:class:`VehicleLimits`): an airframe without
    drag does not feel it.
    """

    wind_speed_mps: float = 0.0
    wind_from_deg: float = 0.0
    turbulence_mps: float = 0.0
    wind_accel_ned_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps2: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("wind_speed_mps", "turbulence_mps", "gust_std_mps2"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 100.0):
                raise ValueError(f"Disturbance.{name} must be within 0..100, got {v!r}")
        if not np.isfinite(self.wind_from_deg):
            raise ValueError(f"Disturbance.wind_from_deg must be finite, got {self.wind_from_deg!r}")

    @property
    def steady_wind_ned_mps(self) -> FloatArray:
        """The air's steady velocity [m/s; NED] (it blows towards ``wind_from_deg + 180``)."""
        a = np.radians(self.wind_from_deg)
        return -self.wind_speed_mps * np.array([np.cos(a), np.sin(a), 0.0])

    @property
    def windy(self) -> bool:
        return self.wind_speed_mps > 0 or self.turbulence_mps > 0


@dataclass(slots=True)
class PointMassModel:
    """``N`` lagged, saturated double integrators in a local NED frame.

    Create with :meth:`at_rest`. The arrays are public and may be read (and, for tests and
    teleports, written) directly:

    * ``pos_ned_m`` (N, 3): position [m; local NED]
    * ``vel_ned_mps`` (N, 3): velocity [m/s; local NED]
    * ``accel_ned_mps2`` (N, 3): achieved acceleration [m/s^2; local NED], lagging the command
    * ``ground_down_m`` (N,): the NED down coordinate of the ground under each vehicle; a
      vehicle cannot go below it (``pos_ned_m[:, 2] <= ground_down_m``), and touching it
      stops any downward velocity.
    """

    limits: VehicleLimits
    pos_ned_m: FloatArray
    vel_ned_mps: FloatArray
    accel_ned_mps2: FloatArray
    ground_down_m: FloatArray
    disturbance: Disturbance = field(default_factory=Disturbance)
    _rng: np.random.Generator = field(init=False, repr=False)
    _turb: FloatArray = field(init=False, repr=False)  # (N, 2): horizontal, vertical turbulence speed

    def __post_init__(self) -> None:
        n = self.pos_ned_m.shape[0]
        for name in ("pos_ned_m", "vel_ned_mps", "accel_ned_mps2"):
            arr = getattr(self, name)
            if arr.shape != (n, 3):
                raise ValueError(f"PointMassModel.{name} must have shape ({n}, 3), got {arr.shape}")
        if self.ground_down_m.shape != (n,):
            raise ValueError(f"PointMassModel.ground_down_m must have shape ({n},), got {self.ground_down_m.shape}")
        self._rng = np.random.default_rng(self.disturbance.seed)
        self._turb = np.zeros((n, 2))

    def wind_ned_mps(self, dt_s: float) -> FloatArray | None:
        """(N, 3) the air's mean velocity at each vehicle over a step of ``dt_s`` [m/s; NED] (the
        steady wind plus the vertical turbulence, moved on by one step), or None in calm air.
        The horizontal turbulence has no mean (its direction is new every 0.8 ms): it acts
        through the drag's mean over directions (:meth:`_drag`)."""
        dist = self.disturbance
        if not dist.windy:
            return None
        w = np.broadcast_to(dist.steady_wind_ned_mps, self.pos_ned_m.shape).copy()
        if dist.turbulence_mps > 0:
            tau = TURBULENCE_TAU_S
            if dt_s < 2.0 * tau:  # the low-passed speed, moved on by one step
                phi = float(np.exp(-dt_s / tau))
                self._turb *= phi
                self._turb += self._rng.normal(0.0, dist.turbulence_mps * np.sqrt(1.0 - phi * phi), self._turb.shape)
            else:
                # a step longer than the filter: its mean over the step (std sigma sqrt(2 tau / dt)),
                # so that the airframe feels the same turbulence at any physics rate
                self._turb[:] = self._rng.normal(0.0, dist.turbulence_mps * np.sqrt(2.0 * tau / dt_s),
                                                 self._turb.shape)
            w[:, 2] += self._turb[:, 1]
        return w

    def _drag(self, dt_s: float) -> FloatArray:
        """(N, 3) the air drag's acceleration [m/s^2; NED] over a step: linear and quadratic in
        the velocity through the air. SITL turns its horizontal turbulence speed (``_turb[:, 0]``,
        low-passed at 0.04 s) to a new random direction at every 1.2 kHz physics step, so over any
        step of ours the drag is its mean over directions: eight directions, evenly spaced."""
        lim = self.limits
        wind = self.wind_ned_mps(dt_s)
        v_air = self.vel_ned_mps if wind is None else self.vel_ned_mps - wind
        drag = lim.drag_per_s * v_air  # linear: the turbulence's directions average out
        if lim.quadratic_drag_per_m > 0:
            turb = self._turb[:, 0] if self.disturbance.turbulence_mps > 0 else None
            if turb is None:
                speed = np.sqrt(np.einsum("ij,ij->i", v_air, v_air))
                drag = drag + (lim.quadratic_drag_per_m * speed)[:, None] * v_air
            else:
                quad = np.zeros_like(v_air)
                for k in range(_TURB_DIRECTIONS):
                    a = 2.0 * np.pi * k / _TURB_DIRECTIONS
                    va = v_air.copy()
                    va[:, 0] -= np.cos(a) * turb
                    va[:, 1] -= np.sin(a) * turb
                    speed = np.sqrt(np.einsum("ij,ij->i", va, va))
                    quad += speed[:, None] * va
                drag = drag + (lim.quadratic_drag_per_m / _TURB_DIRECTIONS) * quad
        return drag

    @classmethod
    def at_rest(
        cls,
        pos_ned_m: ArrayLike,
        limits: VehicleLimits | None = None,
        *,
        ground_down_m: ArrayLike | None = None,
        disturbance: Disturbance | None = None,
    ) -> PointMassModel:
        """Vehicles at rest at ``pos_ned_m`` (N, 3) [m; local NED].

        ``ground_down_m`` defaults to +inf (no ground: free flight, as in the offline flight).
        """
        pos = np.array(pos_ned_m, dtype=np.float64, copy=True).reshape(-1, 3)
        n = pos.shape[0]
        ground = (
            np.full(n, np.inf)
            if ground_down_m is None
            else np.broadcast_to(np.asarray(ground_down_m, dtype=np.float64), (n,)).copy()
        )
        return cls(
            limits=limits or VehicleLimits(),
            pos_ned_m=pos,
            vel_ned_mps=np.zeros((n, 3)),
            accel_ned_mps2=np.zeros((n, 3)),
            ground_down_m=ground,
            disturbance=disturbance or Disturbance(),
        )

    @property
    def count(self) -> int:
        """Number of vehicles ``N``."""
        return int(self.pos_ned_m.shape[0])

    @property
    def on_ground(self) -> NDArray[np.bool_]:
        """(N,) True where a vehicle rests on its ground (within 1 cm)."""
        return np.asarray(self.pos_ned_m[:, 2] >= self.ground_down_m - 0.01)

    def is_on_ground(self, i: int) -> bool:
        """Whether vehicle ``i`` rests on its ground (within 1 cm): :attr:`on_ground` for one
        vehicle without building the (N,) array (autopilots ask per vehicle, often)."""
        return bool(self.pos_ned_m[i, 2] >= self.ground_down_m[i] - 0.01)

    def step(self, accel_cmd_ned_mps2: ArrayLike, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds under a commanded acceleration.

        Parameters
        ----------
        accel_cmd_ned_mps2 : array_like, shape (N, 3)
            Commanded acceleration [m/s^2; local NED]; saturated to the limit in norm.
        dt_s : float
            Step [s], > 0.
        """
        if not dt_s > 0:
            raise ValueError(f"PointMassModel.step: dt_s must be > 0, got {dt_s!r}")
        cmd = np.asarray(accel_cmd_ned_mps2, dtype=np.float64)
        if cmd.shape != self.pos_ned_m.shape:
            raise ValueError(
                f"PointMassModel.step: accel_cmd_ned_mps2 must have shape {self.pos_ned_m.shape}, got {cmd.shape}"
            )
        lim = self.limits
        dist = self.disturbance
        if not dist.windy and dist.gust_std_mps2 == 0 and not any(dist.wind_accel_ned_mps2):
            # calm air (the offline ideal plant, most tests): one compiled loop, a tenth of the
            # cost; :meth:`step_vectorised` is its twin (tests/test_dynamics.py)
            alpha = float(1.0 - np.exp(-dt_s / lim.accel_lag_s)) if lim.accel_lag_s > 0 else 0.0
            point_mass_step_calm(self.pos_ned_m, self.vel_ned_mps, self.accel_ned_mps2, np.ascontiguousarray(cmd),
                                 float(dt_s), lim.max_accel_mps2, lim.max_speed_mps, alpha, lim.drag_per_s,
                                 lim.quadratic_drag_per_m, self.ground_down_m)
            return
        self.step_vectorised(cmd, dt_s)

    def step_vectorised(self, accel_cmd_ned_mps2: ArrayLike, dt_s: float) -> None:
        """:meth:`step` in numpy, in any air (the general twin)."""
        cmd = np.asarray(accel_cmd_ned_mps2, dtype=np.float64)
        lim = self.limits
        if not np.isfinite(cmd).all():
            cmd = np.nan_to_num(cmd, nan=0.0, posinf=0.0, neginf=0.0)
        cmd = saturate_norm(cmd, lim.max_accel_mps2)
        if lim.accel_lag_s > 0:
            alpha = 1.0 - np.exp(-dt_s / lim.accel_lag_s)
            self.accel_ned_mps2 += (cmd - self.accel_ned_mps2) * alpha
        else:
            self.accel_ned_mps2[:] = cmd
        acc = self.accel_ned_mps2
        if lim.drag_per_s > 0 or lim.quadratic_drag_per_m > 0:
            acc = acc - self._drag(dt_s)
        dist = self.disturbance
        if dist.gust_std_mps2 > 0 or any(dist.wind_accel_ned_mps2):
            acc = acc + np.asarray(dist.wind_accel_ned_mps2)
            if dist.gust_std_mps2 > 0:
                acc = acc + self._rng.normal(0.0, dist.gust_std_mps2, size=acc.shape)
        self.pos_ned_m += self.vel_ned_mps * dt_s + 0.5 * acc * (dt_s * dt_s)
        self.vel_ned_mps += acc * dt_s
        self.vel_ned_mps[:] = saturate_norm(self.vel_ned_mps, lim.max_speed_mps)
        below = self.pos_ned_m[:, 2] > self.ground_down_m
        if np.any(below):
            self.pos_ned_m[below, 2] = self.ground_down_m[below]
            self.vel_ned_mps[below, 2] = np.minimum(self.vel_ned_mps[below, 2], 0.0)
            self.accel_ned_mps2[below, 2] = np.minimum(self.accel_ned_mps2[below, 2], 0.0)
