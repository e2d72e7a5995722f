"""The position stage's maps on the study's boat: its capability, the thesis maps fitted to it and
map files checked against it (control/mission_fit.py), and the report's lines on both and on the
weights each map flew with."""
from __future__ import annotations

from ...control.missions import Mission

THESIS_MAPS = ("star", "s")  # scaled to a boat that turns slower than the Heron (control/mission_fit.py)


def study_capability(ctx, boat):
    """The boat's capability: the data stage's, else the one its models record (None: not measured)."""
    from ...data.capability import BoatCapability

    raw = ctx.result("data").get("capability")
    if raw:
        return BoatCapability.from_dict(raw)
    return None if boat is None else boat.capability


def fit_to_boat(tag: str, mission: Mission, capability):
    """(mission, check): a thesis map scaled to the boat, a map file only checked (control/mission_fit.py)."""
    from ...control.mission_fit import check_mission, fit_mission

    if capability is None:
        return mission, None
    if tag in THESIS_MAPS:
        return fit_mission(mission, capability)
    return mission, check_mission(mission, capability)


def fit_lines(pos: dict) -> list[str]:
    """Per map: its tightest turn against the boat's capability, how it was scaled, the weights flown."""
    from .velocity import weights_line

    out = []
    for tag, block in pos.items():
        if not isinstance(block, dict):
            continue
        chk = block.get("turn_check")
        if block.get("skipped"):
            out += [f"Map '{tag}' not flown: {block['skipped']}.", ""]
            continue
        if chk:
            scaled = (f" Scaled by {chk['scale']:.3g} to this boat (waypoints or track, acceptance radius and time "
                      "limit, about the start)." if chk["scale"] != 1.0 else "")
            out += [f"{chk['message']} (control/mission_fit.py).{scaled}", ""]
        w = block.get("weights")
        if w:
            out.append(f"Map '{tag}' " + weights_line(w)[0].lower() + weights_line(w)[1:])
    return out
