"""The closed-loop prediction: the mission flown in memory on the autopilot that will fly it.

``gcs-swarm check`` and the live ground station before take-off ask one question: will this
mission, flown by this ground station on this autopilot, meet every deadline and keep every
distance? :func:`predict_flight` answers by flying it: the flight kernel (the live loop's own
decision, :class:`~gcs_swarm.flight.kernel.FlightKernel`) on the autopilot's model
(:mod:`gcs_swarm.flight.plants`), with the mission re-planned for that autopilot's loop delay as
``fly`` re-plans it, from the start the fleet will have, in the wind asked for. Each stage's
figures are the flight's (the true positions of the plant, the commands the kernel sent) and are
judged by the same rules as the loader's linear prediction (:mod:`gcs_swarm.mission.judgement`),
so a stage this admits is what the flight does, and a figure over its limit is never ``ok``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..autopilots import profile_for
from ..dynamics import Disturbance
from ..errors import FlightError
from ..mission.feasibility import omega_max_of, with_loop_latency
from ..mission.judgement import near_misses, problems
from ..mission.prediction import Feasibility, Problem, StagePrediction
from .fly import InMemoryFlight, InMemoryTick, LinkDelay
from .plants import PLANTS, PREDICTION_PHYSICS_HZ, kernel_autopilot, make_plant

if TYPE_CHECKING:
    from ..mission import Mission

__all__ = ["CLOSED_LOOP_BUDGET", "planned_for", "predict_flight"]

FloatArray = NDArray[np.float64]

#: The closed-loop prediction flies at most this many uav-ticks (43 uavs x 8,600 ticks for
#: paper_obstacle is 0.37 M); beyond, the loader's linear figures stand, with a warning.
CLOSED_LOOP_BUDGET = 2_000_000


def planned_for(mission: Mission, autopilot: str) -> Mission:
    """``mission`` re-planned for ``autopilot``'s loop delay, as ``fly`` re-plans it when it
    finds that autopilot (its profile's :attr:`~gcs_swarm.autopilots.AutopilotProfile.loop_latency_s`)."""
    kind = kernel_autopilot(autopilot)
    return with_loop_latency(mission, profile_for(kind).loop_latency_s)


class _Figures:
    """Per-stage figures of a closed-loop flight, gathered tick by tick (the observer)."""

    def __init__(self, mission: Mission, preds: list[StagePrediction]) -> None:
        self.mission = mission
        self.preds = preds
        n = mission.layout.size
        self.n_ob = mission.obstacles.count
        self.best_dt = [math.inf] * len(preds)
        c = mission.spec.control
        self.a_lim = c.accel_margin * mission.limits.max_accel_mps2
        self.dt = 1.0 / mission.control_rate_hz
        self.over_since = np.full(n, np.nan)
        self.sat_since = np.full(n, np.nan)
        # the path for the geofence's envelope: every uav's position twice a second
        self.path: list[FloatArray] = []
        self._path_every = max(1, round(0.5 * mission.control_rate_hz))
        self._ticks = 0

    def __call__(self, tick: InMemoryTick) -> None:
        out = tick.cmd.output
        if out is None or out.stage < 0:
            return
        s = out.stage
        p = self.preds[s]
        st = self.mission.stages[s]
        t = tick.t_s
        ts = t - st.t_start_s
        pos, vel = tick.plant.truth()
        if self._ticks % self._path_every == 0:
            self.path.append(np.array(pos, dtype=np.float64))
        self._ticks += 1
        acc = out.accel_ned_mps2
        a = np.sqrt(np.einsum("ij,ij->i", acc, acc))
        i = int(a.argmax())
        if a[i] > p.accel_mps2:
            p.accel_mps2, p.accel_uav, p.accel_t_s = float(a[i]), i, ts
        # how long a command stays over the allowance, and at the limit (the saturation flag)
        over = a > self.a_lim * (1.0 + 1e-9)
        self.over_since = np.where(over, np.where(np.isnan(self.over_since), t, self.over_since), np.nan)
        held = np.where(over, t - self.over_since + self.dt, 0.0)
        j = int(held.argmax())
        p.over_allowance_s = max(p.over_allowance_s, float(held[j]))
        sat = out.saturated
        self.sat_since = np.where(sat, np.where(np.isnan(self.sat_since), t, self.sat_since), np.nan)
        held = np.where(sat, t - self.sat_since + self.dt, 0.0)
        j = int(held.argmax())
        if held[j] > p.saturated_s:
            p.saturated_s, p.saturated_uav = float(held[j]), j
        vn = np.sqrt(np.einsum("ij,ij->i", vel, vel))
        i = int(vn.argmax())
        if vn[i] > p.speed_mps:
            p.speed_mps, p.speed_uav, p.speed_t_s = float(vn[i]), i, ts
        if len(pos) > 1:
            d, k = cKDTree(pos).query(pos, k=2)
            i = int(d[:, 1].argmin())
            if d[i, 1] < p.min_separation_m:
                p.min_separation_m, p.separation_uavs, p.separation_t_s = float(d[i, 1]), (i, int(k[i, 1])), ts
        if self.n_ob:
            cl = self.mission.obstacles.clearances_m(pos)
            who = cl.argmin(axis=0)
            for m in range(self.n_ob):
                if cl[who[m], m] < p.clearance_m[m]:
                    p.clearance_m[m], p.clearance_uav[m] = float(cl[who[m], m]), int(who[m])
        # the error at the deadline: the tick nearest it while the stage is in force (as the
        # flight's summary takes it), of the true positions against the real targets
        gap = abs(t - st.t_deadline_s)
        if gap <= self.best_dt[s]:
            self.best_dt[s] = gap
            err = np.sqrt(((pos - out.target_ned_m) ** 2).sum(axis=1))
            i = int(err.argmax())
            p.residual_m, p.residual_uav = float(err[i]), i


def predict_flight(mission: Mission, autopilot: str = "arducopter", *, start_ned_m: ArrayLike | None = None,
                   disturbance: Disturbance | None = None, link: LinkDelay | None = None,
                   setpoints: str = "velaccel", estimator_drift: bool = False, seed: int | None = 1,
                   replan: bool = True, resume_at_s: float | None = None, pace: float = 1.0,
                   perm: ArrayLike | None = None) -> tuple[Mission, Feasibility]:
    """Fly ``mission`` on ``autopilot``'s model and judge every stage (see the module docstring).

    Parameters
    ----------
    mission : Mission
        A loaded (checked) mission.
    autopilot : "arducopter", "px4" or "ideal"
        The plant (``"ardupilot"`` is taken for ``"arducopter"``).
    start_ned_m : array_like, shape (N, 3), optional
        Where the fleet starts the first stage [m; mission NED]; default the launch grid at the
        mission altitude (where ``fly`` forms the fleet up).
    disturbance : Disturbance, optional
        Wind and gusts on the airframe.
    link : LinkDelay, optional
        The telemetry's age and the setpoints' delay.
    setpoints : "velaccel" or "accel"
    estimator_drift : bool
        The autopilot's estimator error as vehicle-sim flies it (PX4's wandering velocity).
    seed : int, optional
        Seed of the disturbances and the estimator error.
    replan : bool
        Re-plan the mission for the autopilot's loop delay first, as ``fly`` does (default).
    resume_at_s, pace, perm
        What is left of a mission taken over (``fly --resume``): from this mission time, the
        fleet at rest at ``start_ned_m``, flying the slot assignment ``perm``, the mission clock
        at ``pace``; the stages whose deadlines passed before it are not judged.

    Returns
    -------
    (Mission, Feasibility)
        The mission as it will be flown (re-planned), and the prediction: per stage the
        flight's figures (``method`` ``closed-loop``), the refusals and the near misses,
        ``autopilot`` the plant's name. Over :data:`CLOSED_LOOP_BUDGET` the loader's linear
        figures are returned with a warning saying so.
    """
    autopilot = "arducopter" if autopilot == "ardupilot" else autopilot
    if autopilot not in PLANTS:
        raise ValueError(f"predict_flight: autopilot must be one of {', '.join(PLANTS)}, got {autopilot!r}")
    flown = planned_for(mission, autopilot) if replan and autopilot != "ideal" else mission
    base = flown.feasibility
    if base is None:
        raise ValueError(f"predict_flight: mission {mission.name} is not checked (load it with load_mission)")
    n = flown.layout.size
    ticks = math.floor(flown.duration_s * flown.control_rate_hz + 1e-9) + 1
    w_max = omega_max_of(flown)
    if n * ticks > CLOSED_LOOP_BUDGET:
        warn = Problem(-1, "stages", None, (
            f"{n} uavs x {ticks} ticks is over the closed-loop prediction's budget ({CLOSED_LOOP_BUDGET:,} "
            "uav-ticks): the figures are the linear prediction's (the laws on the ideal airframe, no safety "
            "term, no saturation)"), "budget")
        return flown, replace(base, warnings=[*base.warnings, warn])
    start = flown.start_ned_m if start_ned_m is None else np.asarray(start_ned_m, dtype=np.float64)
    plant = make_plant(autopilot, start, flown.limits, disturbance=disturbance, estimator_drift=estimator_drift,
                       seed=seed, physics_rate_hz=PREDICTION_PHYSICS_HZ)
    n_ob = flown.obstacles.count
    preds = [StagePrediction(index=p.index, name=p.name, a0=p.a0, change_m=p.change_m, moved_m=p.moved_m,
                             clearance_m=[math.inf] * n_ob, clearance_uav=[0] * n_ob, method="closed-loop")
             for p in base.stages]
    flight = InMemoryFlight(flown, plant, setpoints=setpoints, link=link, resume_at_s=resume_at_s, pace=pace,
                            perm=perm)
    figures = _Figures(flown, preds)
    stopped: list[Problem] = []
    try:
        flight.run(figures)
    except FlightError as exc:  # the governor stopped the flight: it would not fly
        stage = max((p.index for p in preds if p.speed_mps > 0), default=0)
        stopped.append(Problem(stage, f"stages[{stage}]", flown.stages[stage].name, (
            f"stage '{flown.stages[stage].name}': {exc}"), "saturation"))
    slowed = [e for e in flight.events if e.kind in ("slowed", "held")]
    # a takeover flies, and is judged on, what is left
    judged = preds if resume_at_s is None else [
        p for p in preds if flown.stages[p.index].t_deadline_s > resume_at_s + 1e-9]
    refusals = ([r for r in base.refusals if r.stage < 0] if resume_at_s is None else []) + stopped + problems(
        flown, judged, w_max)
    warnings = near_misses(flown, judged) + [Problem(-1, "stages", None, (
        f"the flight's governor {e.kind} it at t = {e.t_s:.1f} s: {e.fields['reason']}"), "saturation") for e in slowed]
    return flown, Feasibility(stages=preds, scalings=base.scalings, refusals=refusals, warnings=warnings,
                              closed_loop=True, start_ned_m=start, detours=base.detours, notes=list(base.notes),
                              autopilot=autopilot,
                              path_ned_m=np.concatenate(figures.path) if figures.path else None)
