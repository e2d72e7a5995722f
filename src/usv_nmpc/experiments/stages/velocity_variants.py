"""The velocity tasks' variants, flown beside the thesis's tasks as written in the velocity stage.

- "<task>-feasible" (control/feasible.py): every thesis task scaled to the boat's measured capability,
  noiseless, at the horizons the task has in the thesis (yaw and surge: every horizon; the noisy
  tasks: the noisy horizon with the noise-trained networks). The feasible noisy tasks fly also at the
  study's sigma over VARIANT_SEEDS plant seeds: the loss from sigma = 0 to sigma, with seeds.
- "<noisy task>-0.2rad": the thesis's noisy tasks with "0.2 Hz" read as 0.2 rad/s (amplitudes as
  written), at the study's sigma over the same seeds, beside the thesis's numbers.

The runs are independent (a fresh plant and controller each), so with the models' folders
(`VariantPool`) they fly on a local pool of worker processes, as many at a time as there are cores,
and are gathered in their order: the same numbers as one after another. Their per-update times are
then measured two at a time; the study's timing is that of the thesis tasks' runs, flown alone.

The results keep the thesis stage's shape (fit and saturation by task, horizon, model; the noiseless
run for a feasible task, the mean over seeds for a seeded one) plus the seeded values ("seeded":
task -> sigma -> model -> stats), so the ceilings and comparisons read both alike.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from ...control import feasible as fz
from ...control import references as refs
from ...utils.io import atomic_write_bytes
from ...utils.progress import progress_bar
from ..paired_stats import stats
from ..study_models import in_study_order

VARIANT_SEEDS = 3  # plant seeds of the seeded variants: seed, seed + 1, seed + 2
NOISY = ("noisy-surge", "noisy-yaw")
JOB_FUNCTION = "usv_nmpc.experiments.stages.velocity_variants:variant_run_job"
REFERENCE_COST = 10.0  # a reference model's run (the truth NMPC) against a learned model's, for the pool's order


@dataclass
class VariantPool:
    """What a worker needs to fly a variant run: the models' folders ({H: {name: folder}}, and the
    noisy tasks' {name: folder}) and the specs' inputs (variant_tasks(capability, tasks, durations),
    the capability as its to_dict()). workers: None = the usable cores; below 2, the runs fly here."""

    model_dirs: Mapping
    noisy_model_dirs: Mapping
    capability: dict | None
    tasks: list
    durations: dict
    workers: int | None = None
    engine: object = None  # the run's engine: its workers fly the runs when it is a local pool


def variant_tasks(capability, tasks, durations: dict) -> dict[str, dict]:
    """{name: {"task": VelocityTask, "base", "variant", "noisy_base", "record"}} for the thesis `tasks`;
    feasible variants need a capability (None: only the 0.2 rad/s reading)."""
    from dataclasses import replace

    from .velocity_tasks import TASKS

    out = {}
    for t in tasks:
        base = TASKS[t]
        if capability is not None:
            _, rec = fz.feasible_reference(base.reference(durations[t]), capability)
            name = fz.variant_name(t)
            out[name] = {"task": replace(base, name=name, reference=_feasible(base, capability),
                                         duration=durations[t], noise_std=0.0, boat_units=True),
                         "base": t, "variant": fz.FEASIBLE, "noisy_base": t in NOISY, "record": rec}
        if t in NOISY:
            name = fz.variant_name(t, fz.RADPS)
            out[name] = {"task": replace(base, name=name, reference=_radps(base), duration=durations[t]),
                         "base": t, "variant": fz.RADPS, "noisy_base": True,
                         "record": {"frequency_hz": fz.RADPS_FREQUENCY, "note": "the thesis's 0.2 Hz read as 0.2 rad/s"}}
    return out


def _feasible(base, capability):
    return lambda d: fz.feasible_reference(base.reference(d), capability)[0]


def _radps(base):
    return lambda d: fz.radps_reading(base.reference(d))


def _sigmas(spec: dict, noise_std: float) -> list[float]:
    if spec["variant"] == fz.RADPS:
        return [noise_std]
    return [0.0, noise_std] if spec["noisy_base"] and noise_std > 0 else [0.0]


def run_variant_study(models: dict, noisy_models: dict, specs: dict, out_dir, *, horizons, noisy_horizon: int,
                      seed: int = 0, noise_std: float, plant_spec: str = "builtin", plant_args=None,
                      progress: bool = True, run_task=None, pool: VariantPool | None = None) -> dict:
    """Fly every variant of `specs` (variant_tasks); see the module docstring for the result's shape.
    run_task: the one-run function (velocity_tasks.run_velocity_task unless given), for runs flown
    here; pool: fly them on worker processes instead (run_velocity_task there)."""
    from ...config import TS
    from .velocity_figures import plot_velocity
    from .velocity_tasks import run_velocity_task, write_run

    run_task = run_task or run_velocity_task

    out = Path(out_dir)
    seeds = [seed + k for k in range(VARIANT_SEEDS)]
    jobs = []
    for name, sp in specs.items():
        for H in ([noisy_horizon] if sp["noisy_base"] else list(horizons)):
            hm = noisy_models if sp["noisy_base"] else models.get(H, models.get(str(H), {}))
            for m in in_study_order(hm):
                for sigma in _sigmas(sp, noise_std):
                    for s in ([seed] if sigma == 0 else seeds):  # a noiseless plant: every seed flies alike
                        jobs.append((name, H, m, hm[m], sigma, s))
    res = {"tasks": {n: {k: sp[k] for k in ("base", "variant", "record")} | {"noise_std": _sigmas(sp, noise_std),
                                                                              "duration_s": sp["task"].duration}
                     for n, sp in specs.items()},
           "fit": {}, "saturation": {}, "seeded": {}, "seeded_saturation": {}, "qp_failures": {}, "seeds": seeds,
           "noise_std": noise_std, "rule": fz.RULE, "figures": []}
    raw: dict = {}
    figs: dict = {}
    flown = None if pool is None else _fly_in_pool(jobs, specs, pool, plant_spec, plant_args, progress)
    if flown is None:
        flown = _fly_here(jobs, specs, run_task, plant_spec, plant_args, progress)
    for (name, H, m, model, sigma, s), (log, met) in zip(jobs, flown):
        write_run(out / "variants" / f"{name}_H{H}" / f"sigma{sigma:g}_seed{s}" / m, log, met)
        raw.setdefault((name, str(H), sigma), {}).setdefault(m, {})[s] = (met["fit"], met["saturation"]["share"])
        res["qp_failures"].setdefault(name, {}).setdefault(str(H), {})[m] = (
            res["qp_failures"].get(name, {}).get(str(H), {}).get(m, 0) + met["qp_failures"])
        if s == seed and (sigma == 0 or specs[name]["variant"] == fz.RADPS):
            figs.setdefault((name, H), {})[m] = log
    for (name, h, sigma), per_model in raw.items():
        for m, by_seed in per_model.items():
            fit = stats({k: v[0] for k, v in by_seed.items()})
            sat = stats({k: v[1] for k, v in by_seed.items()})
            res["seeded"].setdefault(name, {}).setdefault(f"{sigma:g}", {})[m] = fit
            res["seeded_saturation"].setdefault(name, {}).setdefault(f"{sigma:g}", {})[m] = sat
            if sigma == min(_sigmas(specs[name], noise_std)):  # the table's value: noiseless, or the seeds' mean
                res["fit"].setdefault(name, {}).setdefault(h, {})[m] = fit["mean"]
                res["saturation"].setdefault(name, {}).setdefault(h, {})[m] = sat["mean"]
    for (name, H), logs in figs.items():
        rel = f"variants/fig_{name}_H{H}.png"
        atomic_write_bytes(out / rel, plot_velocity(logs, f"{name} tracking, H = {H} ({H * TS:.1f} s)",
                                                    noisy=specs[name]["variant"] == fz.RADPS))
        res["figures"].append(rel)
    return res


def _fly_here(jobs: list, specs: dict, run_task, plant_spec: str, plant_args, progress: bool) -> list:
    out = []
    bar = progress_bar(total=len(jobs), desc="velocity variants", unit="run", enabled=progress, leave=True)
    for name, H, m, model, sigma, s in jobs:
        bar.set_postfix_str(f"{name} H={H} {m} sigma={sigma:g} seed={s}")
        out.append(run_task(model, specs[name]["task"], H, seed=s, noise_std=sigma, plant_spec=plant_spec,
                            plant_args=plant_args))
        bar.update(1)
    bar.close()
    return out


def _fly_in_pool(jobs: list, specs: dict, pool: VariantPool, plant_spec: str, plant_args, progress: bool):
    """The runs' (log, metrics) in job order, flown on a local pool; None: fewer than two workers."""
    from ...control.loop import ClosedLoopLog
    from ...engine import Job, local_pool, usable_cores
    from .. import builds
    from ..study_models import is_reference

    n = min(int(pool.workers or usable_cores()), usable_cores(), len(jobs))
    if n < 2:
        return None
    work = []
    for i, (name, H, m, _, sigma, s) in enumerate(jobs):
        folder = pool.noisy_model_dirs[m] if specs[name]["noisy_base"] else pool.model_dirs[H][m]
        payload = {"model_dir": str(folder), "name": name, "horizon": int(H), "sigma": float(sigma), "seed": int(s),
                   "capability": pool.capability, "tasks": list(pool.tasks), "durations": dict(pool.durations),
                   "plant_spec": plant_spec, "plant_args": plant_args}
        cost = specs[name]["task"].duration * (REFERENCE_COST if is_reference(m) else 1.0)
        work.append(Job(key=f"variant-{i}", fn=JOB_FUNCTION, payload=payload, cost=cost))
    if progress:
        print(f"velocity variants: {len(work)} runs, {n} at a time", file=sys.stderr, flush=True)
    with local_pool(pool.engine, n) as engine:
        results = engine.run(work, progress=progress, desc="velocity variants")
    out = []
    for job in work:  # in job order, whatever order they finished in
        r = results[job.key]
        builds.note(r.get("builds"))  # a solver a worker compiled counts in the run's builds
        out.append((ClosedLoopLog(**r["log"]), r["metrics"]))
    return out


_LOADED: dict = {}  # a worker's models by folder: a stage's finished folders do not change under it


def _model(folder: str):
    from ...models.base import load_predictor

    if folder not in _LOADED:
        _LOADED[folder] = load_predictor(folder)
    return _LOADED[folder]


def variant_run_job(payload: Mapping) -> dict:
    """One variant run in a worker: the model in payload["model_dir"] on the variant payload["name"]
    (rebuilt from the capability, tasks and durations); {"log": the ClosedLoopLog's fields, "metrics",
    "builds": a solver this worker compiled, if any}."""
    import usv_nmpc.models  # noqa: F401  (registers every model)

    from ...data.capability import BoatCapability
    from .. import builds
    from .velocity_tasks import run_velocity_task

    p = payload
    cap = None if p["capability"] is None else BoatCapability.from_dict(p["capability"])
    task = variant_tasks(cap, p["tasks"], p["durations"])[p["name"]]["task"]
    start = builds.mark()[0]
    log, met = run_velocity_task(_model(str(p["model_dir"])), task, int(p["horizon"]), seed=int(p["seed"]),
                                 noise_std=float(p["sigma"]), plant_spec=p["plant_spec"], plant_args=p["plant_args"])
    return {"log": dict(vars(log)), "metrics": met, "builds": builds.job_builds(start)}


def variant_ceilings(specs: dict, res: dict, boat, references: list[str], missing: dict, *, plant_spec: str,
                     plant_args, seed: int, folder: Path) -> dict:
    """The variants' open-loop ceilings and truth-NMPC rows (velocity_ceilings), keyed by variant name."""
    from .velocity_ceilings import ceiling_block, open_loop_ceilings

    scale = refs.boat_scale(boat.nu_min, boat.nu_max)  # the 0.2 rad/s reading scales like the thesis's tasks
    ol = open_loop_ceilings({n: sp["task"] for n, sp in specs.items()}, {n: sp["task"].duration for n, sp in specs.items()},
                            scale, boat.thrust_bounds, plant_spec=plant_spec, plant_args=plant_args, seed=seed,
                            folder=Path(folder) / "variants")
    return ceiling_block(res, ol, references, missing)


__all__ = ["VARIANT_SEEDS", "VariantPool", "run_variant_study", "variant_ceilings", "variant_run_job", "variant_tasks"]
