"""Closed-loop robustness: where learned predictors pay off under noise, latency and current.

A grid over measurement noise sigma, actuation latency and a constant water current. At every
point and seed the data is collected at the point's latency, every network trained on it and every
registered model flown on the noisy velocity tasks and the S map on the study's boat with the point's
noise, latency and current (a boat that takes no current setting skips the current points). Three
kinds of engine job (job.py), each done once for what determines it: one data job per (data, seed),
one training per network, data and training variant (the run's network store: a current point, whose
current acts in the closed loop only, flies the default point's networks), one flight job per (point,
seed). Jobs are cached outside the stage folder, under settings that do not include the grid, so
adding a point or a seed runs only the new jobs. Tables and the reading are in tables.py, the figures
in figures.py.

Default grid (coarse): the default point (sigma 0.1, 50 ms, no current: the thesis's) and each axis's
extremes with the other axes at their defaults: 6 points; `full_grid` runs every combination (36).
"""
from __future__ import annotations

from pathlib import Path

from ...utils.io import sha256_json
from .job import S_MAP
from .grid import (AXES, AXIS_TITLES, AXIS_UNITS, QUICK_TASK_S, VELOCITY_TASKS, GridPoint,  # noqa: F401
                              RobustnessConfig, default_point, grid_points, job_key)
from ..study_models import budget_epochs, identified_models, networks, selected_architectures

JOB_FUNCTION = "usv_nmpc.experiments.robustness.job:robustness_job"
DATA_FUNCTION = "usv_nmpc.experiments.robustness.job:data_job"
JOB_SCHEMA = 5  # bump when a job's output or meaning changes: cached jobs of another schema are not reused


def robustness_config(ctx) -> RobustnessConfig:
    raw = dict(ctx.options.get("robustness") or {})
    return RobustnessConfig(**raw).check()


def robustness_settings(ctx) -> dict:
    """What determines the stage: the shared job settings, the points and the seeds."""
    cfg = robustness_config(ctx)
    job = job_settings(ctx, cfg)
    base = int(ctx.options.get("seed", 0))
    seeds = [base] if ctx.quick else [base + k for k in range(cfg.seeds)]
    plant = grid_plant(ctx)
    points = [p.as_dict() for p in grid_points(cfg, ctx.quick)]
    out = {"job": job, "points": points, "seeds": seeds,
           "default_point": default_point(cfg).as_dict(), "full_grid": bool(cfg.full_grid and not ctx.quick),
           "plant": plant}
    if not plant.get("current", True):  # a plant without a current setting: the current axis is not flown
        out["points"] = [p for p in points if p["current"] == 0.0]
        out["dropped_points"] = [p for p in points if p["current"] != 0.0]
    return out


def grid_plant(ctx) -> dict:
    """The study's plant as the grid uses it: its other settings (--plant-arg m=30 ...) are kept, the ones
    the grid sets are dropped. Noise and latency reach any simulator (its own settings, else the wrappers
    of plant/wrappers.py); a water current only a plant that takes one; a real boat (ws://) is not used."""
    from ...plant.factory import factory_parameters
    from .job import GRID_SET

    spec = str(ctx.options.get("plant", "builtin"))
    args = dict(ctx.options.get("plant_args") or {})
    if spec.startswith("ws://"):
        return {"spec": spec, "args": {}, "dropped": [], "usable": False}
    out = {"spec": spec, "args": {k: v for k, v in args.items() if k not in GRID_SET},
           "dropped": sorted(k for k in args if k in GRID_SET), "usable": True}
    if spec != "builtin":  # the built-in Heron's entry stays as it was (its cached jobs with it)
        takes = factory_parameters(spec)
        out["current"] = takes is None or bool({"disturbance", "current"} & takes)
    return out


def s_map_speed(ctx, plant_args: dict, spec: str = "builtin") -> tuple[float, str]:
    """The S map's u_ref as the position stage chooses it ([missions.s], else the thesis's on the Heron)."""
    from ...control.missions import get_mission
    from ..stages.position import mission_speed

    sp = (ctx.options.get("mission_speeds") or {}).get(S_MAP) or {}
    heron = spec == "builtin" and not plant_args
    top = None
    if not sp.get("u_ref") and (sp.get("u_ref_fraction") or not heron):
        from ...data.top_speed import measure_top_speed
        from ...plant.factory import make_plant

        top = measure_top_speed(make_plant(spec, plant_args))["top_speed"]
    return mission_speed(get_mission(S_MAP), sp, top, heron)


def job_settings(ctx, cfg: RobustnessConfig) -> dict:
    """Everything a job needs but its point and seed: the cache key of the jobs."""
    from ... import __version__
    from ..study_models import study_horizons

    H = max(study_horizons(ctx)) if ctx.quick else int(cfg.horizon)
    budget = "robustness_quick" if ctx.quick else cfg.epochs_budget
    scale = float(ctx.options.get("epochs_scale", 1.0))
    epochs = {m: max(1, int(round(e * scale))) for m, e in budget_epochs(budget).items()}
    from ..stages.velocity import TASKS

    dur = {t: (QUICK_TASK_S if ctx.quick else TASKS[t].duration) for t in cfg.tasks if t != S_MAP}
    plant = grid_plant(ctx)
    u_ref, how = s_map_speed(ctx, plant["args"], plant["spec"]) if plant["usable"] else (None, "")
    given = bool(((ctx.options.get("mission_speeds") or {}).get(S_MAP) or {}).get("u_ref"))
    feasible = grid_variants(plant, [t for t in cfg.tasks if t != S_MAP], dur, None if given else u_ref)
    if feasible.get("s_u_ref") is not None:  # a speed the user gives ([missions.s] u_ref) is kept
        u_ref, how = feasible["s_u_ref"], f"feasible: {how}, scaled to the boat's capability"
    spec = {} if plant["spec"] == "builtin" else {"plant_spec": plant["spec"]}  # the Heron's job keys as they were
    return {"version": __version__, "job_schema": JOB_SCHEMA, **spec, "plant_args": plant["args"], "s_u_ref": u_ref,
            "s_u_ref_chosen": how, "identified": identified_models(), "networks": networks(),
            "architectures": selected_architectures(), "epochs": epochs, "horizon": H,
            "tasks": list(cfg.tasks), "durations_s": dur, **feasible.get("job", {}),
            "train_duration": cfg.quick_train_duration if ctx.quick else cfg.train_duration,
            "val_duration": cfg.quick_val_duration if ctx.quick else cfg.val_duration,
            "noise_training": cfg.noise_training, "current_in_data": bool(cfg.current_in_data),
            "current_direction_deg": float(cfg.current_direction_deg)}


def grid_variants(plant: dict, tasks: list[str], durations: dict, s_u_ref) -> dict:
    """The grid flies the feasible variants (control/feasible.py) of its tasks on the grid's boat:
    {"job": {"task_variant", "references": {task: pieces}, "feasible": record}, "s_u_ref"}; {} for a
    boat whose capability cannot be measured (its tasks stay as written, and the report says so)."""
    from ...control import feasible as fz
    from ...data.capability import capability_for
    from ..stages.velocity import TASKS

    if not plant["usable"]:
        return {}
    cap = capability_for(plant["spec"], plant["args"])
    if cap is None:
        return {}
    refs, recs = {}, {}
    for t in tasks:
        ref, rec = fz.feasible_reference(TASKS[t].reference(durations[t]), cap)
        refs[t] = [[p.axis, p.bias, p.amplitude, p.frequency, p.start, p.end if p.end < float("inf") else None]
                   for p in ref.pieces]  # JSON: no infinity
        recs[t] = {k: rec[k] for k in ("time_constant_s", "frequency_factor", "amplitude_factor")}
    out = {"job": {"task_variant": fz.FEASIBLE, "references": refs, "feasible": {"tasks": recs, "rule": fz.RULE}}}
    if s_u_ref is not None:
        out["s_u_ref"], factor = fz.feasible_speed(float(s_u_ref), cap)
        out["job"]["feasible"]["s_speed_factor"] = factor
    return out


def _train_cost(js: dict) -> float:
    from ...models.registry import predictor_class

    return sum(predictor_class(m).estimate_train_seconds(js["horizon"], js["architectures"][m]["layers"],
                                                         js["architectures"][m]["width"], js["epochs"][m])
               for m in js["networks"]) if js["networks"] else 1.0


def data_jobs(settings: dict) -> list:
    """One engine Job per distinct (data, seed) of the grid's points."""
    from ...engine import Job
    from .job import data_key

    js, jobs, seen = settings["job"], [], set()
    for point in settings["points"]:
        for seed in settings["seeds"]:
            key = data_key(point, seed, js["current_in_data"])
            if key not in seen:
                seen.add(key)
                jobs.append(Job(key=key, fn=DATA_FUNCTION, payload={**js, "point": point, "seed": seed}, cost=5.0))
    return jobs


def network_jobs(settings: dict, data: dict) -> list[tuple[str, str, str, dict]]:
    """(point key, network, train key, training-job dict) of every point, seed and network: jobs of one
    train key are one training (jobs.plan). data: data key -> the data job's result."""
    from ..jobs import payload_dataset, train_key
    from .job import data_key, network_config

    js, out, loaded, idents = settings["job"], [], {}, {}
    for point in settings["points"]:
        for seed in settings["seeds"]:
            dk = data_key(point, seed, js["current_in_data"])
            if dk not in loaded:
                loaded[dk] = (payload_dataset(data[dk]["train"]), payload_dataset(data[dk]["val"]))
            train, val = loaded[dk]
            for name in js["networks"]:
                job = {"key": f"{name} {dk} sigma={float(point['noise_std']):g}", "model": name,
                       "horizon": int(js["horizon"]), "config": network_config(js, name, point, seed),
                       "train": train, "val": val, "eval": {}}
                out.append((job_key(point, seed), name, train_key(job, idents), job))
    return out


def make_jobs(settings: dict, data: dict | None = None, trained: dict | None = None) -> list:
    """One flight Job per (point, seed), with its data (data key -> data job result) and its networks'
    records (train key -> jobs.network_record); without them (None), the Jobs' keys and costs only."""
    from ...engine import Job
    from .job import data_key

    js = settings["job"]
    nets: dict = {}
    if data is not None:
        for pk, name, tkey, _ in network_jobs(settings, data):
            nets.setdefault(pk, {})[name] = tkey
    jobs = []
    for point in settings["points"]:
        for seed in settings["seeds"]:
            key = job_key(point, seed)
            payload = {**js, "point": point, "seed": seed}
            if data is not None and all(tk in trained for tk in nets.get(key, {}).values()):  # else cached: not run
                d = data[data_key(point, seed, js["current_in_data"])]
                payload.update(train=d["train"], val=d["val"], data_seconds=d["seconds"],
                               trained={name: trained[tk] for name, tk in nets.get(key, {}).items()})
            jobs.append(Job(key=key, fn=JOB_FUNCTION, payload=payload, cost=30.0))  # builds and flights, roughly
    return jobs


def _as_arrays(d: dict) -> dict:
    """A data job's result as read back from the cache (lists) with its datasets as arrays again."""
    from ..jobs import dataset_payload, payload_dataset

    return {**d, "train": dataset_payload(payload_dataset(d["train"])), "val": dataset_payload(payload_dataset(d["val"]))}


def cache_folder(out: Path, settings: dict) -> Path:
    """Where the jobs are cached: keyed by the job settings only (not the grid, not the seeds)."""
    return Path(out) / "cache" / f"robustness-{sha256_json(settings['job'])[:12]}"


def network_store(out: Path):
    """The run's network store (RunContext.network_cache): the grid's networks beside the stages'."""
    from ...engine.cache import JobCache

    return JobCache(Path(out) / "cache" / "networks")


def run_robustness(out: Path, settings: dict, *, engine=None, workers: int | None = None, progress: bool = True,
                   engine_name: str = "local", address: str | None = None) -> dict:
    """Run (or load from the cache) every job of `settings`; returns the stage's result."""
    from ...engine import make_engine
    from ...engine.cache import JobCache, run_cached
    from .. import builds
    from ..jobs import TRAINING, plan

    cache = JobCache(cache_folder(out, settings))
    store = network_store(out)
    flights = make_jobs(settings)
    before = {j.key for j in flights if cache.done(j.key)}
    fresh: list[str] = []
    counts = {"data_jobs_run": 0, "networks_trained": 0, "networks_from_store": 0, "network_jobs_shared": 0}
    own = engine is None
    engine = engine or make_engine(engine_name, address=address or None, workers=workers)
    try:
        if len(before) < len(flights):
            djobs = data_jobs(settings)
            data = run_cached(engine, djobs, cache, progress=progress, desc="robustness grid: data",
                              on_result=lambda job, r: counts.__setitem__("data_jobs_run", counts["data_jobs_run"] + 1))
            data = {k: _as_arrays(d) for k, d in data.items()}
            nets = network_jobs(settings, data)
            todo = [(tk, job) for pk, _, tk, job in nets if pk not in before]
            distinct = {tk for tk, _ in todo}
            missing = {tk: job for tk, job in todo if not store.done(tk)}
            counts["networks_from_store"] = len(distinct) - len(missing)
            counts["network_jobs_shared"] = len(todo) - len(distinct)
            TRAINING["from_store"] += counts["networks_from_store"]
            TRAINING["merged"] += counts["network_jobs_shared"]
            if missing:
                p = plan([(job["key"], job, None) for job in missing.values()], networks=store)
                counts["networks_trained"] = len(p.tasks)
                engine.run(p.tasks, on_result=p.store, progress=progress, desc="robustness grid: training")
            trained = {tk: store.get(tk) for tk in distinct}
            flights = make_jobs(settings, data, trained)

        def ran(job, r):
            fresh.append(job.key)
            builds.note(r.get("builds"))

        res = run_cached(engine, flights, cache, progress=progress, desc="robustness grid", on_result=ran)
    finally:
        if own:
            engine.close()
    return {"settings": settings, "jobs": {j.key: res[j.key] for j in flights}, "jobs_run": len(fresh),
            "jobs_cached": len(before), **counts, "cache": cache.folder.relative_to(out).as_posix()}


# ---------------------------------------------------------------- the stage
def _run(ctx, folder: Path) -> dict:
    from .figures import draw_figures
    from .stats import aggregate

    s = robustness_settings(ctx)
    if not s["plant"]["usable"]:
        return {"settings": s, "skipped": f"not run on {s['plant']['spec']}: the grid collects data and flies at "
                                          "every point, which a real boat is not made to do unasked"}
    # The run's one engine (reproduce's [study] engine / ray_address), else local processes.
    res = run_robustness(ctx.out, s, engine=getattr(ctx, "engine", None), workers=ctx.options.get("workers"),
                         progress=ctx.progress)
    res["table"] = aggregate(res)
    res["figures"] = draw_figures(res["table"], folder)
    return res


def _report(ctx, res: dict) -> str:
    from .tables import format_report

    if res.get("skipped"):
        return f"## Closed-loop robustness (not in the thesis)\n\n{res['skipped']} (docs/robustness-notes.md).\n"
    text = format_report(res, f"stages/{ctx.stage_dir('robustness').name}", quick=ctx.quick)
    dropped = res["settings"].get("dropped_points")
    if dropped:
        head, sep, rest = text.partition("\n\n")
        text = (f"{head}{sep}Water-current points not flown ({len(dropped)}): the plant "
                f"'{res['settings']['plant']['spec']}' takes no current setting (a plugin declares one with "
                "`current`, plant/wrappers.py).\n\n" + rest)
    return text


def _summary(res: dict) -> str:
    from .tables import reading

    if res.get("skipped"):
        return res["skipped"]
    lines = reading(res["table"])
    nets = ""
    if "networks_trained" in res:
        nets = (f", networks {res['networks_trained']} trained, {res['networks_from_store']} from the store, "
                f"{res['network_jobs_shared']} shared between points")
    return f"{len(res['settings']['points'])} points x {len(res['settings']['seeds'])} seeds " \
           f"({res['jobs_run']} run, {res['jobs_cached']} cached{nets}); " + (lines[0] if lines else "")


def _publish(doc: dict, res: dict) -> None:
    if res.get("skipped"):
        doc["robustness"] = {"skipped": res["skipped"]}
        return
    doc["robustness"] = {"table": res["table"], "points": res["settings"]["points"],
                         "seeds": res["settings"]["seeds"]}


def _enabled(ctx) -> bool:
    return robustness_config(ctx).enabled


def stages() -> list:
    from ..pipeline import Stage

    return [Stage("robustness", "Closed-loop robustness over noise x latency x current", _run,
                  settings=robustness_settings, publish=_publish, report=_report, summary=_summary,
                  enabled=_enabled, weight=600.0)]
