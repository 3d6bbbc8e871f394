"""A simulated LiPo pack: drained by thrust and time, reported as SYS_STATUS and BATTERY_STATUS.

The current is the hover current times the thrust-to-weight ratio to the power 1.5 (momentum
theory: induced power grows as thrust^1.5 at a fixed disc area), plus the avionics' idle draw;
the charge used is its integral. The pack's voltage is its cells' open-circuit voltage at the
state of charge (a LiPo discharge curve, 4.20 V full, 3.27 V empty), less the sag of the
current through its internal resistance. Like SITL's ``SIM_BATT_VOLTAGE``, a voltage can be
forced (:meth:`Battery.force_voltage`): the pack then reads that voltage (less the sag) whatever
its charge, and ``battery_remaining`` still follows the charge used, as ArduPilot's does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["LIPO_CELL_CURVE", "Battery", "cell_voltage", "thrust_ratio"]

#: (state of charge, open-circuit cell voltage [V]) of a LiPo cell at rest.
LIPO_CELL_CURVE = np.array([
    (0.00, 3.27), (0.05, 3.61), (0.10, 3.69), (0.20, 3.73), (0.30, 3.77), (0.40, 3.79),
    (0.50, 3.82), (0.60, 3.87), (0.70, 3.92), (0.80, 3.98), (0.90, 4.06), (1.00, 4.20)])
GRAVITY_MPS2 = 9.80665


def cell_voltage(soc: float) -> float:
    """Open-circuit voltage [V] of one LiPo cell at state of charge ``soc`` (0..1)."""
    return float(np.interp(min(1.0, max(0.0, soc)), LIPO_CELL_CURVE[:, 0], LIPO_CELL_CURVE[:, 1]))


@dataclass
class Battery:
    """One pack (see the module).

    Attributes
    ----------
    cells : int
        Cells in series (3S: 12.6 V full).
    capacity_mah : float
    hover_current_a : float
        Current at a thrust-to-weight ratio of 1 [A].
    idle_current_a : float
        Avionics, motors at idle [A] (armed on the ground).
    resistance_ohm : float
        The pack's internal resistance [ohm].
    used_mah : float
        Charge drawn so far.
    """

    cells: int = 3
    capacity_mah: float = 5000.0
    hover_current_a: float = 12.0
    idle_current_a: float = 0.5
    resistance_ohm: float = 0.03
    used_mah: float = 0.0
    current_a: float = 0.0
    forced_v: float | None = None
    #: (sim time [s], volts) still to force, earliest first (:meth:`force_voltage_at`)
    scheduled: list[tuple[float, float]] = field(default_factory=list)

    def step(self, dt_s: float, thrust_ratio: float, *, armed: bool) -> None:
        """Draw ``dt_s`` [s] of current at thrust-to-weight ``thrust_ratio`` (motors off: idle only)."""
        i = self.idle_current_a
        if armed:
            i += self.hover_current_a * max(0.0, thrust_ratio) ** 1.5
        self.current_a = i
        self.used_mah += i * dt_s / 3.6

    @property
    def soc(self) -> float:
        """State of charge (0..1)."""
        return max(0.0, 1.0 - self.used_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        """The pack's voltage under its current load [V]."""
        rest = self.forced_v if self.forced_v is not None else self.cells * cell_voltage(self.soc)
        return max(0.0, rest - self.current_a * self.resistance_ohm)

    @property
    def remaining_pct(self) -> int:
        return math.floor(self.soc * 100.0)

    def force_voltage_at(self, at_s: float, volts: float) -> None:
        """Force ``volts`` from sim time ``at_s`` [s] (applied by :meth:`apply_due`)."""
        if not (math.isfinite(volts) and volts >= 0):
            raise ValueError(f"a pack voltage must be >= 0 V, got {volts!r}")
        self.scheduled = sorted([*self.scheduled, (float(at_s), float(volts))])

    def apply_due(self, now_s: float) -> None:
        """Force the voltages whose time has come."""
        while self.scheduled and self.scheduled[0][0] <= now_s:
            self.force_voltage(self.scheduled.pop(0)[1])

    def force_voltage(self, volts: float | None) -> None:
        """Read ``volts`` from now on (None: the charge's own voltage again)."""
        self.forced_v = None if volts is None else float(volts)


def thrust_ratio(accel_ned_mps2: np.ndarray) -> float:
    """Thrust-to-weight of an airframe accelerating at ``accel_ned_mps2`` [m/s^2; NED]."""
    ax, ay, az = (float(x) for x in accel_ned_mps2)
    return math.sqrt(ax * ax + ay * ay + (az - GRAVITY_MPS2) ** 2) / GRAVITY_MPS2
