"""Missions the boat can fly: a map's tightest turn checked against the boat's measured capability
(data/capability.py), and a map scaled up for a boat that cannot turn as fast as the Heron.

A map's tightest turn is the smallest arc radius R of a path mission (the S map: 4 m) and, for a
waypoint mission, its acceptance radius (the star: 4 m): the boat starts turning that far from a
corner and has to come round within about that much. At the map's speed U the turn needs the yaw
rate U / R. The map is flyable when that is at most YAW_RATE_FRACTION of the boat's yaw rate at rest
(spinning on the spot, the slower direction). The thesis's maps ask the Heron for 0.625 rad/s (S map,
2.5 m/s) and 0.375 rad/s (star, 1.5 m/s) of its 1.234 rad/s: 51 % and 30 %; at 60 % they stay as they
are, with a margin. No boat holds such a turn at the map's full speed (the Heron turns at 0.15 rad/s
at 2.5 m/s, a 17 m radius; `TurnCheck` records it): it slows down in the turns, and the NMPC trades
that speed against the path; the fraction says how much of its turning the map may ask for.

`fit_mission` scales a map (waypoints, track, acceptance radius and time limit, about its start) by
the factor that brings its need down to that fraction, when it is above it; a map the boat can fly
is returned as it is (the same object), so nothing changes on the Heron.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .mission_types import Mission, PathMission, WaypointMission  # noqa: F401
from .tracks import Arc, Line, Track

# The largest share of its yaw rate at rest a map may ask of a boat (the Heron's maps ask 51 % and 30 %).
YAW_RATE_FRACTION = 0.6


def tightest_turn(mission: Mission) -> tuple[float, str] | None:
    """(radius [m], what it is) of the map's tightest turn; None for a track of straight lines only."""
    if isinstance(mission, WaypointMission):
        return float(mission.acceptance_radius), "acceptance radius"
    radii = [seg.radius for seg in mission.track.segments if isinstance(seg, Arc)]
    return (float(min(radii)), "arcs") if radii else None


@dataclass(frozen=True)
class TurnCheck:
    """A map's tightest turn at its speed against YAW_RATE_FRACTION of the boat's yaw rate at rest."""

    mission: str
    radius: float  # [m] the map's tightest turn
    what: str  # "arcs" or "acceptance radius"
    speed: float  # [m/s] the map's u_ref
    needed_yaw_rate: float  # [rad/s] speed / radius
    yaw_rate_at_rest: float  # [rad/s] the boat's, spinning on the spot
    yaw_rate_at_speed: float  # [rad/s] the boat's largest steady yaw rate at the map's speed (for the record)
    turning_radius_at_speed: float  # [m] its tightest steady turn there
    scale: float = 1.0  # the factor the map was scaled by to get here (fit_mission)

    @property
    def available_yaw_rate(self) -> float:
        """[rad/s] what the map may ask: YAW_RATE_FRACTION of the yaw rate at rest."""
        return YAW_RATE_FRACTION * self.yaw_rate_at_rest

    @property
    def ok(self) -> bool:
        return self.yaw_rate_at_rest > 0.0 and self.needed_yaw_rate <= self.available_yaw_rate * (1.0 + 1e-9)

    def message(self, boat: str = "the boat") -> str:
        """One line: the yaw rate the map needs against the yaw rate the boat has."""
        verb = "can fly" if self.ok else "cannot fly"
        return (f"{boat} {verb} map '{self.mission}': its {self.radius:.3g} m {self.what} at {self.speed:.2f} m/s need a "
                f"yaw rate of {self.needed_yaw_rate:.3f} rad/s, against {self.available_yaw_rate:.3f} rad/s available "
                f"({YAW_RATE_FRACTION:.0%} of the {self.yaw_rate_at_rest:.3f} rad/s it turns at rest; at "
                f"{self.speed:.2f} m/s it turns at {self.yaw_rate_at_speed:.3f} rad/s at most, radius "
                f"{self.turning_radius_at_speed:.3g} m"
                + (", so it slows down in the turns)" if self.yaw_rate_at_speed < self.needed_yaw_rate else ")"))

    def to_dict(self) -> dict:
        r = self.turning_radius_at_speed
        return {"mission": self.mission, "radius_m": self.radius, "turn": self.what, "u_ref": self.speed,
                "needed_yaw_rate": self.needed_yaw_rate, "available_yaw_rate": self.available_yaw_rate,
                "yaw_rate_at_rest": self.yaw_rate_at_rest, "yaw_rate_fraction": YAW_RATE_FRACTION,
                "yaw_rate_at_speed": self.yaw_rate_at_speed, "turning_radius_at_speed_m": None if math.isinf(r) else r,
                "scale": self.scale, "flyable": self.ok}


def check_mission(mission: Mission, capability, scale: float = 1.0) -> TurnCheck | None:
    """The map's tightest turn against `capability` (a data.capability.BoatCapability); None: no turn to check."""
    turn = tightest_turn(mission)
    if turn is None:
        return None
    radius, what = turn
    u = float(mission.u_ref)
    return TurnCheck(mission.name, radius, what, u, u / radius, capability.yaw_rate_at_rest, capability.yaw_rate_at(u),
                     capability.turning_radius_at(u), scale)


def scaled_mission(mission: Mission, g: float) -> Mission:
    """The map scaled by g about its start: waypoints or track, acceptance radius, time limit (same speed)."""
    if g == 1.0:
        return mission
    x0, y0 = mission.start[0], mission.start[1]

    def p(pt):
        return (x0 + g * (pt[0] - x0), y0 + g * (pt[1] - y0))

    limits = replace(mission.limits, time_limit_s=mission.limits.time_limit_s * g)
    if isinstance(mission, WaypointMission):
        return replace(mission, waypoints=tuple(p(w) for w in mission.waypoints),
                       acceptance_radius=mission.acceptance_radius * g, limits=limits)
    segs = [Line(p(s.start), p(s.end)) if isinstance(s, Line) else Arc(p(s.center), s.radius * g, s.start_angle, s.sweep)
            for s in mission.track.segments]
    return replace(mission, track=Track(segs, f"{mission.name} (scaled)"),
                   limits=limits)


def fit_mission(mission: Mission, capability) -> tuple[Mission, TurnCheck | None]:
    """The map scaled so its tightest turn asks at most YAW_RATE_FRACTION of the boat's yaw rate at rest
    (unchanged when it does already), and the check of the result. A boat that does not turn at rest
    keeps the map, and the check says it cannot fly it."""
    check = check_mission(mission, capability)
    if check is None or check.ok or check.available_yaw_rate <= 0.0:
        return mission, check
    g = check.needed_yaw_rate / check.available_yaw_rate
    fitted = scaled_mission(mission, g)
    return fitted, check_mission(fitted, capability, scale=g)


def filleted_mission(mission: WaypointMission, radius: float, step_deg: float) -> tuple[WaypointMission, float]:
    """(the waypoint map with each corner replaced by an arc of `radius` tangent to both legs, sampled
    every `step_deg` of heading, acceptance radius `radius`; the factor the map was scaled by about its
    start so that the arcs fit on the legs). The last waypoint stays a point to reach."""
    pts = [tuple(map(float, mission.start[:2])), *mission.waypoints]
    legs = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:])]
    corners = []  # (signed deflection, tangent length) of each corner: neither changes when the map is scaled
    for a, b, c in zip(pts, pts[1:], pts[2:]):
        d1, d2 = (b[0] - a[0], b[1] - a[1]), (c[0] - b[0], c[1] - b[1])
        turn = math.atan2(d1[0] * d2[1] - d1[1] * d2[0], d1[0] * d2[0] + d1[1] * d2[1])
        corners.append((turn, radius * math.tan(abs(turn) / 2.0)))
    # leg i carries the arc of the corner at its start (i > 0) and of the one at its end (i < corners)
    need = [(corners[i - 1][1] if i else 0.0) + (corners[i][1] if i < len(corners) else 0.0) for i in range(len(legs))]
    g = max([1.0] + [n / L for n, L in zip(need, legs) if L > 0])  # arcs of neighbouring corners meet at most
    scaled = scaled_mission(mission, g)
    pts = [tuple(map(float, scaled.start[:2])), *scaled.waypoints]
    out = []
    for (a, b, c), (turn, tl) in zip(zip(pts, pts[1:], pts[2:]), corners):
        n1 = math.hypot(b[0] - a[0], b[1] - a[1])
        d1 = ((b[0] - a[0]) / n1, (b[1] - a[1]) / n1)
        side = 1.0 if turn >= 0 else -1.0
        p_in = (b[0] - d1[0] * tl, b[1] - d1[1] * tl)
        centre = (p_in[0] - side * d1[1] * radius, p_in[1] + side * d1[0] * radius)
        a0 = math.atan2(p_in[1] - centre[1], p_in[0] - centre[0])
        k = max(1, math.ceil(math.degrees(abs(turn)) / step_deg - 1e-9))
        out += [(centre[0] + radius * math.cos(a0 + turn * j / k), centre[1] + radius * math.sin(a0 + turn * j / k))
                for j in range(k + 1)]
    out.append(pts[-1])
    return replace(scaled, waypoints=tuple(out), acceptance_radius=float(radius)), g


__all__ = ["YAW_RATE_FRACTION", "TurnCheck", "tightest_turn", "check_mission", "scaled_mission", "fit_mission",
           "filleted_mission"]
