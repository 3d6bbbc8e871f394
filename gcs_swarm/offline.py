"""The offline closed-loop flight: the swarm controller flying the simulator's dynamics model.

:func:`simulate` flies a mission in-process, with no MAVLink in between: at every control tick
the controller (:class:`gcs_swarm.control.SwarmController`, through the loop policy the live
ground station flies: :class:`gcs_swarm.flight.policy.ControlPolicy`) reads the state of
:class:`gcs_swarm.dynamics.PointMassModel` (the same model the simulated autopilots use), its
acceleration command is recorded with :class:`gcs_swarm.flightlog.FlightRecorder` and then
applied for one control period. The loop is fixed-step at the ground station's control rate::

    for k in range(ticks):                 # t = k / rate_hz, 0 <= t <= mission.duration_s
        _, out, _ = policy.accel("mission", t, model.pos_ned_m, model.vel_ned_mps)
        recorder.record(t, model.pos_ned_m, model.vel_ned_mps, out, stage_name)
        model.step(out.accel_ned_mps2, 1 / rate_hz)

so the command is held for a full period, as it is on a real link (zero-order hold). A fixed
step is also what the prescribed-time gains need: an adaptive solver would shrink its step
without end as the gains grow toward a deadline.

``plant="ardupilot"`` or ``"px4"`` flies the same loop through that autopilot's position
controller and airframe instead (:mod:`vehicle_sim.poscontrol`, fitted to recordings of the
real autopilots), with the setpoints the live ground station sends (``setpoints``: velocity +
acceleration by default, or acceleration only): a fast, in-memory prediction of how a real
fleet answers, with no MAVLink in between.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from .dynamics import PointMassModel
from .flightlog import FlightRecorder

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
    latency_s: float = 0.0,
) -> dict[str, Any]:
    """Fly ``mission`` on the point-mass model and write its flight log to ``log_dir``.

    Parameters
    ----------
    mission : Mission or path
        A loaded mission, or the path of a mission YAML file (read with ``load_mission``).
    log_dir : str or Path
        Where flight.csv, plan.json and summary.json are written (created if missing).
    rate_hz : float, optional
        Control rate [Hz]; default ``mission.control_rate_hz``. The model is stepped once per
        control period.
    time_scaling : bool
        False flies the same stages with the nominal gains only (no prescribed-time scaling).
    progress : bool
        Show a progress bar (tqdm) on stderr.
    plant : "ideal", "ardupilot" or "px4"
        What flies the commands: the point-mass model, or that autopilot's position controller
        and airframe.
    setpoints : "velaccel" or "accel"
        With an autopilot plant, what the loop sends it (velocity + acceleration feed-forward,
        as the live ground station does, or acceleration only).
    latency_s : float
        Telemetry latency [s], rounded to whole control periods: the controller sees the state
        that old, extrapolated by its velocity over the age (as the live loop does).
    stats : dict, optional
        If given, filled with wall-clock figures of the run: ``ticks``, ``rate_hz``,
        ``mission_s``, ``wall_s``, ``speedup`` (mission time / wall time), ``controller_s``,
        ``dynamics_s``, ``record_s`` (buffering and writing rows) and ``summary_s``.

    Returns
    -------
    dict
        The flight's summary (:func:`gcs_swarm.flightlog.summarize`), as written to summary.json.

    Raises
    ------
    MissionError
        The mission file is invalid (or a stage infeasible: :class:`InfeasibleStageError`).
    ValueError
        ``rate_hz`` is not a positive number.
    """
    from .flight import ControlPolicy
    from .mission import load_mission

    if isinstance(mission, str | os.PathLike):
        mission = load_mission(Path(mission))
    rate = float(mission.control_rate_hz if rate_hz is None else rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"simulate: rate_hz must be a positive number, got {rate_hz!r}")
    dt = 1.0 / rate
    duration = float(mission.duration_s)
    # t_k = k / rate for every k with t_k <= duration (the small slack keeps the last tick
    # when duration * rate is an integer computed with rounding error).
    ticks = math.floor(duration * rate + 1e-9) + 1

    t_wall0 = time.perf_counter()
    # What the live loop's controller does, on a mission clock that reads t = k / rate_hz: the
    # fleet time of this fixed-step flight, started at 0 (every vehicle flown: alive=None).
    policy = ControlPolicy(mission, time_scaling=time_scaling)
    policy.start_mission(0.0)
    ctrl = policy.ctrl
    step = policy.accel
    pos0, vel0 = ctrl.initial_state()
    if plant == "ideal":
        model = PointMassModel.at_rest(pos0, mission.limits)
        model.vel_ned_mps[:] = vel0
        apply = model.step
    elif plant in ("ardupilot", "px4"):
        model, apply = _autopilot_plant(plant, setpoints, pos0, vel0, mission, dt)
    else:
        raise ValueError(f"simulate: plant must be 'ideal', 'ardupilot' or 'px4', got {plant!r}")
    lag_ticks = max(0, round(float(latency_s) * rate))
    last_accel = None
    history: list[tuple[Any, Any]] = []
    stage_names: dict[int, str] = {}
    t_ctrl = t_dyn = t_rec = 0.0
    clock = time.perf_counter
    bar = tqdm(total=ticks, unit="tick", desc=mission.name, file=sys.stderr, mininterval=0.5,
               disable=not progress, dynamic_ncols=True)
    recorder = FlightRecorder(log_dir, mission.layout, plan=ctrl.plan())
    try:
        for k in range(ticks):
            t = k / rate
            c0 = clock()
            if lag_ticks:
                history.append((model.pos_ned_m.copy(), model.vel_ned_mps.copy()))
                p_seen, v_seen = history[max(0, len(history) - 1 - lag_ticks)]
                if len(history) > lag_ticks + 1:
                    history.pop(0)
                age = lag_ticks * dt
                a_last = last_accel if last_accel is not None else 0.0
                _, out, _ = step("mission", t, p_seen + v_seen * age + (0.5 * age * age) * a_last,
                                 v_seen + age * a_last)
                assert out is not None  # a running mission
                last_accel = out.accel_ned_mps2
            else:
                _, out, _ = step("mission", t, model.pos_ned_m, model.vel_ned_mps)
                assert out is not None
            c1 = clock()
            stage = out.stage
            name = stage_names.get(stage)
            if name is None:
                name = ctrl.stage_name(stage) if stage >= 0 else ""
                stage_names[stage] = name
            recorder.record(t, model.pos_ned_m, model.vel_ned_mps, out, name or None)
            c2 = clock()
            apply(out.accel_ned_mps2, dt)
            c3 = clock()
            t_ctrl += c1 - c0
            t_rec += c2 - c1
            t_dyn += c3 - c2
            if progress and k % 64 == 63:
                bar.update(64)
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
        wall = time.perf_counter() - t_wall0
        stats.update({
            "mission": mission.name, "uavs": mission.layout.size, "ticks": ticks, "rate_hz": rate,
            "mission_s": (ticks - 1) * dt, "wall_s": wall, "speedup": (ticks - 1) * dt / wall,
            "controller_s": t_ctrl, "dynamics_s": t_dyn, "record_s": t_rec, "summary_s": t_sum,
            "log_dir": str(Path(log_dir)),
        })
    return summary


def _autopilot_plant(flavour: str, setpoints: str, pos0: Any, vel0: Any, mission: Mission,
                     dt: float) -> tuple[PointMassModel, Any]:
    """A fleet of ``flavour`` position controllers in flight at ``pos0`` and the function that
    sends them one control period's setpoints and flies it."""
    import numpy as np

    from vehicle_sim.homes import DEFAULT_HOME
    from vehicle_sim.state import FleetState

    from .control.feedforward import DRAG_FEEDFORWARD_PER_S, VelocityReference, lead_limit_mps

    if setpoints not in ("velaccel", "accel"):
        raise ValueError(f"simulate: setpoints must be 'velaccel' or 'accel', got {setpoints!r}")
    n = len(pos0)
    # the autopilot's response with an exact estimator: the ground station flies the truth here,
    # so PX4 SIH's wandering velocity error (vehicle-sim's default) has no part in it
    fs = FleetState(np.tile(DEFAULT_HOME, (n, 1)), autopilot=flavour, vel_bias_mps=0.0)
    m = fs.model
    m.ground_down_m[:] = np.inf  # free flight, like the ideal plant
    m.pos_ned_m[:] = pos0
    m.vel_ned_mps[:] = vel0
    fs.armed[:] = True
    lim = mission.limits
    ref = VelocityReference(n, max_speed_mps=lim.max_speed_mps, max_lead_mps=lead_limit_mps(lim.max_accel_mps2),
                            drag_per_s=DRAG_FEEDFORWARD_PER_S[flavour])
    everyone = np.ones(n, dtype=bool)
    physics_dt = 0.01
    steps = max(1, round(dt / physics_dt))
    t = [0.0]

    def apply(accel: Any, period_s: float) -> None:
        a = np.asarray(accel, dtype=np.float64)
        if setpoints == "velaccel":
            v, ff = ref.update(t[0], a, m.vel_ned_mps, everyone)
            for i in range(n):
                fs.set_targets(i, vel=v[i], acc=ff[i])
        else:
            for i in range(n):
                fs.queue_accel(i, *a[i])
        h = period_s / steps
        for _ in range(steps):
            fs.step(h)
        t[0] += period_s

    return m, apply

