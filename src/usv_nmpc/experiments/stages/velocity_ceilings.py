"""The ceilings of the velocity tasks: the truth NMPC (the reference models, flown like every other
model) and the open-loop optimum of each task on the plant's own equations (experiments/ceilings.py).

`open_loop_ceilings` takes any tasks (`velocity.VelocityTask`: reference, run length, axis, fit
window), so task variants get their ceilings from the same call; `ceiling_block` gathers, per task,
what results.json and the report show: the open-loop ceiling, each reference model's fit and
saturation share, and whether even the truth NMPC saturates most of the time.
"""
from __future__ import annotations

from pathlib import Path

from ...control import references as refs
from ...control.saturation import MEASURES_THE_THRUSTERS
from ...utils.io import atomic_write_json
from ..ceilings import velocity_ceiling

CEILINGS_VERSION = 1  # bump when the open-loop ceilings' method changes (it keys the stage's cache)


def plant_equations(plant_spec: str = "builtin", plant_args=None):
    """(equations, why not): the built-in Heron's equations of the study's plant, or None and one line why."""
    from ...models import equations_for_plant
    from ...plant.factory import make_plant

    if str(plant_spec).startswith("ws://"):
        return None, "not available: a real boat behind rosbridge has no equations to search on"
    plant = make_plant(plant_spec, plant_args)
    try:
        eq = equations_for_plant(plant)
    finally:
        getattr(plant, "close", lambda: None)()
    if eq is None:
        return None, ("not available: the open-loop search runs on the built-in Heron's equations, and this plant "
                      "offers none in that form")
    return eq, ""


def open_loop_ceilings(tasks: dict, durations: dict, scale, bounds, *, plant_spec: str = "builtin", plant_args=None,
                       seed: int = 0, folder: Path | None = None) -> dict:
    """{task name: open-loop ceiling} for `tasks` {name: VelocityTask}; `bounds` (lo, hi) thrust bounds [N],
    `scale` the boat's reference scale. The best sequence of each is written to folder/open_loop_<task>.json."""
    eq, why = plant_equations(plant_spec, plant_args)
    out = {}
    for name, task in tasks.items():
        if eq is None:
            out[name] = {"available": False, "note": why}
            continue
        dur = float(durations[name])
        k = 1.0 if getattr(task, "boat_units", False) else scale  # a feasible variant is in the boat's units
        c = velocity_ceiling(eq, refs.scaled(task.reference(dur), k), dur, task.axis, task.fit_from,
                             bounds[0], bounds[1], seed=seed)
        thrusts = c.pop("thrusts")
        if folder is not None:
            atomic_write_json(Path(folder) / f"open_loop_{name}.json",
                              {"task": name, "ts": eq.ts, "thrusts": thrusts, "note": "held from t = 0, from rest"})
        out[name] = {"available": True, **c}
    return out


def ceiling_block(res: dict, open_loop: dict, references: list[str], missing: dict[str, str]) -> dict:
    """Per task: {"open_loop", "truth_nmpc": {model: {"fit": {H: %}, "saturation": {H: share}} or
    {"available": False, "note"}}, "measures_the_thrusters": a reference NMPC saturated > 50 % at its longest H}."""
    out = {}
    for task, ol in open_loop.items():
        noisy = task.startswith("noisy") and task not in res.get("fit", {})  # a variant keeps every fit in "fit"
        block = {"open_loop": ol, "truth_nmpc": {}, "measures_the_thrusters": False}
        for m in references:
            if m in missing:
                block["truth_nmpc"][m] = {"available": False, "note": missing[m]}
                continue
            sat = {h: v[m] for h, v in res.get("saturation", {}).get(task, {}).items() if m in v}
            if noisy:
                fit = {h: res["noisy_fit"][task.split("-")[1]][m] for h in sat
                       if m in res.get("noisy_fit", {}).get(task.split("-")[1], {})}
            else:
                fit = {h: v[m] for h, v in res.get("fit", {}).get(task, {}).items() if m in v}
            if not sat:
                continue
            block["truth_nmpc"][m] = {"fit": fit, "saturation": sat}
            longest = max(sat, key=int)
            block["measures_the_thrusters"] |= bool(sat[longest] > MEASURES_THE_THRUSTERS)
        out[task] = block
    return out


__all__ = ["CEILINGS_VERSION", "ceiling_block", "open_loop_ceilings", "plant_equations"]
