"""Where a mission lies on the Earth: its ``origin`` and the obstacles given in latitude / longitude.

A mission is flown in a local NED frame [m] whose origin is the leader's start point on the
ground. ``origin: {lat_deg, lon_deg, alt_amsl_m}`` (WGS-84) puts that point on the Earth: the
fleet must then stand at its launch slots around it, obstacles may be written as
``center_latlon_deg: [lat, lon]`` (cylinders) or ``center_latlon_alt: [lat, lon, alt_amsl_m]``
(spheres), and every position of the plan has a latitude, longitude and altitude AMSL.
``origin: home`` takes the leader's home (HOME_POSITION, else its first GLOBAL_POSITION_INT) in
flight; it is not known before, so it cannot place a latitude / longitude obstacle.

The conversions are pymap3d's (``geodetic2ned`` / ``ned2geodetic`` on the WGS-84 ellipsoid),
the same the link's common frame uses (:mod:`gcs_swarm.link.frames`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

from .schema import CylinderSpec, MissionSpec, SphereSpec

__all__ = ["fixed_origin", "ned_to_geodetic", "obstacle_centres_ned_m"]

FloatArray = NDArray[np.float64]
Geodetic = tuple[float, float, float]


def fixed_origin(spec_or_mission: Any) -> Geodetic | None:
    """The mission's origin (lat [deg], lon [deg], alt [m AMSL]) when the file fixes it; None
    for ``origin: home`` or no origin (``spec_or_mission``: a MissionSpec or a Mission)."""
    spec = getattr(spec_or_mission, "spec", spec_or_mission)
    o = spec.origin
    if o is None or isinstance(o, str):
        return None
    return (float(o.lat_deg), float(o.lon_deg), float(o.alt_amsl_m))


def ned_to_geodetic(pos_ned_m: ArrayLike, origin: Geodetic) -> FloatArray:
    """Positions (..., 3) [m; mission NED] -> (..., 3) [lat deg, lon deg, alt m AMSL; WGS-84]."""
    p = np.asarray(pos_ned_m, dtype=np.float64)
    lat, lon, alt = pymap3d.ned2geodetic(p[..., 0], p[..., 1], p[..., 2], *origin)
    return np.stack([np.asarray(lat), np.asarray(lon), np.asarray(alt)], axis=-1)


def obstacle_centres_ned_m(spec: MissionSpec, err: Callable[[str, str, Any], Exception]
                           ) -> tuple[FloatArray, FloatArray]:
    """The centres of the mission's spheres (S, 3) [m; NED] and cylinders (C, 2) [m; NE], those
    given in latitude / longitude converted about the origin.

    ``err(message, field, value)`` makes the error raised for a latitude / longitude obstacle
    in a mission without a fixed origin (the field is the obstacle's).
    """
    origin = fixed_origin(spec)
    spheres: list[list[float]] = []
    cylinders: list[list[float]] = []
    for k, o in enumerate(spec.obstacles.items):
        geo = o.center_latlon_alt if isinstance(o, SphereSpec) else o.center_latlon_deg
        if geo is not None and origin is None:
            fld = "center_latlon_alt" if isinstance(o, SphereSpec) else "center_latlon_deg"
            why = ("origin: home is the leader's home, known only in flight"
                   if spec.origin == "home" else "the mission has no origin")
            raise err(f"an obstacle in latitude / longitude needs the mission's origin on the Earth ({why}); "
                      "give origin: {lat_deg, lon_deg, alt_amsl_m}, or the obstacle in metres",
                      f"obstacles.items[{k}].{fld}", geo)
        if isinstance(o, SphereSpec):
            if o.center_latlon_alt is not None:
                assert origin is not None
                lat, lon, alt = o.center_latlon_alt
                spheres.append([float(x) for x in pymap3d.geodetic2ned(lat, lon, alt, *origin)])
            else:
                assert o.center_ned_m is not None
                spheres.append(list(o.center_ned_m))
        else:
            assert isinstance(o, CylinderSpec)
            if o.center_latlon_deg is not None:
                assert origin is not None
                lat, lon = o.center_latlon_deg
                n, e, _ = pymap3d.geodetic2ned(lat, lon, origin[2], *origin)
                cylinders.append([float(n), float(e)])
            else:
                assert o.center_ne_m is not None
                cylinders.append(list(o.center_ne_m))
    return (np.array(spheres, dtype=np.float64).reshape(-1, 3),
            np.array(cylinders, dtype=np.float64).reshape(-1, 2))


def _g(p: ArrayLike) -> list[float]:
    lat, lon, alt = (float(x) for x in np.asarray(p, dtype=np.float64))
    return [round(lat, 7), round(lon, 7), round(alt, 2)]


def global_report(mission: Any) -> dict[str, Any]:
    """The check report's global positions (WGS-84: lat [deg], lon [deg], alt [m AMSL]): the
    origin, the leader at every stage's deadline, every obstacle (a cylinder: its axis on the
    ground and its top); ``{"origin": "home"}`` or ``{"origin": None}`` when the file fixes none."""
    origin = fixed_origin(mission)
    if origin is None:
        return {"origin": mission.spec.origin}
    stages = []
    for st in mission.stages:
        lead, _, _, _ = mission.route.state(st.t_deadline_s)
        stages.append({"name": st.name, "t_deadline_s": round(st.t_deadline_s, 2),
                       "leader_lat_lon_alt": _g(ned_to_geodetic(lead, origin))})
    ob = mission.obstacles
    obstacles: list[dict[str, Any]] = []
    for c in ob.sphere_center_ned_m:
        obstacles.append({"type": "sphere", "center_lat_lon_alt": _g(ned_to_geodetic(c, origin))})
    for c, top in zip(ob.cylinder_center_ne_m, ob.cylinder_top_down_m, strict=True):
        g = _g(ned_to_geodetic([c[0], c[1], 0.0], origin))
        obstacles.append({"type": "cylinder", "axis_lat_lon": g[:2], "base_alt_amsl_m": g[2],
                          "top_alt_amsl_m": round(origin[2] - float(top), 2) if np.isfinite(top) else None})
    return {"origin": {"lat_deg": origin[0], "lon_deg": origin[1], "alt_amsl_m": origin[2]},
            "stages": stages, "obstacles": obstacles}


def format_global(glob: dict[str, Any]) -> list[str]:
    """The lines ``gcs-swarm check`` prints for :func:`global_report`."""
    o = glob.get("origin")
    if o is None:
        return []
    if o == "home":
        return ["  origin: the leader's home (HOME_POSITION, known in flight; no global positions before)"]
    lines = [f"  origin (the leader's start, WGS-84): lat {o['lat_deg']:.7f}, lon {o['lon_deg']:.7f}, "
             f"{o['alt_amsl_m']:.1f} m AMSL",
             f"  {'leader at deadline':<18} {'lat [deg]':>12} {'lon [deg]':>13} {'alt [m AMSL]':>12}"]
    for st in glob["stages"]:
        lat, lon, alt = st["leader_lat_lon_alt"]
        lines.append(f"  {st['name'][:18]:<18} {lat:>12.7f} {lon:>13.7f} {alt:>12.1f}")
    for k, ob in enumerate(glob["obstacles"]):
        if ob["type"] == "sphere":
            lat, lon, alt = ob["center_lat_lon_alt"]
            lines.append(f"  obstacle {k} (sphere): centre lat {lat:.7f}, lon {lon:.7f}, {alt:.1f} m AMSL")
        else:
            lat, lon = ob["axis_lat_lon"]
            top = "unbounded" if ob["top_alt_amsl_m"] is None else f"{ob['top_alt_amsl_m']:.1f} m AMSL"
            lines.append(f"  obstacle {k} (cylinder): axis lat {lat:.7f}, lon {lon:.7f}, from "
                         f"{ob['base_alt_amsl_m']:.1f} m AMSL to {top}")
    return lines
