"""Telemetry that cannot go backwards: the gate every LOCAL_POSITION_NED passes (pure).

A vehicle's sample is *taken* (becomes the position the ground station flies on) only if it is

1. **newer** than the newest sample taken from that vehicle (``time_boot_ms`` strictly
   greater). An older or equal one is a datagram the network delivered late, or twice: it is
   dropped and counted in ``stale_dropped``. A **reboot** starts the order again: the vehicle's
   clock fit (:class:`~.clock.VehicleClock`) calls a timestamp more than ``reboot_jump_s``
   (2 s of vehicle time) behind its newest a reboot, and the gate takes the first sample after
   a change of the clock's ``reboots`` count (the *epoch* passed in) whatever its time and
   position (a rebooted EKF has a new origin). A sample later than that is indistinguishable
   from a reboot and is taken as one (the clock resets too).
2. **reachable** from the newest taken sample, when a speed limit is set: the distance is at
   most ``speed_factor * max_speed_mps * dt + slack_m``, ``dt`` from ``time_boot_ms`` [s,
   vehicle time: a simulator at speed-up K is judged in its own time]. A sample beyond that is
   a **jump**: counted in ``jumps``, not taken. ``speed_factor`` (2 by default) leaves room for
   what the mission's ``max_speed_mps`` does not bound (gusts, overshoot, a PX4 climb); ``slack_m``
   (1 m) for estimator noise and small corrections between two samples 50 ms apart. The
   attack of issue 11 (a forged sample 53 m away) is far outside either.

   The bound grows with ``dt``, so a vehicle silent for a while is taken back at once wherever
   it flew meanwhile. A jump that *persists* is the vehicle's real estimate (an EKF reset, a GPS
   glitch corrected), not a bad datagram: once ``confirm_samples`` (3) consecutive jumped
   samples are each reachable from the one before (a track of their own, newer each time), the
   last of them is taken and the gate follows the new track. A lone forged or corrupted sample
   is never flown on; a vehicle whose estimate really moved waits two samples (0.1 s at 20 Hz).
   A sample the gate takes ends the run; a late one (not newer than the run's newest) is
   counted as stale and changes nothing.

:class:`PositionGate` keeps the state of a whole fleet in arrays, so that the fleet's NumPy
batch (:meth:`PositionGate.admit_many`) and the one-sample path (:meth:`PositionGate.admit`)
apply the same rule to the same state (``tests/test_link_fastpath.py`` holds them equal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["GateLimits", "PositionGate"]


@dataclass(frozen=True)
class GateLimits:
    """What the gate allows between two samples (see the module docstring).

    Attributes
    ----------
    max_speed_mps : float or None
        The vehicles' speed limit [m/s] (the mission's ``limits.max_speed_mps``); None: no
        jump check, only the order.
    speed_factor : float
        Margin on it (>= 1).
    slack_m : float
        Distance always allowed [m] (>= 0).
    confirm_samples : int
        Consecutive jumped samples that agree with each other before the new track is taken (>= 2).
    """

    max_speed_mps: float | None = None
    speed_factor: float = 2.0
    slack_m: float = 1.0
    confirm_samples: int = 3

    def __post_init__(self) -> None:
        v = self.max_speed_mps
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"GateLimits.max_speed_mps must be a positive number of m/s or None, got {v!r}")
        if not (math.isfinite(self.speed_factor) and self.speed_factor >= 1):
            raise ValueError(f"GateLimits.speed_factor must be >= 1, got {self.speed_factor!r}")
        if not (math.isfinite(self.slack_m) and self.slack_m >= 0):
            raise ValueError(f"GateLimits.slack_m must be >= 0 m, got {self.slack_m!r}")
        if not (isinstance(self.confirm_samples, int) and self.confirm_samples >= 2):
            raise ValueError(f"GateLimits.confirm_samples must be an integer >= 2, got {self.confirm_samples!r}")

    @property
    def reach_mps(self) -> float:
        """Speed allowed between two samples [m/s] (inf: no jump check)."""
        return math.inf if self.max_speed_mps is None else self.speed_factor * self.max_speed_mps


class PositionGate:
    """The gate's state for ``n`` vehicles, one row each (see the module docstring).

    Attributes
    ----------
    stale_dropped, jumps : ndarray of int64, shape (n,)
        Per vehicle: samples dropped as older than the newest, and samples flagged as a jump
        (not taken).
    """

    def __init__(self, n: int, limits: GateLimits | None = None) -> None:
        self.limits = limits or GateLimits()
        self._reach = self.limits.reach_mps
        self._slack = self.limits.slack_m
        self._confirm = self.limits.confirm_samples
        self.last_ms = np.full(n, -1, dtype=np.int64)  # newest taken time_boot_ms (-1: none)
        self.pos = np.zeros((n, 3))  # its position [m; the vehicle's local NED]
        self.epoch = np.zeros(n, dtype=np.int64)  # the clock's reboot count when it was taken
        self.run = np.zeros(n, dtype=np.int64)  # jumped samples in a row that agree
        self.run_ms = np.zeros(n, dtype=np.int64)  # the run's newest time_boot_ms
        self.run_pos = np.zeros((n, 3))
        self.stale_dropped = np.zeros(n, dtype=np.int64)
        self.jumps = np.zeros(n, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.last_ms)

    _FIELDS = ("last_ms", "pos", "epoch", "run", "run_ms", "run_pos", "stale_dropped", "jumps")

    def copy_row(self, src: PositionGate, src_row: int, row: int) -> None:
        """Row ``row`` takes ``src``'s row ``src_row`` (a vehicle moving into a fleet's gate)."""
        for name in self._FIELDS:
            getattr(self, name)[row] = getattr(src, name)[src_row]

    def _reachable(self, dt_s: float, d2: float) -> bool:
        r = self._reach * dt_s + self._slack
        return d2 <= r * r

    def admit(self, row: int, t_ms: int, x: float, y: float, z: float, epoch: int) -> bool:
        """Whether vehicle ``row``'s sample (``time_boot_ms`` [ms], position [m; its local
        NED], the clock's reboot count) is taken; the state and counters follow."""
        last = int(self.last_ms[row])
        if last >= 0 and epoch == self.epoch[row]:
            if t_ms <= last:
                self.stale_dropped[row] += 1
                return False
            if self._reach != math.inf:
                p = self.pos[row]
                dx, dy, dz = x - float(p[0]), y - float(p[1]), z - float(p[2])
                if not self._reachable((t_ms - last) * 1e-3, dx * dx + dy * dy + dz * dz):
                    return self._jumped(row, t_ms, x, y, z, epoch)
        self._take(row, t_ms, x, y, z, epoch)
        return True

    def admit_many(self, rows: NDArray[np.intp], t_ms: NDArray[np.integer], pos: NDArray[np.floating],
                   epoch: NDArray[np.int64]) -> NDArray[np.bool_]:
        """:meth:`admit` for many samples at once, each of another vehicle (``rows`` unique):
        returns which are taken. ``pos`` is (k, 3)."""
        t = t_ms.astype(np.int64)
        last = self.last_ms[rows]
        restart = (last < 0) | (epoch != self.epoch[rows])
        newer = t > last
        stale = ~restart & ~newer
        if self._reach == math.inf:
            ok = restart | newer
            jumped = None
        else:
            d = pos - self.pos[rows]
            d2 = (d * d).sum(axis=1)
            r = self._reach * ((t - last) * 1e-3) + self._slack
            near = d2 <= r * r
            ok = restart | (newer & near)
            jumped = ~restart & newer & ~near
        if stale.any():
            self.stale_dropped[rows[stale]] += 1
        take = rows[ok]
        self.last_ms[take] = t[ok]
        self.pos[take] = pos[ok]
        self.epoch[take] = epoch[ok]
        self.run[take] = 0
        if jumped is not None and jumped.any():  # rare: one by one, by the rule of admit
            for j in np.flatnonzero(jumped).tolist():
                x, y, z = pos[j].tolist()
                ok[j] = self._jumped(int(rows[j]), int(t[j]), x, y, z, int(epoch[j]))
        return ok

    def _take(self, row: int, t_ms: int, x: float, y: float, z: float, epoch: int) -> None:
        self.last_ms[row] = t_ms
        self.pos[row] = (x, y, z)
        self.epoch[row] = epoch
        self.run[row] = 0

    def _jumped(self, row: int, t_ms: int, x: float, y: float, z: float, epoch: int) -> bool:
        """A newer sample out of reach of the newest taken one: flagged, unless it confirms a
        run of ``confirm_samples`` that agree with each other (then taken)."""
        n = int(self.run[row])
        if n:
            run_ms = int(self.run_ms[row])
            if t_ms <= run_ms:  # a late sample of the run
                self.stale_dropped[row] += 1
                return False
            p = self.run_pos[row]
            dx, dy, dz = x - float(p[0]), y - float(p[1]), z - float(p[2])
            n = n + 1 if self._reachable((t_ms - run_ms) * 1e-3, dx * dx + dy * dy + dz * dz) else 1
        else:
            n = 1
        if n >= self._confirm:
            self._take(row, t_ms, x, y, z, epoch)
            return True
        self.run[row] = n
        self.run_ms[row] = t_ms
        self.run_pos[row] = (x, y, z)
        self.jumps[row] += 1
        return False
