"""Missions from and to JSON (format: the docstring of `missions.py`); every error names the file
and the field."""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from ..utils.io import read_json
from .mission_types import Limits, Mission, PathMission, WaypointMission
from .tracks import Arc, Line, Segment, Track, polyline_track

_WAYPOINT_KEYS = {"type", "name", "waypoints", "acceptance_radius", "u_ref", "start", "weights", "time_limit_s",
                  "stuck_time_s"}
_PATH_KEYS = {"type", "name", "segments", "polyline", "u_ref", "lookahead", "start", "weights", "time_limit_s",
              "stuck_time_s"}


def _is_finite(v) -> bool:
    """A JSON number finite as a float (a 400-digit integer is not: float() overflows)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _num(d: dict, key: str, where: str, default=None, positive: bool = False) -> float:
    if key not in d:
        if default is None:
            raise ValueError(f"{where}: missing field '{key}'")
        return default
    v = d[key]
    if not _is_finite(v):
        raise ValueError(f"{where}: field '{key}' must be a finite number, got {v!r}")
    if positive and not v > 0:
        raise ValueError(f"{where}: field '{key}' must be > 0, got {v!r}")
    return float(v)


def _point(v, where: str) -> tuple[float, float]:
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(_is_finite(c) for c in v)):
        raise ValueError(f"{where}: expected [x, y] (two finite numbers), got {v!r}")
    return float(v[0]), float(v[1])


def _segment(d, where: str) -> Segment:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object with 'type' 'line' or 'arc', got {d!r}")
    kind = d.get("type")
    if kind == "line":
        return Line(_point(d.get("from"), f"{where}.from"), _point(d.get("to"), f"{where}.to"))
    if kind == "arc":
        return Arc(_point(d.get("center"), f"{where}.center"), _num(d, "radius", where, positive=True),
                   math.radians(_num(d, "start_deg", where)), math.radians(_num(d, "sweep_deg", where)))
    raise ValueError(f"{where}: field 'type' must be 'line' or 'arc', got {kind!r}")


def _weights(d: dict, where: str) -> dict:
    w = d.get("weights", {})
    if not isinstance(w, dict):
        raise ValueError(f"{where}: field 'weights' must be an object with Q, R, Qf")
    unknown = sorted(set(w) - {"Q", "R", "Qf", "units"})
    if unknown:
        raise ValueError(f"{where}: unknown field(s) weights.{unknown}; expected Q, R, Qf, units")
    # Weights written in the file are SI unless it says they are relative to the Heron's ranges ("heron");
    # no weights: the thesis's, which are.
    units = w.get("units", "si" if any(w.get(k) is not None for k in ("Q", "R", "Qf")) else "heron")
    if units not in ("si", "heron"):
        raise ValueError(f"{where}: field 'weights.units' must be 'si' or 'heron', got {units!r}")
    out: dict = {"thesis_weights": units == "heron"}
    for name, n in (("Q", 7), ("R", 2), ("Qf", 7)):
        if name in w and w[name] is not None:
            v = w[name]
            if (not isinstance(v, list) or len(v) != n
                    or any(not _is_finite(x) or not x >= 0 for x in v)):
                raise ValueError(f"{where}: field 'weights.{name}' must be a list of {n} finite numbers >= 0, "
                                 f"got {v!r}")
            out[name] = tuple(float(x) for x in v)
    return out


def mission_from_dict(d: dict, where: str = "mission") -> Mission:
    """Build a mission from its JSON form (see the module docstring); errors name `where` and the field."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
    kind = d.get("type")
    if kind not in ("waypoints", "path"):
        raise ValueError(f"{where}: field 'type' must be 'waypoints' or 'path', got {kind!r}")
    unknown = sorted(set(d) - (_WAYPOINT_KEYS if kind == "waypoints" else _PATH_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown} for a '{kind}' mission")
    name = d.get("name", Path(where).stem if where != "mission" else kind)
    if not isinstance(name, str):
        raise ValueError(f"{where}: field 'name' must be a string, got {name!r}")
    limits = Limits()
    if kind == "path":
        limits = Limits(time_limit_s=60.0)
    limits = replace(limits, time_limit_s=_num(d, "time_limit_s", where, limits.time_limit_s, positive=True),
                     stuck_time_s=_num(d, "stuck_time_s", where, limits.stuck_time_s, positive=True))
    kw: dict = {"name": name, "limits": limits, **_weights(d, where)}
    if "start" in d:
        st = d["start"]
        if not isinstance(st, dict) or set(st) - {"x", "y", "psi_deg"}:
            raise ValueError(f"{where}: field 'start' must be an object {{\"x\", \"y\", \"psi_deg\"}}, got {st!r}")
        kw["start"] = (_num(st, "x", f"{where}: start", 0.0), _num(st, "y", f"{where}: start", 0.0),
                       math.radians(_num(st, "psi_deg", f"{where}: start", 0.0)))
    if kind == "waypoints":
        wps = d.get("waypoints")
        if not isinstance(wps, list) or not wps:
            raise ValueError(f"{where}: field 'waypoints' must be a non-empty list of [x, y], got {wps!r}")
        kw["waypoints"] = tuple(_point(p, f"{where}: waypoints[{i}]") for i, p in enumerate(wps))
        kw["acceptance_radius"] = _num(d, "acceptance_radius", where, 4.0, positive=True)
        kw["u_ref"] = _num(d, "u_ref", where, 1.5, positive=True)
        return WaypointMission(**kw)
    if ("segments" in d) == ("polyline" in d):
        raise ValueError(f"{where}: a 'path' mission needs exactly one of the fields 'segments' or 'polyline'")
    if "polyline" in d:
        pl = d["polyline"]
        if not isinstance(pl, list):
            raise ValueError(f"{where}: field 'polyline' must be a list of [x, y]")
        track = polyline_track([_point(p, f"{where}: polyline[{i}]") for i, p in enumerate(pl)], f"{where}: polyline")
    else:
        segs = d["segments"]
        if not isinstance(segs, list) or not segs:
            raise ValueError(f"{where}: field 'segments' must be a non-empty list")
        track = Track([_segment(s, f"{where}: segments[{i}]") for i, s in enumerate(segs)], f"{where}: segments")
    kw["track"] = track
    kw["u_ref"] = _num(d, "u_ref", where, 2.5, positive=True)
    kw["lookahead"] = _num(d, "lookahead", where, 1.0)
    if kw["lookahead"] < 0:
        raise ValueError(f"{where}: field 'lookahead' must be >= 0 m, got {kw['lookahead']}")
    return PathMission(**kw)


def load_mission(path: str | Path) -> Mission:
    """Read a mission JSON file; every error names the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mission file not found")
    return mission_from_dict(read_json(path, "a mission"), str(path))


def save_mission(mission: Mission, path: str | Path) -> Path:
    from ..utils.io import atomic_write_json

    return atomic_write_json(Path(path), mission.to_json())
