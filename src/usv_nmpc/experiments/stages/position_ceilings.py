"""The ceilings of the position maps in the position stage: each map's open-loop ceiling on the study's
plant's equations (experiments/map_ceilings.py) and the reference models' (truth NMPC) rows."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ...control.missions import Mission, PathMission, WaypointMission


def map_ceilings(mission: Mission, doc: dict, folder: Path, models: dict, ctx, s: dict, searches: list) -> dict:
    """The map's open-loop ceiling(s) on the study's plant's equations (experiments/map_ceilings.py), the
    reference models' saturation, and whether even the truth NMPC saturates most of the time.

    A path map's search is not run here but appended to `searches` as (payload, entry): `run_searches`
    runs them all (side by side) and fills each entry of the returned "open_loop" in place."""
    from ...control.saturation import MEASURES_THE_THRUSTERS
    from ...models.boat import HERON_RECORD, model_boat
    from ..map_ceilings import star_ceilings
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
            entry: dict = {}
            searches.append(({"mission": mission.to_json(), "plant": s["plant"], "plant_args": s["plant_args"],
                              "lo": lo.tolist(), "hi": hi.tolist(), "guess": guess}, entry))
            out["open_loop"] = [entry]
    return out


SEARCH_JOB = "usv_nmpc.experiments.stages.position_ceilings:path_ceiling_job"


def path_ceiling_job(payload) -> dict:
    """One path map's open-loop search in a worker (the mission as its to_json(), the plant by spec)."""
    from ...control.mission_json import mission_from_dict
    from ..map_ceilings import path_ceiling
    from .velocity_ceilings import plant_equations

    p = payload
    eq, _ = plant_equations(p["plant"], p["plant_args"])
    return {"ceiling": path_ceiling(mission_from_dict(p["mission"]), eq, np.asarray(p["lo"], float),
                                    np.asarray(p["hi"], float), np.asarray(p["guess"], float))}


def run_searches(searches: list, *, workers: int | None = None, progress: bool = True, engine=None) -> None:
    """The collected path searches (map_ceilings' `searches`), as many at a time as there are workers
    (local processes, the run's `engine` when it is a local pool: each search is one core's work; the
    same result as run one after another), each result written into its entry."""
    from ...engine import Job, local_pool, usable_cores

    if not searches:
        return
    names = ", ".join(p["mission"]["name"] for p, _ in searches)
    if progress:
        print(f"position: open-loop searches for the path maps' ceilings ({names})", file=sys.stderr, flush=True)
    n = min(int(workers or usable_cores()), usable_cores(), len(searches))
    jobs = [Job(key=f"search-{i}", fn=SEARCH_JOB, payload=p, cost=float(len(p["guess"])))
            for i, (p, _) in enumerate(searches)]
    with local_pool(engine, n) as pool:  # the run's engine when it is a local one; one job: in this process
        results = pool.run(jobs, progress=False)
    for job, (_, entry) in zip(jobs, searches):
        entry.update(results[job.key]["ceiling"])


def _logged_thrusts(path: Path) -> np.ndarray:
    """The applied thrusts of a mission log (MissionRun.to_csv), without the final row (no update)."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return np.column_stack([data["F_left"], data["F_right"]])[:-1]



__all__ = ["map_ceilings", "path_ceiling_job", "run_searches"]
