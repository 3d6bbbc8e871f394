"""The verdict on a flight: were its deadlines met and did its safety margins hold?

:func:`flight_verdict` is a pure function of a flight's summary (``summary.json``, see
:func:`gcs_swarm.flightlog.summarize`); ``gcs-swarm simulate``, ``fly`` and ``demo`` all end with
its one line and exit with :data:`EXIT_VERDICT_FAILED` when it fails, so scripts and CI can rely
on the exit status:

=====  ===================================================================================
 0     the flight ended and the verdict passed
 1     an error: a bad mission file, a refused stage, a link or vehicle failure (one line)
 2     bad command-line usage (argparse)
 3     the flight ended but the verdict failed: a deadline missed beyond its tolerance, two
       uavs closer than the safety radius, or a uav closer to an obstacle than its safety
       distance (the line names the worst stage, uav and figure)
 4     the flight ended but a vehicle was not confirmed landed and disarmed (or, for
       ``--on-exit hold``, holding) by the landing deadline: the last line names each one with
       what it last reported (:mod:`gcs_swarm.live.landing`); this wins over 3
 130   interrupted (Ctrl-C or SIGTERM); the vehicles were told to land or hold
=====  ===================================================================================

A stage passes when its error at the deadline (the summary's ``max_err_m``, the largest over the
uavs alive then) is within the mission's deadline tolerance (``deadline_tolerance_m``; plan.json
has it too). Lost uavs are not counted against a deadline; the line says how many there were.
A flight that took over another's fleet (``fly --resume``: ``live.resumed_from`` in its summary)
is judged on the deadlines after its log starts; those before were the first flight's (the line
says how many, and where that log is).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["EXIT_NOT_CONFIRMED", "EXIT_VERDICT_FAILED", "Verdict", "flight_verdict"]

#: Exit status of ``simulate`` / ``fly`` / ``demo`` when the flight ended but its verdict failed.
EXIT_VERDICT_FAILED = 3
#: Exit status of ``fly`` / ``demo`` when a vehicle was not confirmed landed (or holding).
EXIT_NOT_CONFIRMED = 4


@dataclass(frozen=True)
class Verdict:
    """``ok``; ``line`` (what the commands print); ``failures`` (one text per failed check)."""

    ok: bool
    line: str
    failures: list[str] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        """0 when ``ok``, else :data:`EXIT_VERDICT_FAILED`."""
        return 0 if self.ok else EXIT_VERDICT_FAILED


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) else None


def flight_verdict(summary: Mapping[str, Any], *, deadline_tolerance_m: float | None = None) -> Verdict:
    """The verdict on the flight that ``summary`` describes.

    Parameters
    ----------
    summary : mapping
        The flight's summary (summary.json).
    deadline_tolerance_m : float, optional
        The largest error allowed at a deadline [m]; default ``summary["deadline_tolerance_m"]``.

    Returns
    -------
    Verdict
    """
    tol = _num(deadline_tolerance_m if deadline_tolerance_m is not None else summary.get("deadline_tolerance_m"))
    failures: list[str] = []
    stages = list(summary.get("stages") or [])
    worst: tuple[float, str, Any] | None = None
    unflown = []
    before: list[str] = []  # a takeover's: deadlines the crashed flight flew (its own log)
    resumed: Mapping[str, Any] = (summary.get("live") or {}).get("resumed_from") or {}
    t_start = _num((summary.get("flight") or {}).get("t_start"))
    for st in stages:
        err = _num(st.get("max_err_m"))
        deadline = _num(st.get("t_deadline"))
        if err is None and resumed and t_start is not None and deadline is not None and deadline <= t_start:
            before.append(str(st.get("name")))
            continue
        if err is None:
            unflown.append(str(st.get("name")))
            continue
        if worst is None or err > worst[0]:
            worst = (err, str(st.get("name")), st.get("worst_uav"))
        if tol is not None and err > tol:
            failures.append(f"stage '{st.get('name')}' missed its deadline: uav {st.get('worst_uav')} "
                            f"{err:.3f} m off its slot > tolerance {tol:.3f} m")
    if unflown:
        failures.append(f"stage{'s' if len(unflown) > 1 else ''} not flown to the deadline: "
                        + ", ".join(f"'{n}'" for n in unflown))
    if tol is None and stages:
        failures.append("no deadline tolerance known (summary.json has no deadline_tolerance_m)")
    pair = summary.get("min_pairwise_distance")
    if pair and pair.get("below_safety_radius"):
        u = pair.get("uavs") or ["?", "?"]
        failures.append(f"uavs {u[0]} and {u[1]} came {pair['distance_m']:.2f} m apart at t = {pair['t']:.1f} s "
                        f"< safety radius {pair['safety_radius_m']:g} m")
    cl = summary.get("min_obstacle_clearance")
    if cl and (cl.get("below_safety_distance") or cl.get("inside_obstacle")):
        where = (f"{-cl['clearance_m']:.2f} m inside" if cl["clearance_m"] < 0 else f"{cl['clearance_m']:.2f} m from")
        safety = cl.get("safety_distance_m")
        failures.append(f"uav {cl['uav']} came {where} obstacle {cl['obstacle']} at t = {cl['t']:.1f} s"
                        + (f" < safety distance {safety:g} m" if safety is not None else ""))

    parts = []
    if worst is not None and tol is not None:
        met = sum(1 for st in stages if _num(st.get("max_err_m")) is not None and st["max_err_m"] <= tol)
        parts.append(f"{met}/{len(stages) - len(before)} deadlines met within {tol:.3f} m (worst: stage "
                     f"'{worst[1]}', uav {worst[2]}, {worst[0]:.3f} m)")
    if before:
        parts.append(f"{len(before)} before the takeover at t = {t_start:.1f} s (in {resumed.get('log')}): "
                     + ", ".join(f"'{n}'" for n in before))
    if pair:
        parts.append(f"min separation {pair['distance_m']:.2f} m (safety radius {pair['safety_radius_m']:g} m)")
    if cl:
        parts.append(f"min obstacle clearance {cl['clearance_m']:.2f} m (obstacle {cl['obstacle']}"
                     + (f", safety distance {cl['safety_distance_m']:g} m)" if cl.get("safety_distance_m") is not None
                        else ")"))
    lost = (summary.get("flight") or {}).get("lost_uavs") or []
    if lost:
        parts.append(f"{len(lost)} uav{'s' if len(lost) > 1 else ''} lost (not counted): {lost[:10]}")
    if failures:
        line = "verdict: FAIL - " + "; ".join(failures)
        if parts:
            line += " [" + "; ".join(parts) + "]"
    else:
        line = "verdict: PASS - " + "; ".join(parts) if parts else "verdict: PASS"
    return Verdict(ok=not failures, line=line, failures=failures)
