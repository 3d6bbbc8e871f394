"""How fast this host runs Python right now, and the simulator speed-up a live test can afford.

The live tests fly ``vehicle-sim`` at a speed-up (5x: a 150 s mission in 30 s) beside the
ground station, both in Python, each needing ~0.25 of a core on the reference machine (2 idle
cores, 2026-12). A host that gives less (a slower CPU, a hypervisor that steals cycles, a CFS
quota) cannot step the simulator at that speed-up: the simulator then drops time, the ground
station's telemetry ages (1.2-2.4 s of vehicle time measured with the tests held to 0.3 of a
core by a cgroup quota) and the formation misses its deadlines by metres for reasons that have
nothing to do with the code under test. The last CI run on record ran on such a host (the
simulator 114 s behind after 133 s).

So a live test asks :func:`affordable_speedup` for its speed-up just before it flies: a fixed
piece of Python is timed on the wall clock and compared with what it took on the reference
machine, and the nominal speed-up is scaled down by that ratio (never up). The flight is the
same flight in simulated time, so every tolerance stays as it is; a slow host only makes the
test take longer in wall time. The figures measured during a run are printed at its end
(``conftest.pytest_terminal_summary``).
"""

from __future__ import annotations

import time

__all__ = ["REFERENCE_S", "STARVED_LAG_S", "affordable_speedup", "host_speed", "measurements", "starved"]

#: Wall time [s] of :func:`_work` on the reference machine (2 idle cores, medians of 20 runs:
#: 0.0129-0.0130 s, single runs 0.0126-0.0138 s).
REFERENCE_S = 0.0129
#: Host speeds down to this are flown at the nominal speed-up (the tests' margin, and the
#: reference machine's own spread); below it the speed-up is scaled by ``speed / SLACK``.
SLACK = 0.8
#: Telemetry lag [s, vehicle time] past which the simulator did not keep up with its speed-up.
STARVED_LAG_S = 0.25

#: Every (nominal speed-up, host speed, speed-up given) of this test run, for the summary.
measurements: list[tuple[float, float, float]] = []


def _work() -> int:
    """A fixed piece of interpreter work (~13 ms on the reference machine)."""
    acc = 0
    for i in range(300_000):
        acc = (acc + i * i) % 1_000_003
    return acc


def host_speed(samples: int = 12) -> float:
    """This host's speed against the reference machine right now (1.0: as fast, 0.5: half).

    ``samples`` runs of :func:`_work` back to back (~0.16 s on the reference machine); the
    *total* wall time is compared, so a host that steals cycles in bursts is measured at its
    average, not at its best moment.
    """
    t0 = time.perf_counter()
    for _ in range(samples):
        _work()
    per_run = (time.perf_counter() - t0) / samples
    return REFERENCE_S / per_run


def affordable_speedup(nominal: float, *, floor: float = 1.0) -> float:
    """The simulator speed-up a live test flies at: ``nominal`` on a host at least as fast as
    the reference machine (or a little slower, :data:`SLACK`), scaled down by the host's speed
    on a slower one (not below ``floor``, nor above ``nominal``), rounded down to 0.1."""
    speed = host_speed()
    if speed >= SLACK:
        given = nominal
    else:
        given = max(min(floor, nominal), int(nominal * speed / SLACK * 10) / 10)
    measurements.append((nominal, speed, given))
    return given


def starved(live: dict) -> str:
    """Why the machine starved a flight, from its ``summary.json`` ``"live"`` section ('' if it
    did not): the simulator fell behind its clock (it then steps physics open-loop to catch up)
    or the setpoint loop skipped ticks. A flight that missed a deadline so is flown once more, at
    half the speed-up, by the tests that fly whole missions (``test_e2e_live.fly``)."""
    lag = live["telemetry_lag_s"]["max"]
    why = [f"simulator {lag:.2f} s behind" if lag > STARVED_LAG_S else "",
           f"{live['skipped_ticks']} ticks skipped" if live["skipped_ticks"] else ""]
    return ", ".join(w for w in why if w)
