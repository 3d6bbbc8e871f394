"""The fence of a mission: its ``geofence:`` section, or its envelope plus a margin.

:func:`mission_fence` builds the :class:`~.geometry.Fence` every vehicle gets: the inclusion
zone of the mission file, or the polygon round every path the closed-loop prediction flies
(``gcs-swarm check``'s, :attr:`Feasibility.path_ned_m`) and the launch grid (take-off and
landing), grown by ``margin_m``; the ceiling ``altitude_m + margin_m`` unless given.
:func:`check_fence` judges a path against it (the verdict ``check`` prints).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .geometry import Fence, Zone, envelope_polygon

if TYPE_CHECKING:
    from ..mission import Mission
    from ..mission.geofence_schema import FenceCircleSpec, FencePolygonSpec

__all__ = ["FenceVerdict", "check_fence", "fence_report", "mission_fence"]


def _zone(spec: FencePolygonSpec | FenceCircleSpec) -> Zone:
    if spec.type == "circle":
        return Zone.circle(spec.center_ne_m, spec.radius_m)
    return Zone.polygon(spec.vertices_ne_m)


def mission_fence(mission: Mission, path_ned_m: ArrayLike | None = None, *,
                  also_ne_m: ArrayLike | None = None) -> Fence:
    """The fence of ``mission`` (see the module); ``path_ned_m`` (M, 3) [m; mission NED] the
    positions the prediction flew (default: the mission's own feasibility's, else the leader's
    route sampled once a second with the formation's reach round it); ``also_ne_m`` (K, 2) [m]
    more points inside it (where the vehicles stand: they take off and land there)."""
    g = mission.spec.geofence
    if g.inclusion is not None:
        inclusion, source = _zone(g.inclusion), "mission"
    else:
        pts = [mission.launch_ned_m[:, :2]]
        if also_ne_m is not None:
            pts.append(np.asarray(also_ne_m, dtype=np.float64).reshape(-1, 2))
        if path_ned_m is None and mission.feasibility is not None:
            path_ned_m = mission.feasibility.path_ned_m
        if path_ned_m is not None:
            pts.append(np.asarray(path_ned_m, dtype=np.float64).reshape(-1, 3)[:, :2])
        else:  # no closed-loop path: the route with the formation's largest reach round it
            t = np.arange(0.0, mission.duration_s + 1.0, 1.0)
            lead = np.array([mission.route.state(float(x))[0][:2] for x in t])
            reach = max(float(np.linalg.norm(s.slots_virtual_ned_m[:, :2], axis=1).max()) for s in mission.stages)
            ring = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)]) * reach
            pts.append((lead[:, None, :] + ring[None]).reshape(-1, 2))
        inclusion, source = Zone.polygon(envelope_polygon(np.concatenate(pts), g.margin_m)), "envelope"
    ceiling = g.ceiling_m if g.ceiling_m is not None else mission.altitude_m + g.margin_m
    return Fence(inclusion=inclusion, exclusions=tuple(_zone(z) for z in g.exclusions), ceiling_m=float(ceiling),
                 floor_m=g.floor_m, margin_m=g.margin_m, action=g.action, source=source)


@dataclass(frozen=True)
class FenceVerdict:
    """Whether a path stays inside a fence: the tightest clearances [m] and the breaches."""

    fence: Fence
    horizontal_clearance_m: float
    vertical_clearance_m: float
    breaches: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.breaches

    def line(self) -> str:
        if self.ok:
            return (f"  the plan stays inside: {self.horizontal_clearance_m:.1f} m from the nearest edge, "
                    f"{self.vertical_clearance_m:.1f} m under the ceiling")
        more = f" (+{len(self.breaches) - 3} more)" if len(self.breaches) > 3 else ""
        return "  the plan leaves the fence: " + "; ".join(self.breaches[:3]) + more


def check_fence(fence: Fence, path_ned_m: ArrayLike, *, names: list[str] | None = None) -> FenceVerdict:
    """Judge ``path_ned_m`` (M, 3) [m; mission NED] against ``fence``: one breach line per
    distinct reason (the first position that has it), the floor not judged (the path climbs
    through it at take-off)."""
    p = np.asarray(path_ned_m, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    why = fence.breaches(p, floor_armed=False)
    seen: dict[str, str] = {}
    for k, w in enumerate(why):
        if w is None:
            continue
        key = w.split(" ", 2)[-1]
        if key not in seen:
            where = p[k]
            seen[key] = f"{w} at [{where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}]"
    h, v = fence.clearance_m(p)
    return FenceVerdict(fence, h, v, tuple(seen.values()))




def fence_report(mission: Mission, path_ned_m: ArrayLike | None) -> tuple[dict[str, object], FenceVerdict | None]:
    """The fence of ``mission`` and the verdict on ``path_ned_m`` (None without a path) for
    ``gcs-swarm check``: a JSON-ready dict and the verdict."""
    fence = mission_fence(mission, path_ned_m)
    inc = fence.inclusion
    out: dict[str, object] = {
        "enabled": mission.spec.geofence.enabled, "source": fence.source, "action": fence.action,
        "margin_m": fence.margin_m, "ceiling_m": fence.ceiling_m, "floor_m": fence.floor_m,
        "inclusion": ({"type": "circle", "center_ne_m": inc.center_ne_m.round(2).tolist(), "radius_m": inc.radius_m}
                      if inc.kind == "circle" else {"type": "polygon", "vertices_ne_m": inc.vertices_ne_m.round(2).tolist()}),
        "exclusions": len(fence.exclusions)}
    if path_ned_m is None:
        return out, None
    verdict = check_fence(fence, path_ned_m)
    out.update(inside=verdict.ok, horizontal_clearance_m=round(verdict.horizontal_clearance_m, 2),
               vertical_clearance_m=round(verdict.vertical_clearance_m, 2), breaches=list(verdict.breaches))
    return out, verdict
