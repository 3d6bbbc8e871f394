"""The offline flight: the flight kernel flying a plant in memory, its flight log written.

:func:`simulate` flies a mission in-process with no MAVLink in between, through
:class:`gcs_swarm.flight.fly.InMemoryFlight`: at every control tick the flight kernel (the same
:class:`~gcs_swarm.flight.kernel.FlightKernel` the live ground station steps) reads what the plant
reports, its setpoints go to the plant, the tick is recorded with
:class:`gcs_swarm.flightlog.FlightRecorder` (the plant's true positions, the controller's command)
and the plant flies one control period. The plant is the paper's double integrator with the
mission's airframe (``plant="ideal"``, the default) or vehicle-sim's model of the autopilot
(``"arducopter"``, ``"px4"``: its position controller and airframe, fitted to recordings of the
real one), which receives the setpoints the live ground station sends (velocity + acceleration
by default, or acceleration only): a fast, in-memory prediction of how a real fleet answers.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from .clock import cpu_cost_s
from .dynamics import Disturbance
from .flight.fly import InMemoryFlight, InMemoryTick, LinkDelay
from .flight.plants import PLANTS, make_plant
from .flightlog import FlightRecorder
from .mission.geo import fixed_origin

if TYPE_CHECKING:
    from .mission import Mission

__all__ = ["simulate"]


def simulate(
    mission: Mission | str | os.PathLike[str],
    log_dir: str | os.PathLike[str],
    *,
    rate_hz: float | None = None,
    time_scaling: bool = True,
    progress: bool = False,
    stats: dict[str, Any] | None = None,
    plant: str = "ideal",
    setpoints: str = "velaccel",
    link: LinkDelay | None = None,
    disturbance: Disturbance | None = None,
    estimator_drift: bool = False,
    seed: int | None = None,
) -> dict[str, Any]:
    """Fly ``mission`` on a plant in memory and write its flight log to ``log_dir``.

    Parameters
    ----------
    mission : Mission or path
        A loaded mission, or the path of a mission YAML file (read with ``load_mission``).
    log_dir : str or Path
        Where flight.csv, plan.json and summary.json are written (created if missing).
    rate_hz : float, optional
        Control rate [Hz]; default ``mission.control_rate_hz``.
    time_scaling : bool
        False flies the same stages with the nominal gains only (no prescribed-time scaling).
    progress : bool
        Show a progress bar (tqdm) on stderr.
    plant : "ideal", "arducopter" or "px4"
        What flies the setpoints (:mod:`gcs_swarm.flight.plants`; ``"ardupilot"`` is taken for
        ``"arducopter"``).
    setpoints : "velaccel" or "accel"
        What the kernel sends (velocity + acceleration feed-forward, as the live ground station
        does by default, or acceleration only).
    link : LinkDelay, optional
        The telemetry's age and the setpoints' delay (default none).
    disturbance : Disturbance, optional
        Wind and gusts on the airframe.
    estimator_drift : bool
        An autopilot plant reports its estimator's error as vehicle-sim does (PX4's wandering
        velocity); default the truth.
    seed : int, optional
        Seed of the disturbances.
    stats : dict, optional
        If given, filled with wall-clock figures of the run: ``ticks``, ``rate_hz``,
        ``mission_s``, ``wall_s``, ``speedup`` (mission time / wall time), ``controller_s``
        (the kernel's steps), ``dynamics_s`` (the plant), ``record_s`` (buffering and writing
        rows) and ``summary_s``.

    Returns
    -------
    dict
        The flight's summary (:func:`gcs_swarm.flightlog.summarize`), as written to summary.json.

    Raises
    ------
    MissionError
        The mission file is invalid (or a stage infeasible: :class:`InfeasibleStageError`).
    ValueError
        ``rate_hz`` is not a positive number, or ``plant`` / ``setpoints`` unknown.
    """
    from .mission import load_mission

    if isinstance(mission, str | os.PathLike):
        mission = load_mission(Path(mission))
    plant = "arducopter" if plant == "ardupilot" else plant
    if plant not in PLANTS:
        raise ValueError(f"simulate: plant must be one of {', '.join(PLANTS)}, got {plant!r}")
    t_wall0 = cpu_cost_s()
    fleet = make_plant(plant, mission.start_ned_m, mission.limits, disturbance=disturbance,
                       estimator_drift=estimator_drift, seed=seed)
    flight = InMemoryFlight(mission, fleet, time_scaling=time_scaling, setpoints=setpoints, link=link,
                            rate_hz=rate_hz)
    ctrl = flight.control.ctrl
    ticks = flight.ticks
    stage_names: dict[int, str] = {}
    t_rec = 0.0
    clock = cpu_cost_s
    bar = tqdm(total=ticks, unit="tick", desc=mission.name, file=sys.stderr, mininterval=0.5,
               disable=not progress, dynamic_ncols=True)
    # the mission's origin on the Earth, for the replay's map (a live flight's log has its frame)
    anchor = fixed_origin(mission)
    recorder = FlightRecorder(log_dir, mission.layout, plan=ctrl.plan() | ({"origin": list(anchor)} if anchor else {}),
                              keep_rows=True)

    def record(tick: InMemoryTick) -> None:
        nonlocal t_rec
        c0 = clock()
        out = tick.cmd.output
        if out is None:  # held by the flight's governor: the clock stands, as live (no row)
            return
        name = stage_names.get(out.stage)
        if name is None:
            name = stage_names[out.stage] = ctrl.stage_name(out.stage) if out.stage >= 0 else ""
        pos, vel = tick.plant.truth()
        recorder.record(tick.t_s, pos, vel, out, name or None)
        t_rec += clock() - c0
        if progress and tick.index % 64 == 63:
            bar.update(64)

    try:
        t_fly = clock()
        flight.run(record)
        t_fly = clock() - t_fly
        bar.update(ticks - bar.n)
    except BaseException:
        recorder.close(summarize_flight=False)  # keep the rows flown so far
        raise
    finally:
        bar.close()
    c4 = clock()
    recorder.flush()
    t_rec += clock() - c4
    c5 = clock()
    summary = recorder.close()
    t_sum = clock() - c5
    assert summary is not None  # the recorder has the plan
    if stats is not None:
        wall = cpu_cost_s() - t_wall0
        dt = 1.0 / flight.rate_hz
        stats.update({
            "mission": mission.name, "uavs": mission.layout.size, "ticks": ticks, "rate_hz": flight.rate_hz,
            "plant": plant, "mission_s": (ticks - 1) * dt, "wall_s": wall,
            "speedup": (ticks - 1) * dt / wall if wall > 0 else math.inf,
            "controller_s": flight.kernel_s, "dynamics_s": max(t_fly - flight.kernel_s - t_rec, 0.0),
            "record_s": t_rec, "summary_s": t_sum, "log_dir": str(Path(log_dir)),
        })
    return summary
