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
     "weights": {"Q": [7 values], "R": [2 values], "Qf": [7 values], "units": "si"}}
    {"type": "path", "name": "mine", "u_ref": 2.5, "lookahead": 1.0,
     "segments": [{"type": "line", "from": [x, y], "to": [x, y]},
                  {"type": "arc", "center": [x, y], "radius": 4, "start_deg": -90, "sweep_deg": 180}],
     or "polyline": [[x, y], ...] instead of "segments"}

Every field but the geometry has a default; a wrong field raises a ValueError naming the file
and the field. Weights given in a file are SI (flown as they are) unless "units" is "heron": then, like
the thesis's weights a mission gets without any, they are relative to the Heron's ranges and fly in
the boat's units (control/weights.py).

Where things live: `tracks.py` the geometry, `mission_types.py` the missions and their trackers,
`mission_json.py` the JSON reader and writer; this module the thesis maps and `get_mission`, and
it re-exports the mission API so `from usv_nmpc.control.missions import ...` finds it.
"""
from __future__ import annotations

import math

from .mission_json import load_mission, mission_from_dict, save_mission
from .mission_types import (S_Q, S_R, STAR_Q, STAR_R, Limits, Mission, PathMission, PathTracker, WaypointMission,
                            WaypointTracker)
from .tracks import Arc, Line, Segment, Track

__all__ = ["Limits", "Mission", "WaypointMission", "PathMission", "WaypointTracker", "PathTracker",
           "STAR_Q", "STAR_R", "S_Q", "S_R", "mission_from_dict", "load_mission", "save_mission",
           "star_mission", "s_track", "s_mission", "get_mission"]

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


def get_mission(spec: str) -> Mission:
    """'star', 's' or a JSON file path."""
    if spec == "star":
        return star_mission()
    if spec in ("s", "S"):
        return s_mission()
    return load_mission(spec)
