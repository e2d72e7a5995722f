"""Feasible variants of the thesis's velocity tasks and maps: the same shape, scaled to what the boat
was measured to do (data/capability.py), so that a closed-loop table compares predictors and not thrusters.

The rule, the same for every task and boat (nothing is tuned per task):

- Each commanded axis is read as a first-order lag with the boat's measured time constant
  T = (steady rate) / (largest initial acceleration): surge T = top speed ahead / surge acceleration
  from rest (the slower of ahead and astern), yaw T = yaw rate at rest / yaw acceleration from rest.
- Frequency: omega T <= CORNER (the reference no faster than the boat's corner frequency). A faster
  sinusoid is slowed to omega = CORNER / T; a slower one is kept.
- Amplitude: to follow bias + A sin(omega t) the lag needs the command bias + A sqrt(1 + (omega T)^2)
  sin(...). Bias and amplitude (every piece of the task by one factor, so the halves keep their ratio)
  are scaled down until that command stays within RANGE_FRACTION of the boat's range on each side
  (top speed ahead / astern, yaw rate at rest); a task already within it is kept.
- Maps: the speed u_ref is scaled down to MAP_SPEED_FRACTION of the top speed when above it, and the
  geometry (about the start) is scaled up until its tightest turn asks at most RANGE_FRACTION of the
  yaw rate the boat holds at that speed (capability.yaw_rate_at; control/mission_fit.py). The
  position NMPC does not hold u_ref: on the S map it runs up to 1.5-1.7 x u_ref (measured on the
  Heron), so u_ref at a quarter of the top speed keeps the boat near RANGE_FRACTION of it.
- A waypoint map's corners: the star turns 144 degrees at each waypoint, and the NMPC, aiming at the
  next waypoint the moment it switches, turns there at full differential thrust whatever the speed
  (22 % of the truth NMPC's updates saturated at a quarter of the top speed). So each corner becomes
  an arc of the radius R = u_ref / (RANGE_FRACTION x yaw rate at u_ref) tangent to both legs (the
  map scaled up about its start where two arcs would overlap on a leg), sampled every CORNER_STEP_DEG
  of heading, with R as the acceptance radius: the next point is always within about R, a turn the
  boat makes at half its yaw rate. The same shape with rounded corners (docs/ceilings.md).

On the built-in Heron, T is 1.28 s in surge and 0.93 s in yaw; docs/ceilings.md has the variants
this gives and the saturation shares they were measured at.

`radps_reading`: the thesis's noisy tasks with "0.2 Hz" read as 0.2 rad/s (amplitudes as written),
one named variant beside the thesis's numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .references import Reference, Sinusoid

RANGE_FRACTION = 0.5  # the largest share of the boat's range (each side) a feasible reference may ask for
MAP_SPEED_FRACTION = 0.25  # a map's u_ref at most this share of the top speed (module docstring)
CORNER = 1.0  # omega T at most 1: no faster than the boat's corner frequency
CORNER_STEP_DEG = 30.0  # a waypoint map's rounded corners: a waypoint every 30 degrees of heading
FEASIBLE = "feasible"  # the variant's name: "<task>-feasible", "<map>-feasible"
RADPS = "0.2rad"  # the 0.2 rad/s reading of the noisy tasks: "<task>-0.2rad"
RADPS_FREQUENCY = 0.2 / (2.0 * math.pi)  # [Hz] 0.2 rad/s
RULE = (f"first-order lag per axis with the measured time constant T; omega T <= {CORNER:g}; "
        f"bias + amplitude sqrt(1 + (omega T)^2) within {RANGE_FRACTION:.0%} of the boat's range each side; "
        f"map speed at most {MAP_SPEED_FRACTION:.0%} of the top speed, its turns within {RANGE_FRACTION:.0%} of the "
        f"yaw rate at that speed (a waypoint map's corners rounded to that turn, a waypoint every "
        f"{CORNER_STEP_DEG:g} degrees, acceptance radius the turn's)")


def variant_name(name: str, variant: str = FEASIBLE) -> str:
    return f"{name}-{variant}"


def base_name(name: str) -> str:
    """The thesis task or map a variant comes from ("noisy-yaw-feasible" -> "noisy-yaw")."""
    for v in (FEASIBLE, RADPS):
        if name.endswith("-" + v):
            return name[: -len(v) - 1]
    return name


def is_variant(name: str, variant: str = FEASIBLE) -> bool:
    return name.endswith("-" + variant)


@dataclass(frozen=True)
class AxisCapability:
    """One axis of the boat, as the rule reads it."""

    axis: str  # "u" or "r"
    ahead: float  # largest steady value on the positive side (m/s, rad/s)
    astern: float  # magnitude on the negative side
    time_constant: float  # [s]
    note: str = ""


def axis_capability(capability, axis: str) -> AxisCapability:
    """Surge or yaw of a data.capability.BoatCapability (module docstring)."""
    c = capability
    if axis == "u":
        ts = [v / a for v, a in ((c.top_speed_ahead, c.max_acceleration), (c.top_speed_astern, c.max_deceleration))
              if a > 0]
        if not ts or c.top_speed_ahead <= 0:
            raise ValueError("capability: no surge acceleration or top speed measured; no feasible surge task")
        return AxisCapability("u", c.top_speed_ahead, c.top_speed_astern, max(ts))
    if axis == "r":
        if c.yaw_rate_at_rest <= 0:
            raise ValueError("capability: the boat does not turn at rest (yaw rate 0); no feasible yaw task")
        if c.max_yaw_acceleration:
            return AxisCapability("r", c.yaw_rate_at_rest, c.yaw_rate_at_rest,
                                  c.yaw_rate_at_rest / c.max_yaw_acceleration)
        surge = axis_capability(c, "u")  # a record from before the yaw acceleration was measured
        return AxisCapability("r", c.yaw_rate_at_rest, c.yaw_rate_at_rest, surge.time_constant,
                              "yaw acceleration not measured: the surge time constant stands in for yaw's")
    raise ValueError(f"feasible variants scale surge ('u') or yaw rate ('r'), got axis {axis!r}")


def feasible_reference(ref: Reference, capability, name: str | None = None) -> tuple[Reference, dict]:
    """(the variant, its record) of a thesis reference under the rule of the module docstring."""
    axes = {p.axis for p in ref.pieces if p.amplitude or p.bias}
    if len(axes) != 1:
        raise ValueError(f"reference {ref.name!r}: a feasible variant needs one commanded axis, got {sorted(axes)}")
    ax = axis_capability(capability, axes.pop())
    T = ax.time_constant
    slow = min([1.0] + [CORNER / (2 * math.pi * p.frequency * T) for p in ref.pieces if p.frequency > 0])
    k = 1.0
    for p in ref.pieces:
        g = math.hypot(1.0, 2 * math.pi * p.frequency * slow * T)
        hi, lo = p.bias + abs(p.amplitude) * g, p.bias - abs(p.amplitude) * g
        if hi > 0:
            k = min(k, RANGE_FRACTION * ax.ahead / hi)
        if lo < 0:
            k = min(k, RANGE_FRACTION * ax.astern / -lo)
    pieces = [Sinusoid(p.axis, p.bias * k, p.amplitude * k, p.frequency * slow, p.start, p.end) for p in ref.pieces]
    out = Reference(pieces, name or variant_name(ref.name))
    rec = {"axis": ax.axis, "time_constant_s": T, "frequency_factor": slow, "amplitude_factor": k,
           "pieces": [{"bias": p.bias, "amplitude": p.amplitude, "frequency_hz": p.frequency} for p in pieces],
           "range": [-ax.astern, ax.ahead], "rule": RULE}
    if ax.note:
        rec["note"] = ax.note
    return out, rec


def radps_reading(ref: Reference) -> Reference:
    """The reference with every sinusoid at 0.2 rad/s instead of its frequency (amplitudes as written)."""
    return Reference([replace(p, frequency=RADPS_FREQUENCY if p.frequency else 0.0) for p in ref.pieces],
                     variant_name(ref.name, RADPS))


def feasible_speed(u_ref: float, capability) -> tuple[float, float]:
    """(speed, factor): a map's u_ref at most MAP_SPEED_FRACTION of the boat's top speed."""
    cap = MAP_SPEED_FRACTION * capability.top_speed_ahead
    k = min(1.0, cap / u_ref) if u_ref > 0 else 1.0
    return u_ref * k, k


def feasible_mission(mission, capability):
    """(the map at a feasible speed, its turns within RANGE_FRACTION of the boat's yaw rate at that
    speed; its record). The name gets "-feasible"."""
    from .mission_fit import check_mission, filleted_mission, scaled_mission, tightest_turn
    from .mission_types import WaypointMission

    u, k = feasible_speed(float(mission.u_ref), capability)
    slower = replace(mission, name=variant_name(mission.name), u_ref=u)
    if k < 1.0:  # the same path at a lower speed takes longer: the time limit follows
        slower = replace(slower, limits=replace(mission.limits, time_limit_s=mission.limits.time_limit_s / k))
    turn, g = tightest_turn(slower), 1.0
    available = RANGE_FRACTION * capability.yaw_rate_at(u)
    corners = {}
    if isinstance(slower, WaypointMission) and available > 0:
        radius = u / available  # the turn that asks RANGE_FRACTION of the yaw rate at this speed
        fitted, g = filleted_mission(slower, radius, CORNER_STEP_DEG)
        corners = {"corner_radius": radius, "corner_step_deg": CORNER_STEP_DEG, "waypoints": len(fitted.waypoints)}
    else:
        if turn is not None and available > 0:
            g = max(1.0, u / turn[0] / available)
        fitted = scaled_mission(slower, g)
    check = check_mission(fitted, capability, scale=g)
    return fitted, {"u_ref": u, "speed_factor": k, "thesis_u_ref": float(mission.u_ref), "geometry_factor": g,
                    "yaw_rate_at_speed": capability.yaw_rate_at(u), "rule": RULE, **corners,
                    "turn_check": None if check is None else check.to_dict()}


__all__ = ["CORNER", "CORNER_STEP_DEG", "FEASIBLE", "MAP_SPEED_FRACTION", "RADPS", "RADPS_FREQUENCY", "RANGE_FRACTION", "RULE", "AxisCapability",
           "axis_capability", "base_name", "feasible_mission", "feasible_reference", "feasible_speed", "is_variant",
           "radps_reading", "variant_name"]
