"""The position stage's feasible maps ("star-feasible", "s-feasible": control/feasible.py), flown
noiseless beside the thesis's maps, and the per-model comparison of every map table (comparison.py):
completion time of the star, mean distance of the S map, their gaps to the truth NMPC and to the
open-loop ceiling, the saturated share, and the paired comparison against the baseline (one seed)."""
from __future__ import annotations

from pathlib import Path

from ...control import feasible as fz
from ...control.missions import get_mission
from .comparison import comparison_table, model_rows

THESIS_MAPS = ("star", "s")  # the maps with a feasible variant (position_fit.THESIS_MAPS)

FEASIBLE_NOISE_STD = 0.0  # the feasible maps fly noiseless: what the boat, not the noise, allows


def fly_feasible_maps(ctx, s: dict, models: dict, cap, boat, folder: Path, H: int, controllers: dict,
                      run_scenario) -> dict:
    """{variant tag: (mission, run_scenario doc, record)} of the thesis maps the stage flies (run_scenario:
    the position stage's); {} without a capability."""
    if cap is None:
        return {}
    out = {}
    for tag in s["maps"]:
        if tag not in THESIS_MAPS:
            continue
        mission, rec = fz.feasible_mission(get_mission(tag), cap)
        chk = rec["turn_check"]
        if chk is not None and not chk["flyable"]:
            out[mission.name] = (mission, None, rec)
            continue
        doc = run_scenario(mission, models, folder, horizon=H, noise_std=FEASIBLE_NOISE_STD, seed=s["seed"],
                           progress=ctx.progress, controllers=controllers, timing_flights=1, plant=s["plant"],
                           plant_args=s["plant_args"], hull=None if boat is None else boat.hull)
        out[mission.name] = (mission, doc, rec)
    return out


def add_feasible_maps(pos: dict, flown: dict, folder: Path, models: dict, ctx, s: dict, summarize,
                      searches: list) -> dict:
    """pos[variant] blocks (the position stage's `summarize` shape, its ceilings and record); returns
    {variant tag: figures}. searches: as position_ceilings.map_ceilings's."""
    from .position_ceilings import map_ceilings

    figures = {}
    for tag, (mission, doc, rec) in flown.items():
        if doc is None:
            pos[tag] = {"skipped": "the boat cannot fly the feasible map's turns", "feasible": rec}
            continue
        block = summarize({tag: doc})[tag]
        block["feasible"] = rec | {"noise_std": FEASIBLE_NOISE_STD, "base": fz.base_name(tag)}
        block["ceilings"] = map_ceilings(mission, doc, folder, models, ctx, s, searches)
        pos[tag] = block
        figures[tag] = doc["figures"]
    return figures


def _ceiling_value(block: dict):
    ol = [c for c in (block.get("ceilings") or {}).get("open_loop", []) if c.get("available", True)
          and c.get("kind") in ("bound", "best found")]
    return ol[0]["value"] if ol else None


def map_comparison(pos: dict) -> dict:
    """{map: {"metric", "rows"}}: completion time (waypoint maps) or mean distance (path maps), lower is better."""
    from ..study_models import is_reference

    out = {}
    for tag, block in pos.items():
        if not isinstance(block, dict) or "status" not in block:
            continue
        path = "mean_dist" in block
        key = "mean_dist" if path else "completion_s"
        values = {m: (v if block["status"].get(m) == "completed" else None) for m, v in block[key].items()}
        truth = {m: v for m, v in values.items() if is_reference(m)}
        out[tag] = {"metric": key, "rows": model_rows(values, higher=False, saturation=block.get("saturation"),
                                                      truth=truth, ceiling=_ceiling_value(block))}
    return out


def comparison_md(pos: dict) -> list[str]:
    """The report's per-model comparison of every map (thesis maps and feasible ones)."""
    out = []
    for tag, c in map_comparison(pos).items():
        unit, what, spec = ("m", "mean distance", ".3f") if c["metric"] == "mean_dist" else ("s", "completion", ".1f")
        rec = (pos[tag].get("feasible") or {})
        how = (f" (feasible: u_ref {rec['u_ref']:.2f} m/s, {rec['speed_factor']:.3f} x the thesis's "
               f"{rec['thesis_u_ref']:.2f} m/s, noiseless)" if rec else "")
        out += [f"*{tag} map{how}: per model; gaps are how much worse; a run that did not complete has no value*", ""]
        out += comparison_table(c["rows"], unit=unit, spec=spec, what=what) + [""]
    return out


__all__ = ["FEASIBLE_NOISE_STD", "add_feasible_maps", "comparison_md", "fly_feasible_maps", "map_comparison"]
