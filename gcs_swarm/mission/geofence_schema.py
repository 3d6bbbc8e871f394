"""The mission file's ``geofence:`` section: pydantic v2 models (see :mod:`gcs_swarm.fence`).

Every position is in the mission frame: local NED metres from the leader's start point on the
ground, north and east as ``[north, east]``; altitudes are metres above that start (up
positive). Without the section, a fence is still built: the mission's envelope plus
``margin_m`` (:func:`gcs_swarm.fence.mission_fence`).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator

__all__ = ["BREACH_ACTIONS", "MAX_VERTICES", "FenceCircleSpec", "FencePolygonSpec", "GeofenceSpec", "polygon_problem"]

Num = Annotated[float, Strict()]
Pos = Annotated[Num, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[Num, Field(ge=0, allow_inf_nan=False)]
Vec2 = Annotated[list[Annotated[Num, Field(allow_inf_nan=False)]], Field(min_length=2, max_length=2)]

#: What a vehicle's autopilot does when it breaches the fence (the profiles map each to its
#: parameter value: ArduCopter FENCE_ACTION, PX4 GF_ACTION).
BREACH_ACTIONS = ("rtl", "land", "hold", "report")
#: Most vertices one polygon may have (ArduPilot keeps its fence in a small storage area).
MAX_VERTICES = 70


def polygon_problem(vertices_ne_m: list[list[float]]) -> str:
    """Why ``vertices_ne_m`` [m] is not a simple polygon with area ("" when it is one): two
    corners the same, or two edges that cross (an autopilot's inside test needs neither)."""
    pts = [(float(a), float(b)) for a, b in vertices_ne_m]
    n = len(pts)
    area = 0.5 * sum(pts[i][0] * pts[(i + 1) % n][1] - pts[(i + 1) % n][0] * pts[i][1] for i in range(n))
    for i in range(n):
        for j in range(i + 1, n):
            if pts[i] == pts[j]:
                return f"corners {i} and {j} are the same point {list(pts[i])}"
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # neighbours through the closing edge
            c, d = pts[j], pts[(j + 1) % n]
            if _cross(a, b, c, d):
                return f"edges {i}-{(i + 1) % n} and {j}-{(j + 1) % n} cross (the corners must go round in order)"
    if abs(area) < 1e-6:
        return "the polygon has no area (its corners are on one line)"
    return ""


def _cross(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float], d: tuple[float, float]) -> bool:
    def orient(p: tuple[float, float], q: tuple[float, float], r: tuple[float, float]) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    return (orient(a, b, c) * orient(a, b, d) < 0) and (orient(c, d, a) * orient(c, d, b) < 0)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FencePolygonSpec(_Strict):
    type: Literal["polygon"]
    vertices_ne_m: list[Vec2] = Field(min_length=3, max_length=MAX_VERTICES,
                                      title="corners [north, east; m, mission frame], in order")

    @model_validator(mode="after")
    def _simple(self) -> FencePolygonSpec:
        why = polygon_problem(self.vertices_ne_m)
        if why:
            raise ValueError(why)
        return self


class FenceCircleSpec(_Strict):
    type: Literal["circle"]
    center_ne_m: Vec2 = Field(title="centre [north, east; m, mission frame]")
    radius_m: Pos = Field(title="radius [m]")


Zone = Annotated[FencePolygonSpec | FenceCircleSpec, Field(discriminator="type")]


class GeofenceSpec(_Strict):
    enabled: bool = Field(True, title="upload and enable the fence on every vehicle before take-off")
    inclusion: Zone | None = Field(
        None, title="where the fleet may fly (polygon or circle); default the mission's envelope plus margin_m")
    exclusions: list[Zone] = Field(default_factory=list, title="zones no vehicle may enter")
    ceiling_m: Pos | None = Field(None, title="highest altitude above the start [m]; default altitude_m + margin_m")
    floor_m: NonNeg | None = Field(None, title="lowest altitude above the start once reached [m]; default none")
    margin_m: Pos = Field(5.0, title="room between the planned paths and the fence [m]")
    action: Literal["rtl", "land", "hold", "report"] = Field(
        "rtl", title="what a breaching vehicle's autopilot does: rtl, land, hold or report")

    @model_validator(mode="after")
    def _layers(self) -> GeofenceSpec:
        if self.ceiling_m is not None and self.floor_m is not None and self.floor_m >= self.ceiling_m:
            raise ValueError(f"floor_m ({self.floor_m:g}) must be below ceiling_m ({self.ceiling_m:g})")
        return self
