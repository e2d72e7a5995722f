"""Position-control missions as data: waypoint lists and continuous tracks (thesis 4.6).

A mission is a frozen description (geometry, speed reference, weights, limits); a *tracker*
made from it by `mission.tracker(ts, horizon)` holds the run-time progress (active waypoint,
arc length reached) and turns the current pose into the output references of eq. (3.21),
y_x^ref[k .. k+H] = (x, y, cos psi, sin psi, u, v, r), one row per horizon node.

- `WaypointMission` (star map, 4.6.1): the active waypoint is held over the horizon with the
  line-of-sight yaw reference atan2(y_wp - y, x_wp - x); the target switches when the vessel is
  inside the acceptance radius.
- `PathMission` (S map, 4.6.2): closest point on the track, a look-ahead along it, then H + 1
  points spaced u_ref Ts with the track tangent as yaw reference. The run is complete when the
  closest point is the end of the track.

A track is a chain of `Line` and `Arc` segments; distances to it are exact (closest point on the
continuous curve). Missions load from JSON with `load_mission(path)`; the two thesis maps are
`star_mission()` and `s_mission()`. JSON format (angles in degrees):

    {"type": "waypoints", "name": "mine", "waypoints": [[x, y], ...], "acceptance_radius": 4.0,
     "u_ref": 1.5, "start": {"x": 0, "y": 0, "psi_deg": 90}, "time_limit_s": 150,
     "weights": {"Q": [7 values], "R": [2 values], "Qf": [7 values]}}
    {"type": "path", "name": "mine", "u_ref": 2.5, "lookahead": 1.0,
     "segments": [{"type": "line", "from": [x, y], "to": [x, y]},
                  {"type": "arc", "center": [x, y], "radius": 4, "start_deg": -90, "sweep_deg": 180}],
     or "polyline": [[x, y], ...] instead of "segments"}

Every field but the geometry has a default; a wrong field raises a ValueError naming the file
and the field.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence, Union

import numpy as np

from ..utils.angles import wrap_angle
from ..utils.io import read_json
from .weights import check_weights

# Weights of thesis 4.6.1 (star) and 4.6.2 (S): Q on (x, y, cos psi, sin psi, u, v, r), R on (F1, F2).
STAR_Q = (100.0, 100.0, 1600.0, 1600.0, 5000.0, 0.1, 0.1)
STAR_R = (0.5, 0.5)
S_Q = (400.0, 400.0, 250.0, 250.0, 400.0, 0.1, 0.1)
S_R = (0.2, 0.2)

_CONTINUITY_TOL = 1e-3  # [m] gap allowed between consecutive segments
# [m] longest track: far beyond a Heron mission (~10 h at its 2.7 m/s top speed); keeps the
# drawing and bounding-box polylines (a point every 0.05-0.5 m) finite in memory and time.
MAX_TRACK_LENGTH = 1e5


# ------------------------------------------------------------------------------- track geometry

@dataclass(frozen=True)
class Line:
    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def length(self) -> float:
        return float(math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1]))

    def point(self, s: float) -> np.ndarray:
        a, b = np.asarray(self.start), np.asarray(self.end)
        return a + (b - a) * (s / self.length)

    def heading(self, s: float) -> float:
        return math.atan2(self.end[1] - self.start[1], self.end[0] - self.start[0])

    def project(self, p: np.ndarray) -> float:
        """Arc length of the closest point of the infinite line, clipped to the segment."""
        a, b = np.asarray(self.start), np.asarray(self.end)
        d = b - a
        return float(np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0) * self.length)


@dataclass(frozen=True)
class Arc:
    """Circle arc: point(theta) = center + radius (cos theta, sin theta), theta from start_angle
    over sweep [rad] (> 0 counter-clockwise, < 0 clockwise)."""

    center: tuple[float, float]
    radius: float
    start_angle: float
    sweep: float

    @property
    def length(self) -> float:
        return float(abs(self.sweep) * self.radius)

    def _theta(self, s: float) -> float:
        return self.start_angle + math.copysign(s / self.radius, self.sweep)

    def point(self, s: float) -> np.ndarray:
        th = self._theta(s)
        return np.array([self.center[0] + self.radius * math.cos(th), self.center[1] + self.radius * math.sin(th)])

    def heading(self, s: float) -> float:
        return self._theta(s) + math.copysign(math.pi / 2, self.sweep)

    def project(self, p: np.ndarray) -> float | None:
        """Arc length of the radial projection if it falls on the arc, else None (an end is closer)."""
        dx, dy = p[0] - self.center[0], p[1] - self.center[1]
        if dx == 0.0 and dy == 0.0:
            return 0.0  # every point is equally close
        phi = math.atan2(dy, dx)
        delta = math.copysign(1.0, self.sweep) * (phi - self.start_angle)
        delta = delta % (2.0 * math.pi)
        return delta * self.radius if delta <= abs(self.sweep) else None


Segment = Union[Line, Arc]


class Track:
    """A continuous chain of segments, parametrized by arc length s in [0, length]."""

    def __init__(self, segments: Sequence[Segment], where: str = "track"):
        if not segments:
            raise ValueError(f"{where}: a track needs at least one segment")
        for i, seg in enumerate(segments):
            if not (seg.length > 0 and math.isfinite(seg.length)):
                raise ValueError(f"{where}: segment {i} has zero or non-finite length")
        for i in range(1, len(segments)):
            gap = float(np.linalg.norm(segments[i - 1].point(segments[i - 1].length) - segments[i].point(0.0)))
            if gap > _CONTINUITY_TOL:
                raise ValueError(f"{where}: segment {i} starts {gap:.3g} m away from the end of segment {i - 1}; "
                                 "segments must join")
        self.segments = list(segments)
        self._s0 = np.concatenate([[0.0], np.cumsum([s.length for s in segments])])
        self.length = float(self._s0[-1])
        if not self.length <= MAX_TRACK_LENGTH:
            raise ValueError(f"{where}: the track is {self.length:.3g} m long; at most {MAX_TRACK_LENGTH:g} m")

    def _locate(self, s: float) -> tuple[int, float]:
        s = min(max(float(s), 0.0), self.length)
        i = int(np.searchsorted(self._s0, s, side="right") - 1)
        i = min(max(i, 0), len(self.segments) - 1)
        return i, s - self._s0[i]

    def point(self, s: float) -> np.ndarray:
        i, ls = self._locate(s)
        return self.segments[i].point(ls)

    def heading(self, s: float) -> float:
        i, ls = self._locate(s)
        return self.segments[i].heading(ls)

    def closest(self, p, s_lo: float = 0.0, s_hi: float | None = None) -> tuple[float, float]:
        """(s, distance) of the closest track point to p among s in [s_lo, s_hi]; exact.

        Per segment the squared distance is unimodal along the segment (line: convex; arc: it
        grows with the angle from the radial projection), so the closest point of a window is the
        projection if it lies in the window, else one of the window's ends.
        """
        p = np.asarray(p, dtype=float)[:2]
        s_hi = self.length if s_hi is None else min(s_hi, self.length)
        s_lo = max(0.0, min(s_lo, s_hi))
        best_s, best_d = s_lo, float(np.linalg.norm(self.point(s_lo) - p))
        for i, seg in enumerate(self.segments):
            a, b = self._s0[i], self._s0[i + 1]
            lo, hi = max(a, s_lo), min(b, s_hi)
            if lo > hi:
                continue
            cands = [lo, hi]
            proj = seg.project(p)
            if proj is not None and lo <= a + proj <= hi:
                cands.append(a + proj)
            for s in cands:
                d = float(np.linalg.norm(seg.point(s - a) - p))
                if d < best_d:
                    best_s, best_d = s, d
        return best_s, best_d

    def distances(self, points) -> np.ndarray:
        """Exact distance from each (x, y) row to the whole track."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.array([self.closest(p)[1] for p in pts])

    def closest_points(self, points) -> np.ndarray:
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.array([self.point(self.closest(p)[0]) for p in pts])

    def polyline(self, step: float = 0.05) -> np.ndarray:
        """Points every `step` m (and at every segment end) for drawing."""
        s = np.unique(np.concatenate([np.arange(0.0, self.length, step), self._s0]))
        return np.array([self.point(x) for x in s])

    def to_json(self) -> list[dict]:
        out = []
        for seg in self.segments:
            if isinstance(seg, Line):
                out.append({"type": "line", "from": list(seg.start), "to": list(seg.end)})
            else:
                out.append({"type": "arc", "center": list(seg.center), "radius": seg.radius,
                            "start_deg": math.degrees(seg.start_angle), "sweep_deg": math.degrees(seg.sweep)})
        return out


def polyline_track(points, where: str = "polyline") -> Track:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise ValueError(f"{where}: expected a list of at least two [x, y] points, got shape {pts.shape}")
    segs = [Line(tuple(pts[i]), tuple(pts[i + 1])) for i in range(len(pts) - 1)
            if np.linalg.norm(pts[i + 1] - pts[i]) > 0]
    return Track(segs, where)


# ------------------------------------------------------------------------------- missions

@dataclass(frozen=True)
class Limits:
    """When a run that cannot finish is stopped, and with which status."""

    time_limit_s: float = 150.0  # "timeout" after this many seconds (star: 57-64 s in Table 4.9)
    stuck_time_s: float = 15.0  # "stuck" when the progress measure improved < stuck_progress_m in this time
    stuck_progress_m: float = 0.25
    diverge_margin_m: float = 50.0  # "diverged" when farther than this from the map's bounding box


@dataclass(frozen=True)
class WaypointMission:
    """Waypoints tracked in order (thesis 4.6.1)."""

    waypoints: tuple[tuple[float, float], ...]
    acceptance_radius: float = 4.0  # [m] 4.6.1: target switches inside 4 m
    u_ref: float = 1.5  # [m/s] 4.6.1 surge reference (v_ref = r_ref = 0)
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # initial (x, y, psi [rad])
    Q: tuple[float, ...] = STAR_Q  # 4.6.1
    R: tuple[float, ...] = STAR_R  # 4.6.1
    Qf: tuple[float, ...] | None = None  # None -> Q
    limits: Limits = field(default_factory=Limits)
    name: str = "waypoints"

    def __post_init__(self):
        wp = np.asarray(self.waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 1 or not np.all(np.isfinite(wp)):
            raise ValueError(f"{self.name}: waypoints must be a non-empty list of finite [x, y], got {self.waypoints!r}")
        object.__setattr__(self, "waypoints", tuple(tuple(map(float, w)) for w in wp))
        _check_common(self)
        if not self.acceptance_radius > 0:
            raise ValueError(f"{self.name}: acceptance_radius must be > 0 m, got {self.acceptance_radius}")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.vstack([np.asarray(self.waypoints), np.asarray(self.start[:2])[None]])
        return pts.min(axis=0), pts.max(axis=0)

    def tracker(self, ts: float, horizon: int) -> "WaypointTracker":
        return WaypointTracker(self, ts, horizon)

    def to_json(self) -> dict:
        return {"type": "waypoints", "name": self.name, "waypoints": [list(w) for w in self.waypoints],
                "acceptance_radius": self.acceptance_radius, "u_ref": self.u_ref, **_common_json(self)}


@dataclass(frozen=True)
class PathMission:
    """A continuous track followed at u_ref (thesis 4.6.2)."""

    track: Track
    u_ref: float = 2.5  # [m/s] 4.6.2
    lookahead: float = 1.0  # [m] 4.6.2: first reference point 1 m ahead of the closest point
    start: tuple[float, float, float] | None = None  # None -> start of the track, heading along it
    Q: tuple[float, ...] = S_Q  # 4.6.2
    R: tuple[float, ...] = S_R  # 4.6.2
    Qf: tuple[float, ...] | None = None
    limits: Limits = field(default_factory=lambda: Limits(time_limit_s=60.0))
    end_tolerance: float = 1e-3  # [m] closest point within this of the end -> completed
    name: str = "path"

    def __post_init__(self):
        if self.start is None:
            p = self.track.point(0.0)
            object.__setattr__(self, "start", (float(p[0]), float(p[1]), float(self.track.heading(0.0))))
        _check_common(self)
        if not self.lookahead >= 0:
            raise ValueError(f"{self.name}: lookahead must be >= 0 m, got {self.lookahead}")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = self.track.polyline(0.5)
        return pts.min(axis=0), pts.max(axis=0)

    def tracker(self, ts: float, horizon: int) -> "PathTracker":
        return PathTracker(self, ts, horizon)

    def to_json(self) -> dict:
        return {"type": "path", "name": self.name, "segments": self.track.to_json(), "u_ref": self.u_ref,
                "lookahead": self.lookahead, **_common_json(self)}


Mission = Union[WaypointMission, PathMission]


def _check_common(m) -> None:
    if not (math.isfinite(m.u_ref) and m.u_ref > 0):
        raise ValueError(f"{m.name}: u_ref must be a positive speed in m/s, got {m.u_ref}")
    st = np.asarray(m.start, dtype=float)
    if st.shape != (3,) or not np.all(np.isfinite(st)):
        raise ValueError(f"{m.name}: start must be (x, y, psi), got {m.start!r}")
    object.__setattr__(m, "start", tuple(map(float, st)))
    for name, n in (("Q", 7), ("R", 2), ("Qf", 7)):
        if getattr(m, name) is not None:
            object.__setattr__(m, name, check_weights(getattr(m, name), n, f"{m.name}: {name}"))


def _common_json(m) -> dict:
    return {"start": {"x": m.start[0], "y": m.start[1], "psi_deg": math.degrees(m.start[2])},
            "weights": {"Q": list(m.Q), "R": list(m.R), "Qf": None if m.Qf is None else list(m.Qf)},
            "time_limit_s": m.limits.time_limit_s, "stuck_time_s": m.limits.stuck_time_s}


# ------------------------------------------------------------------------------- trackers

class WaypointTracker:
    """Run-time state of a waypoint mission: the active waypoint and the stuck watch."""

    def __init__(self, mission: WaypointMission, ts: float, horizon: int):
        self.mission, self.ts, self.horizon = mission, ts, horizon
        self.wp = np.asarray(mission.waypoints)
        self.active = 0
        self.done = False
        self.switch_times: list[float] = []

    def update(self, t: float, eta) -> None:
        """Advance the active waypoint while the vessel is inside its acceptance circle."""
        while not self.done and np.hypot(*(self.wp[self.active] - eta[:2])) < self.mission.acceptance_radius:
            self.switch_times.append(float(t))
            self.active += 1
            if self.active == len(self.wp):
                self.done = True
                self.active = len(self.wp) - 1

    def progress(self, eta) -> float:
        """Grows as the mission advances: waypoints passed (weighted by a big step) minus distance left."""
        return 1e3 * (len(self.switch_times)) - float(np.hypot(*(self.wp[self.active] - eta[:2])))

    def reference(self, eta) -> np.ndarray:
        """(H + 1, 7) output references: the active waypoint held, line-of-sight yaw."""
        wx, wy = self.wp[self.active]
        los = math.atan2(wy - eta[1], wx - eta[0])
        psi_ref = eta[2] + float(wrap_angle(los - eta[2]))  # unwrapped near the current heading
        row = np.array([wx, wy, math.cos(psi_ref), math.sin(psi_ref), self.mission.u_ref, 0.0, 0.0])
        return np.tile(row, (self.horizon + 1, 1))

    def targets(self) -> np.ndarray:
        return self.wp


class PathTracker:
    """Run-time state of a path mission: the arc length reached (searched forward from it)."""

    search_back = 1.0  # [m] the closest-point search window around the last arc length
    search_ahead = 6.0  # [m]

    def __init__(self, mission: PathMission, ts: float, horizon: int):
        self.mission, self.ts, self.horizon = mission, ts, horizon
        self.track = mission.track
        self.s = None  # arc length of the closest point
        self.done = False
        self.last_ref = None

    def update(self, t: float, eta) -> None:
        if self.s is None:
            self.s = self.track.closest(eta)[0]
        else:
            self.s = self.track.closest(eta, self.s - self.search_back, self.s + self.search_ahead)[0]
        if self.s >= self.track.length - self.mission.end_tolerance:
            self.done = True

    def progress(self, eta) -> float:
        return float(self.s or 0.0)

    def reference(self, eta) -> np.ndarray:
        """(H + 1, 7): look-ahead point, then points u_ref Ts apart, tangent yaw, clipped at the end."""
        m = self.mission
        s_ref = (self.s or 0.0) + m.lookahead + m.u_ref * self.ts * np.arange(self.horizon + 1)
        out = np.zeros((self.horizon + 1, 7))
        for i, s in enumerate(s_ref):
            p = self.track.point(s)
            h = self.track.heading(s)
            out[i] = (p[0], p[1], math.cos(h), math.sin(h), m.u_ref, 0.0, 0.0)
        self.last_ref = out
        return out


# ------------------------------------------------------------------------------- the thesis maps

STAR_OUTER_RADIUS = 15.0  # [m] our choice (the thesis gives no coordinates); see star_mission()
STAR_INNER_RATIO = 0.381966  # regular pentagram: inner / outer radius = sin(18 deg) / sin(54 deg)


def star_mission(outer_radius: float = STAR_OUTER_RADIUS, center=(0.0, 0.0), **overrides) -> WaypointMission:
    """The star map of 4.6.1: 10 waypoints alternating outer and inner points of a regular pentagram.

    The thesis gives no coordinates; we centre the star at `center` and start the vessel there,
    heading east, with the first (outer) waypoint straight north and the points counter-clockwise.
    Legs are 0.7265 R long (outer to inner); with R = 15 m the first 15 m and nine legs of
    10.90 m make 113 m of polygon, about 73 m to sail once each of the 10 targets is switched 4 m
    early; at 1.5 m/s that is 49 s plus the slow-downs in the sharp turns at the outer points, so
    the mission takes about a minute (Table 4.9: 57-64 s; ours 59-61 s).
    """
    ri = outer_radius * STAR_INNER_RATIO
    pts = []
    for k in range(10):
        ang = math.pi / 2 + k * math.pi / 5
        rad = outer_radius if k % 2 == 0 else ri
        pts.append((center[0] + rad * math.cos(ang), center[1] + rad * math.sin(ang)))
    kw = dict(waypoints=tuple(pts), start=(float(center[0]), float(center[1]), 0.0), name="star",
              limits=Limits(time_limit_s=150.0))
    kw.update(overrides)
    return WaypointMission(**kw)


S_RADIUS = 4.0  # [m] 4.6.2: two half circles of radius 4 m
S_STRAIGHT = 10.0  # [m] our choice: straight lead-in and lead-out (the thesis snapshots run to 20 s)


def s_track(radius: float = S_RADIUS, straight: float = S_STRAIGHT) -> Track:
    """Lead-in east along y = 0, a counter-clockwise half circle up to y = 2 radius, a clockwise
    half circle up to y = 4 radius (together the S), and a lead-out east. Starts at (0, 0)."""
    r = radius
    segs: list[Segment] = []
    x0 = 0.0
    if straight > 0:
        segs.append(Line((0.0, 0.0), (straight, 0.0)))
        x0 = straight
    segs.append(Arc((x0, r), r, -math.pi / 2, math.pi))  # (x0, 0) -> (x0, 2r), heading east -> west
    segs.append(Arc((x0, 3 * r), r, -math.pi / 2, -math.pi))  # (x0, 2r) -> (x0, 4r), heading west -> east
    if straight > 0:
        segs.append(Line((x0, 4 * r), (x0 + straight, 4 * r)))
    return Track(segs, "s_track")


def s_mission(radius: float = S_RADIUS, straight: float = S_STRAIGHT, **overrides) -> PathMission:
    """The S map of 4.6.2; the vessel starts at the start of the track, heading along it (east)."""
    kw = dict(track=s_track(radius, straight), name="s")
    kw.update(overrides)
    return PathMission(**kw)


# ------------------------------------------------------------------------------- JSON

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
    unknown = sorted(set(w) - {"Q", "R", "Qf"})
    if unknown:
        raise ValueError(f"{where}: unknown field(s) weights.{unknown}; expected Q, R, Qf")
    out = {}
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


def get_mission(spec: str) -> Mission:
    """'star', 's' or a JSON file path."""
    if spec == "star":
        return star_mission()
    if spec in ("s", "S"):
        return s_mission()
    return load_mission(spec)
