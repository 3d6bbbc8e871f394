"""Reading a mission: the YAML file, its schema, its geometry and its feasibility check.

:func:`load_mission` (a file) and :func:`build_mission` (parsed data) validate against the
schema (:func:`validate_spec`: every bad field listed at once, with "did you mean"), resolve the
geometry (:func:`gcs_swarm.mission.mission.resolve_mission`) and run the loader's feasibility
check (:func:`gcs_swarm.mission.feasibility.check_feasibility`: stage clocks, detours, the
linear prediction judged), returning a checked, frozen :class:`~.mission.Mission`.
"""

from __future__ import annotations

import difflib
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from ..errors import MissionError
from .feasibility import check_feasibility
from .geofence_schema import FenceCircleSpec, FencePolygonSpec, GeofenceSpec
from .mission import Mission, resolve_mission
from .schema import CylinderSpec, MissionSpec, ObstaclesSpec, OriginSpec, SphereSpec
from .yamlload import MAX_FILE_BYTES, read_mission_yaml, short_repr

__all__ = ["build_mission", "load_mission", "validate_spec"]


_ZONES: dict[str, type[BaseModel]] = {"polygon": FencePolygonSpec, "circle": FenceCircleSpec}


def _field(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, str) and part in _ZONES:
            continue  # a fence zone's tag (the union's discriminator), not a field
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The schema model that holds the field at ``loc`` (for "did you mean")."""
    model: type[BaseModel] = MissionSpec
    for part in loc:
        if isinstance(part, int):
            continue
        if part == "fixed" and model is MissionSpec:
            model = OriginSpec
            continue
        if part in ("sphere", "cylinder") and model is ObstaclesSpec:
            model = SphereSpec if part == "sphere" else CylinderSpec
            continue
        if part in _ZONES and model in (GeofenceSpec, *_ZONES.values()):
            model = _ZONES[part]
            continue
        info = model.model_fields.get(str(part))
        if info is None:
            return model
        found = [t for t in _types_in(info.annotation) if isinstance(t, type) and issubclass(t, BaseModel)]
        if not found:
            return model
        model = found[0]
    return model


def _types_in(annotation: Any) -> list[Any]:
    args = typing.get_args(annotation)
    if not args:
        return [annotation]
    return [t for a in args for t in _types_in(a)]


def _describe(err: Any) -> tuple[str, str, Any]:
    """(field path, message, value) of one pydantic error, the message with "did you mean"."""
    loc = tuple(err["loc"])
    shown = tuple(p for p in loc if not (isinstance(p, str) and p in ("sphere", "cylinder"))
                  and not (len(loc) > 1 and loc[0] == "origin" and p in ("fixed", "home")))
    fld = _field(shown)
    value = err.get("input") if err["type"] != "missing" else None
    if err["type"] == "extra_forbidden":
        model = _model_at(loc[:-1])
        known = sorted(model.model_fields) if model is not None else []
        close = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.6)
        hint = f"; did you mean `{close[0]}`?" if close else (f"; known fields: {', '.join(known)}" if known else "")
        return fld, f"unknown field{hint} (got {short_repr(value)})", value
    if err["type"] == "missing":
        return fld, "required field missing", None
    if isinstance(value, dict) and err["type"] == "value_error":  # a check across a section's fields
        return fld, str(err["msg"]).removeprefix("Value error, "), value
    hint = ""
    if err["type"] in ("float_type", "int_type") and isinstance(value, str):
        if value.lower() in _YAML11_BOOLS:
            hint = " (a YAML 1.1 boolean word is a string here, not a number)"
        elif ":" in value:
            hint = " (sexagesimal numbers like 1:30 are strings here)"
        else:
            hint = " (quoted: a string, not a number)"
    return fld, f"{str(err['msg']).removeprefix('Value error, ')}; got {short_repr(value)}{hint}", value


_YAML11_BOOLS = {"y", "n", "yes", "no", "on", "off", "true", "false"}


def load_mission(path: str | Path, *, check: bool = True) -> Mission:
    """Read, validate and feasibility-check a mission YAML file.

    The YAML is read by :func:`gcs_swarm.mission.yamlload.read_mission_yaml` (core-schema
    scalars, unique keys, bounded size, depth and alias expansion).

    ``check=False``: see :func:`build_mission`.

    Raises
    ------
    MissionError
        The file is missing, not YAML, or a field is bad (the error names file, field, value;
        every bad field is listed).
    InfeasibleStageError
        A stage cannot reach its formation by its deadline within the vehicle limits.
    """
    p = str(path)
    try:
        size = Path(p).stat().st_size
        if size > MAX_FILE_BYTES:
            raise MissionError(f"the mission file is {size:,} bytes, more than the {MAX_FILE_BYTES:,} a "
                               "mission may have", path=p)
        text = Path(p).read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionError(f"cannot read the mission file ({exc.strerror or exc})", path=p) from exc
    except UnicodeDecodeError as exc:
        raise MissionError(f"the mission file is not UTF-8 text (byte {exc.start})", path=p) from exc
    except ValueError as exc:  # a path Python cannot even open (an embedded NUL byte)
        if isinstance(exc, MissionError):
            raise
        raise MissionError(f"not a usable file path ({exc})", path=repr(p)) from exc
    data = read_mission_yaml(text, path=p)
    return build_mission(data, path=p, check=check)


def validate_spec(data: Any, *, path: str = "<memory>") -> MissionSpec:
    """Validate plain data against the schema, listing *every* bad field in one error.

    The error's ``field`` and ``value`` are the first problem's (unknown fields first: a typo
    usually also makes a required field "missing"); ``errors`` holds all of them as
    ``(field, message, value)``.
    """
    if not isinstance(data, dict):
        raise MissionError(f"the mission must be a mapping of fields, got {type(data).__name__}", path=path,
                           value=data)
    try:
        return MissionSpec.model_validate(data)
    except ValidationError as exc:
        errs = [_describe(e) for e in exc.errors()]
        errs.sort(key=lambda e: not e[1].startswith("unknown field"))
        fld, msg, value = errs[0]
        if len(errs) > 1:
            msg += f"\n  ({len(errs)} problems; all of them:)\n" + "\n".join(f"  - {f}: {m}" for f, m, _ in errs)
        error = MissionError(msg, path=path, field=fld, value=value)
        error.errors = errs
        raise error from None


def build_mission(data: Any, *, path: str = "<memory>", start_ned_m: Any = None,
                  check: bool = True) -> Mission:
    """Validate a mission given as plain data (the parsed YAML) and check its feasibility.

    ``start_ned_m`` (N, 3) [m; NED]: where the fleet starts, if not on the planned launch grid
    (see :func:`gcs_swarm.mission.feasibility.check_feasibility`). ``check=False`` stops after
    the geometry (``gcs-swarm check`` then runs
    :func:`~gcs_swarm.mission.feasibility.predict_feasibility` itself to show a refused
    mission's figures); such a mission has no stage clocks and must not be flown.
    """
    spec = validate_spec(data, path=path)
    mission = resolve_mission(spec, path)
    if not check:
        return mission
    return mission.checked(check_feasibility(mission, start_ned_m=start_ned_m))


