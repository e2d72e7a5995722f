"""The ceilings of the position maps in the position stage: each map's open-loop ceiling on the study's
plant's equations (experiments/map_ceilings.py) and the reference models' (truth NMPC) rows."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ...control.missions import Mission, PathMission, WaypointMission


def map_ceilings(mission: Mission, doc: dict, folder: Path, models: dict, ctx, s: dict) -> dict:
    """The map's open-loop ceiling(s) on the study's plant's equations (experiments/map_ceilings.py), the
    reference models' saturation, and whether even the truth NMPC saturates most of the time."""
    from ...control.saturation import MEASURES_THE_THRUSTERS
    from ...models.boat import HERON_RECORD, model_boat
    from ..map_ceilings import path_ceiling, star_ceilings
    from ..study_models import references, unavailable_references
    from .velocity_ceilings import plant_equations

    eq, why = plant_equations(s["plant"], s["plant_args"])
    boat = model_boat(next(iter(models.values()))) if models else HERON_RECORD
    lo, hi = (np.broadcast_to(np.asarray(b, float), (2,)) for b in boat.thrust_bounds)
    refs_here = [m for m in references() if m in doc["metrics"]]
    out = {"truth_nmpc": {m: {"available": False, "note": n} for m, n in unavailable_references(ctx).items()},
           "measures_the_thrusters": False, "open_loop": []}
    for m in refs_here:
        sat = (doc["metrics"][m].get("saturation") or {}).get("share")
        out["truth_nmpc"][m] = {k: doc["metrics"][m].get(k) for k in ("status", "completion_s", "mean_dist")
                                if k in doc["metrics"][m]} | {"saturation": sat}
        out["measures_the_thrusters"] |= bool(sat is not None and sat > MEASURES_THE_THRUSTERS)
    if eq is None:
        out["open_loop"] = [{"label": "open-loop ceiling (any controller)", "available": False, "note": why}]
        return out
    if isinstance(mission, WaypointMission):
        out["open_loop"] = star_ceilings(mission, eq, float(hi.sum()))
    elif isinstance(mission, PathMission):
        guess = next((_logged_thrusts(folder / doc["files"][f"log_{m}"]) for m in refs_here), None)
        if guess is None or len(guess) < 3:
            out["open_loop"] = [{"label": "open-loop best found", "available": False,
                                 "note": "needs the truth NMPC's run as the search's start"}]
        else:
            if ctx.progress:
                print(f"position {mission.name}: open-loop search for the map's ceiling", file=sys.stderr, flush=True)
            out["open_loop"] = [path_ceiling(mission, eq, lo, hi, guess)]
    return out


def _logged_thrusts(path: Path) -> np.ndarray:
    """The applied thrusts of a mission log (MissionRun.to_csv), without the final row (no update)."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return np.column_stack([data["F_left"], data["F_right"]])[:-1]



__all__ = ["map_ceilings"]
