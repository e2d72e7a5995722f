"""Track geometry for path missions: `Line` and `Arc` segments chained into a `Track`
parametrized by arc length, with exact closest-point queries (thesis 4.6.2)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, Union

import numpy as np

_CONTINUITY_TOL = 1e-3  # [m] gap allowed between consecutive segments
# [m] longest track: far beyond a Heron mission (~10 h at its 2.7 m/s top speed); keeps the
# drawing and bounding-box polylines (a point every 0.05-0.5 m) finite in memory and time.
MAX_TRACK_LENGTH = 1e5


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
