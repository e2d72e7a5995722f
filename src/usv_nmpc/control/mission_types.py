"""The mission types (waypoints, path), their stop limits and the run-time trackers that turn a
pose into the horizon's output references; see `missions.py` for the overview."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from ..utils.angles import wrap_angle
from .tracks import Track
from .weights import check_weights

# Weights of thesis 4.6.1 (star) and 4.6.2 (S): Q on (x, y, cos psi, sin psi, u, v, r), R on (F1, F2).
STAR_Q = (100.0, 100.0, 1600.0, 1600.0, 5000.0, 0.1, 0.1)
STAR_R = (0.5, 0.5)
S_Q = (400.0, 400.0, 250.0, 250.0, 400.0, 0.1, 0.1)
S_R = (0.2, 0.2)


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
    # True: Q, R, Qf are the thesis's kind, relative to the Heron's ranges, flown in the boat's units
    # (control/weights.py, identical on the Heron); False: SI weights, flown as they are
    thesis_weights: bool = True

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
    thesis_weights: bool = True  # as WaypointMission.thesis_weights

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
            "weights": {"Q": list(m.Q), "R": list(m.R), "Qf": None if m.Qf is None else list(m.Qf),
                        "units": "heron" if m.thesis_weights else "si"},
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
