"""The mission file's schema: pydantic v2 models of the YAML (see :mod:`gcs_swarm.mission`)."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    model_validator,
)

from .geofence_schema import GeofenceSpec

__all__ = [
    "MAX_UAVS",
    "ControlSpec",
    "CylinderSpec",
    "FleetSpec",
    "GeofenceSpec",
    "LimitsSpec",
    "MissionSpec",
    "ObstaclesSpec",
    "OriginSpec",
    "RouteSpec",
    "SegmentSpec",
    "SphereSpec",
    "StageSpec",
    "TurnSpec",
]

# Numbers are numbers: a YAML string or boolean is never coerced into a float or an int
# (``speed_mps: "4"`` and ``speed_mps: true`` are refused; an int is a valid float).
Num = Annotated[float, Strict()]
Int = Annotated[int, Strict()]

#: Most UAVs a mission may have (the link is benchmarked at 1,000 UAVs, the controller step at 10,000).
MAX_UAVS = 10_000
Vec2 = Annotated[list[Num], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[Num], Field(min_length=3, max_length=3)]
Pos = Annotated[Num, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[Num, Field(ge=0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LimitsSpec(_Strict):
    max_accel_mps2: Pos = Field(4.0, title="largest acceleration norm [m/s^2]")
    max_speed_mps: Pos = Field(10.0, title="largest speed norm [m/s]")
    accel_lag_s: NonNeg = Field(0.15, title="lag of the achieved behind the commanded acceleration [s]")


class FleetSpec(_Strict):
    groups: Annotated[Int, Field(ge=1, title="number of groups (co-leaders)")]
    followers_per_group: Annotated[Int, Field(ge=0, title="followers in each group")]
    spacing_m: Pos = Field(title="nearest-neighbour distance inside a group in the standard configuration [m]")
    group_spacing_m: Pos | None = Field(None, title="nearest distance between co-leader slots [m]; default 2 r_group + spacing")
    coleader_pattern: list[Vec2] | None = Field(
        None, title="custom co-leader slots relative to the leader [forward, right; m]; default Eq. 49 pattern")
    follower_pattern: list[Vec2] | None = Field(
        None, title="custom follower slots relative to the co-leader [forward, right; m]; default Eq. 49 pattern")
    launch_spacing_m: Pos | None = Field(None, title="pitch of the launch grid [m]; default spacing_m")
    safety_radius_m: Pos = Field(title="no two UAVs closer than this [m]")
    sensing_radius_m: Pos | None = Field(None, title="pairs closer than this repel [m]; default mid-way to the closest slots")
    limits: LimitsSpec = Field(default_factory=LimitsSpec)

    @model_validator(mode="after")
    def _fleet_size(self) -> FleetSpec:
        n = 1 + self.groups * (1 + self.followers_per_group)
        if n > MAX_UAVS:
            raise ValueError(f"{self.groups} groups x (1 + {self.followers_per_group} followers) + 1 leader "
                             f"= {n:,} uavs, more than the {MAX_UAVS:,} a mission may have")
        return self


class TurnSpec(_Strict):
    radius_m: Pos = Field(title="turn radius [m]")
    angle_deg: Num = Field(title="heading change [deg], positive to the right", allow_inf_nan=False)


class SegmentSpec(_Strict):
    leg_m: Pos | None = Field(None, title="straight leg length [m]")
    turn: TurnSpec | None = None

    @model_validator(mode="after")
    def _one_of(self) -> SegmentSpec:
        if (self.leg_m is None) == (self.turn is None):
            raise ValueError("a route segment is either leg_m: LENGTH or turn: {radius_m, angle_deg}")
        return self


class RouteSpec(_Strict):
    heading_deg: Num = Field(0.0, title="initial heading [deg from north, clockwise]", allow_inf_nan=False)
    speed_mps: Pos = Field(title="cruise speed of the swarm leader [m/s]")
    accel_mps2: Pos = Field(0.5, title="acceleration from rest to cruise [m/s^2]")
    segments: list[SegmentSpec] = Field(default_factory=list)


def _latlon(value: list[float]) -> list[float]:
    """A WGS-84 latitude and longitude [deg] (and, for a sphere, an altitude [m AMSL]) in range."""
    lat, lon = value[0], value[1]
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"latitude must be within -90..90 deg, got {lat!r}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"longitude must be within -180..180 deg, got {lon!r}")
    if len(value) > 2 and not (math.isfinite(value[2]) and -1000.0 <= value[2] <= 10000.0):
        raise ValueError(f"altitude must be within -1000..10000 m AMSL, got {value[2]!r}")
    return value


LatLon = Annotated[Vec2, AfterValidator(_latlon)]
LatLonAlt = Annotated[Vec3, AfterValidator(_latlon)]


class OriginSpec(_Strict):
    """Where the mission's local NED frame lies on the Earth: the leader's start point (WGS-84)."""

    lat_deg: Annotated[Num, Field(ge=-90, le=90, allow_inf_nan=False, title="latitude [deg, WGS-84]")]
    lon_deg: Annotated[Num, Field(ge=-180, le=180, allow_inf_nan=False, title="longitude [deg, WGS-84]")]
    alt_amsl_m: Annotated[Num, Field(ge=-1000, le=10000, allow_inf_nan=False,
                                     title="altitude of the ground there [m AMSL]")]


def _origin_kind(value: object) -> str:
    """``origin:`` is a mapping (a fixed point) or a word (``home``)."""
    return "fixed" if isinstance(value, dict | OriginSpec) else "home"


class SphereSpec(_Strict):
    type: Literal["sphere"]
    center_ned_m: Vec3 | None = Field(None, title="centre [north, east, down; m, mission NED]")
    center_latlon_alt: LatLonAlt | None = Field(
        None, title="centre [lat deg, lon deg, alt m AMSL; WGS-84] (needs the mission's origin)")
    radius_m: Pos

    @model_validator(mode="after")
    def _one_centre(self) -> SphereSpec:
        if (self.center_ned_m is None) == (self.center_latlon_alt is None):
            raise ValueError("a sphere has either center_ned_m: [n, e, d] or center_latlon_alt: [lat, lon, alt_amsl_m]")
        return self


class CylinderSpec(_Strict):
    type: Literal["cylinder"]
    center_ne_m: Vec2 | None = Field(None, title="axis position [north, east; m]")
    center_latlon_deg: LatLon | None = Field(
        None, title="axis position [lat, lon; deg, WGS-84] (needs the mission's origin)")
    radius_m: Pos
    height_m: Pos | None = Field(None, title="height above the start level [m]; omitted: unbounded")

    @model_validator(mode="after")
    def _one_centre(self) -> CylinderSpec:
        if (self.center_ne_m is None) == (self.center_latlon_deg is None):
            raise ValueError("a cylinder has either center_ne_m: [n, e] or center_latlon_deg: [lat, lon]")
        return self


class ObstaclesSpec(_Strict):
    safety_distance_m: NonNeg = Field(2.0, title="smallest clearance allowed to any obstacle surface [m]")
    sensing_band_m: Pos | None = Field(
        None, title="repulsion acts within safety + band [m]; default max(2, spacing_m / 2)")
    detour_margin_m: NonNeg = Field(
        1.0, title="room a detour leaves beyond safety + band for tracking error and wind [m]")
    items: list[Annotated[SphereSpec | CylinderSpec, Field(discriminator="type")]] = Field(default_factory=list)


class StageSpec(_Strict):
    name: str = Field(min_length=1)
    kind: Literal["form", "reshape", "turn", "restore"]
    t_start_s: NonNeg
    duration_s: Pos = Field(title="prescribed time T of the stage [s]")
    group_scale: Pos = Field(1.0, title="scale of each group about its co-leader (1/lambda of Eq. 43)")
    coleader_slots_m: list[Vec2] | None = Field(
        None, title="reshape: co-leader slots relative to the leader [forward, right; m]")
    stretch: Vec2 | None = Field(None, title="reshape: scale the standard co-leader slots by [forward, right]")
    heading_deg: Num | None = Field(None, title="formation heading at the deadline [deg]; default the route's",
                                      allow_inf_nan=False)


class ControlSpec(_Strict):
    rate_hz: Pos = Field(20.0, title="control rate [Hz]")
    nominal_omega_rad_s: Pos = Field(0.05, title="natural frequency of the nominal law [rad/s]")
    zeta: Pos = Field(1.0, title="damping ratio of the nominal law")
    leader_omega_rad_s: Pos = Field(0.5, title="natural frequency of the leader's route tracking [rad/s]")
    vertical_omega_rad_s: Pos = Field(
        0.5, title="natural frequency that holds the formation's altitude [rad/s]; not time-scaled")
    mutual_weight: NonNeg = Field(0.5, title="weight of the co-leader / follower mutual terms (1 = Eq. 48)")
    omega_max_rad_s: Pos | None = Field(
        None, title="cap on the time-scaled frequency [rad/s]; default 0.5 / (fleet.limits.accel_lag_s + "
                    "1/rate_hz + the loop delay, 0.15 s unless re-planned for the autopilots and link)")
    repulsion_mps2: Pos | None = Field(None, title="barrier scale [m/s^2]; default max_accel_mps2")
    accel_margin: Annotated[Num, Field(gt=0, le=1)] = Field(0.8, title="share of max_accel a stage may plan to use")
    speed_margin: Annotated[Num, Field(gt=0, le=1)] = Field(0.9, title="share of max_speed a stage may plan to use")
    deadline_tolerance_frac: Annotated[Num, Field(gt=0, le=0.5)] = Field(
        0.05, title="allowed error at a deadline, as a fraction of spacing_m")


class MissionSpec(_Strict):
    name: str = Field(min_length=1)
    origin: Annotated[Annotated[OriginSpec, Tag("fixed")] | Annotated[Literal["home"], Tag("home")],
                      Discriminator(_origin_kind)] | None = Field(
        None, title="the local frame's origin (the leader's start) on the Earth: {lat_deg, lon_deg, alt_amsl_m}, "
                    "or home (the leader's home, known in flight); omitted: wherever the leader stands")
    altitude_m: Pos = Field(title="flight altitude above the start [m]")
    duration_s: Pos | None = Field(None, title="mission end [s]; default the last deadline")
    fleet: FleetSpec
    route: RouteSpec
    obstacles: ObstaclesSpec = Field(default_factory=ObstaclesSpec)
    stages: list[StageSpec] = Field(min_length=1)
    control: ControlSpec = Field(default_factory=ControlSpec)
    geofence: GeofenceSpec = Field(default_factory=GeofenceSpec,
                                   title="the fence the autopilots enforce (gcs_swarm.fence); default the envelope + 5 m")
