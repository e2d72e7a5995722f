"""`usv-nmpc reproduce`: the study of the thesis as a list of cached stages.

Writes DIR/results.json (one key per table family) and DIR/report.md (each table beside the
thesis's values). Adding a stage = one entry in `stages()`.
"""
from __future__ import annotations

import importlib
import sys
import platform
import time
from dataclasses import dataclass, replace
from pathlib import Path

from .. import __version__
from ..config import NOISE_STD
from ..utils.io import atomic_write_json, atomic_write_text, read_json
from ..data.capability import CAPABILITY_TESTS
from .pipeline import RunContext, Stage, load_stages, run_stages
from .study_models import identified_models, select_models


@dataclass(frozen=True)
class DataSettings:
    train_duration: float = 764.1  # thesis 4.2: 7641 samples
    val_duration: float = 180.0  # thesis 4.2: 1800 samples
    train_seed: int = 0
    val_seed: int = 1  # an independent excitation draw (thesis 4.2)
    noise_std: float = NOISE_STD  # thesis 4.5.3: sigma of the noisy records


QUICK_DATA = DataSettings(train_duration=150.0, val_duration=50.0)


def data_settings(ctx: RunContext) -> DataSettings:
    base = QUICK_DATA if ctx.quick else DataSettings()
    d = ctx.options.get("data")  # the study file's [data] (experiments/study.py)
    if d:
        base = DataSettings(train_duration=d["quick_train_duration" if ctx.quick else "train_duration"],
                            val_duration=d["quick_val_duration" if ctx.quick else "val_duration"],
                            train_seed=d["train_seed"], val_seed=d["val_seed"], noise_std=d["noise_std"])
    seed = int(ctx.options.get("seed", 0))  # --seeds: study seed s draws excitations 2s and 2s + 1
    return replace(base, train_seed=base.train_seed + 2 * seed, val_seed=base.val_seed + 2 * seed)


def plant_settings(ctx: RunContext) -> dict:
    """The boat of the study: a plant spec and its settings (`--plant`, `--plant-arg`, [plant])."""
    return {"plant": str(ctx.options.get("plant", "builtin")), "plant_args": dict(ctx.options.get("plant_args") or {})}


def study_boat(data_result: dict):
    """The boat of the study as the models record it (models/boat.py), from the data stage's result."""
    from dataclasses import replace as _replace

    from ..data.capability import BoatCapability

    rec = _study_boat(data_result)
    raw = data_result.get("capability")
    return rec if not raw else _replace(rec, capability=BoatCapability.from_dict(raw))


def _study_boat(data_result: dict):
    from ..models.boat import ASSUMED, HERON_LIMITS, HERON_RECORD, BoatRecord
    from ..plant.base import PlantLimits

    if "plant_limits" not in data_result:  # a data stage from before plant limits: the Heron
        return BoatRecord(HERON_RECORD.name, HERON_RECORD.thrust, HERON_RECORD.velocity, ASSUMED, ASSUMED,
                          HERON_LIMITS)
    raw = data_result["plant_limits"]
    if raw is None:
        s = data_result["summary"]["train"]
        lo, hi = s["nu_min"], s["nu_max"]
        return BoatRecord("boat without declared limits", tuple(zip(s["tau_min"], s["tau_max"])),
                          tuple(zip(lo, hi)), "data", "data", None)
    lim = PlantLimits.from_dict(raw)
    if lim.has_velocity_ranges:
        return BoatRecord(lim.name, (lim.F_left, lim.F_right), (lim.u, lim.v, lim.r), limits=lim)
    s = data_result["summary"]["train"]
    return BoatRecord(lim.name, (lim.F_left, lim.F_right), tuple(zip(s["nu_min"], s["nu_max"])), "declared",
                      "data", lim)


# ---------------------------------------------------------------- data
def _data_run(ctx: RunContext, folder: Path) -> dict:
    from ..data.capability import capability_for
    from ..data.collect import collect_dataset
    from ..data.dataset import write_dataset
    from ..data.figures import plot_dataset

    from ..data.top_speed import measure_top_speed
    from ..plant.factory import make_plant

    s = data_settings(ctx)
    p = plant_settings(ctx)
    jobs = {
        "train": (s.train_duration, s.train_seed, 0.0),
        "val": (s.val_duration, s.val_seed, 0.0),
        "train_noisy": (s.train_duration, s.train_seed, s.noise_std),
        "val_noisy": (s.val_duration, s.val_seed, s.noise_std),
    }
    out: dict = {"summary": {}}
    records = {key: collect_dataset(duration, seed, noise_std=noise, plant=p["plant"], plant_args=p["plant_args"],
                                    progress=ctx.progress)
               for key, (duration, seed, noise) in jobs.items()}
    # The boat's capability (data/capability.py): step tests on a simulator, the training record's envelope
    # behind ws:// (a real boat is not driven full ahead unasked); recorded in every sidecar.
    cap = capability_for(p["plant"], p["plant_args"], seed=s.train_seed, data=[records["train"]])
    out["capability"] = None if cap is None else cap.to_dict()
    for key, (duration, seed, noise) in jobs.items():
        ds = records[key]
        if cap is not None:
            ds.meta["capability"] = out["capability"]
        out.setdefault("plant_limits", ds.meta.get("plant_limits"))
        write_dataset(folder / f"{key}.csv", ds)
        out[key] = f"{key}.csv"
        out["summary"][key] = {"rows": len(ds), "duration_s": ds.duration, "seed": seed, "noise_std": noise,
                               "nu_min": ds.nu.min(axis=0).tolist(), "nu_max": ds.nu.max(axis=0).tolist(),
                               "tau_min": ds.tau.min(axis=0).tolist(), "tau_max": ds.tau.max(axis=0).tolist()}
        if noise == 0.0:
            fig = f"{key}_snapshot.png"
            plot_dataset(ds, folder / fig, t0=0.0, t1=min(120.0, ds.duration))
            out[f"figure_{key}"] = fig
    out["plant"] = p
    if p["plant"].startswith("ws://"):  # a real boat is not driven full ahead for 30 s unasked
        out["top_speed"] = None
        out["top_speed_note"] = "not measured on a real boat: give the missions' u_ref in m/s"
    else:
        boat = make_plant(p["plant"], p["plant_args"], seed=s.train_seed)
        try:
            out["top_speed"] = measure_top_speed(boat)
        except ValueError as exc:
            out["top_speed"], out["top_speed_note"] = None, str(exc)
        finally:
            getattr(boat, "close", lambda: None)()
    return out


def _data_report(ctx: RunContext, res: dict) -> str:
    from ..config import NU_MAX, NU_MIN

    heron = study_boat(res).is_heron
    rows = ["| dataset | rows | duration [s] | seed | noise sigma | u range [m/s] | v range [m/s] | r range [rad/s] |",
            "|---|---|---|---|---|---|---|---|"]
    for key, s in sorted(res["summary"].items()):  # one order, fresh or read back from the (sorted) JSON
        rng = " | ".join(f"{lo:.2f} .. {hi:.2f}" for lo, hi in zip(s["nu_min"], s["nu_max"]))
        rows.append(f"| {key} | {s['rows']} | {s['duration_s']:.1f} | {s['seed']} | {s['noise_std']} | {rng} |")
    lim = " | ".join(f"{lo:.2f} .. {hi:.2f}" for lo, hi in zip(NU_MIN, NU_MAX))
    if heron:
        rows.append(f"| thesis (Table 4.4 limits; 7641 / 1800 rows) | | 764.1 / 180.0 | | | {lim} |")
    else:
        b = study_boat(res)
        rows.append(f"| {b.name} ({b.velocity_source} ranges) | | | | | "
                    + " | ".join(f"{lo:.2f} .. {hi:.2f}" for lo, hi in b.velocity) + " |")
    top = res.get("top_speed")
    if top:
        rows.append(f"\nTop speed (both thrusters at {top['thrust']} N for {top['duration_s']:g} s): "
                    f"{top['top_speed']:.3f} m/s" + (" (heron.md: about 2.74 m/s)" if heron else "") + ".")
    if res.get("capability"):
        from ..data.capability import BoatCapability

        cap = BoatCapability.from_dict(res["capability"])
        rows.append(f"\nCapability: {cap.describe()}; the tightest steady turn at "
                    + ", ".join(f"{u:g} m/s: {cap.yaw_rate_at(u):.3f} rad/s, radius {cap.turning_radius_at(u):.2f} m"
                                for u in _report_speeds(cap)) + "." + "".join(f" {n}." for n in cap.notes))
    from .report.captions import figure_md

    figs = "".join("\n" + figure_md(f"stages/{ctx.stage_dir('data').name}/{res[k]}") for k in res
                   if k.startswith("figure_"))
    return ("## Identification data (thesis 4.2, Figs. 4.3/4.4)\n\n" + "\n".join(rows) + "\n"
            + figs)


def _report_speeds(cap) -> list[float]:
    """Surge speeds at which the report reads the turn curve: a third, half and two thirds of the top speed."""
    return [round(f * cap.top_speed_ahead, 2) for f in (1 / 3, 1 / 2, 2 / 3)]


def base_stages() -> list[Stage]:
    return [
        Stage("data", "collect identification data from the boat", _data_run,
              settings=lambda ctx: vars(data_settings(ctx)) | {"version": __version__} | plant_settings(ctx)
              | {"capability_tests": CAPABILITY_TESTS},
              report=_data_report,
              summary=lambda r: ", ".join(f"{k} {v['rows']} rows" for k, v in r["summary"].items()), weight=4.0),
    ]


# Later stages come from their own modules, each exposing `stages() -> list[Stage]`, in study order.
STAGE_MODULES = (
    "usv_nmpc.experiments.stages.identification",  # identified models, neural training, Table 4.5, sweeps, latency
    "usv_nmpc.experiments.stages.velocity",  # Tables 4.6-4.8
    "usv_nmpc.experiments.stages.position",  # Tables 4.9-4.11
    "usv_nmpc.experiments.robustness.stage",  # closed loop over noise x latency x current
)


def stages() -> list[Stage]:
    out = base_stages()
    for name in STAGE_MODULES:
        out.extend(importlib.import_module(name).stages())
    return out


def build_results(ctx: RunContext, all_stages: list[Stage], results: dict) -> dict:
    doc = {"version": __version__, "quick": ctx.quick, "options": ctx.options,
           "machine": {"python": platform.python_version(), "platform": platform.platform(),
                       "processor": platform.processor() or platform.machine()}}
    for stage in all_stages:
        if stage.publish and stage.name in results:
            stage.publish(doc, results[stage.name])
    return doc


def build_report(ctx: RunContext, all_stages: list[Stage], results: dict) -> str:
    parts = ["# usv-nmpc study report\n"]
    if "data" in results:
        b = study_boat(results["data"])
        parts.append(f"**Boat:** {b.describe()}" + ("" if b.is_heron else
                     ". Not the thesis's Heron: the tables show this boat's own numbers, no thesis columns") + ".\n")
    if ctx.quick:
        parts.append("> **Quick run** (`--quick`): short data, few epochs, H = 5 only. The numbers show that "
                     "the pipeline works end to end; they are not comparable with the thesis.\n")
    heron = "data" not in results or study_boat(results["data"]).is_heron
    parts.append(("Each table shows our value beside the thesis's (Chapter 4). " if heron else "")
                 + "Figures are under `stages/`.\n")
    for stage in all_stages:
        if stage.report and stage.name in results:
            parts.append(stage.report(ctx, results[stage.name]).rstrip() + "\n")
    from .report.reading import reading_md

    reading = reading_md(results.get("velocity"), (results.get("position") or {}).get("position"))
    if reading:
        parts.append(reading)
    return "\n".join(parts)


# Stages repeated for every extra seed of --seeds (their reports show mean +- std over the seeds),
# and the results.json keys summarised in results.json "seeds". Each identified model's stage and
# results.json block carry its name.
def seeded_stages() -> tuple[str, ...]:
    return ("data", *identified_models(), "neural", "identification", "sweep", "latency", "velocity", "position")


def seed_summary_keys() -> tuple[str, ...]:
    return (*identified_models(), "identification_mse", "sweep_mse", "latency_mse", "velocity", "position")


def _leaves(obj, prefix=""):
    if isinstance(obj, bool) or obj is None:
        return
    if isinstance(obj, (int, float)):
        yield prefix, float(obj)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(obj, list) and len(obj) <= 64:  # sweep grids, latency curves; not long series
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{prefix}[{i}]")


def seed_statistics(docs: list[dict]) -> dict:
    """{"n", "seeds", "mean": {path: m}, "std": {path: s}} over the numeric leaves that every seed has."""
    import numpy as np

    per = [dict(_leaves({k: d[k] for k in seed_summary_keys() if k in d})) for d in docs]
    common = [p for p in per[0] if all(p in q for q in per[1:])]
    vals = {p: np.array([q[p] for q in per]) for p in common}
    return {"n": len(docs), "mean": {p: float(np.mean(v)) for p, v in vals.items()},
            "std": {p: float(np.std(v, ddof=1)) if len(v) > 1 else 0.0 for p, v in vals.items()},
            "values": {p: v.tolist() for p, v in vals.items()}}


def reproduce(out: str | Path, *, quick: bool = False, options: dict | None = None,
              only: list[str] | None = None, seeds: int = 1, engine=None) -> dict:
    """Run the study on one engine for every stage: `engine` (kept open), else the one options
    "engine" ("local" | "ray") and "ray_address" name, made here and closed at the end. With
    seeds > 1 the seeded stages run for seeds 1 .. seeds-1 too; the report shows mean ± std over the
    seeds. Every seeded stage's training jobs, of all seeds, go to the engine at once."""
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    from . import builds
    from .jobs import training_mark

    t0 = time.perf_counter()
    built_at = (*builds.mark(), training_mark())
    opts = dict(options or {}, seed=int((options or {}).get("seed", 0)))
    select_models(opts.get("models"))  # the study file's [models] compare; empty = every registered model
    own = engine is None
    try:
        if own:
            from ..engine import make_engine

            engine = make_engine(str(opts.get("engine") or "local"), opts.get("ray_address") or None,
                                 opts.get("workers"))
        return _reproduce_seeds(Path(out), quick, opts, only, seeds, t0, engine, built_at)
    finally:
        select_models(None)
        if own and engine is not None:
            engine.close()


def _reproduce_seeds(out: Path, quick: bool, opts: dict, only, seeds: int, t0: float, engine,
                     built_at: tuple) -> dict:
    from . import builds
    from .jobs import training_since
    from .seeds import submit_seed_jobs

    runs = [_plan(out, quick, opts, only, engine)]
    for k in range(1, seeds):
        keep = [s for s in seeded_stages() if not only or s in only]
        if keep:
            runs.append(_plan(out, quick, dict(opts, seed=opts["seed"] + k), keep, engine))
    # Every seeded stage's training jobs (neural, sweep, latency; of every seed) in one go, longest
    # first: one pool keeps both cores busy to the end, not each stage's tail on one of them.
    submit_seed_jobs(runs, seeded_stages(), engine, progress=runs[0][0].progress)
    results = []
    for k, (ctx, all_stages) in enumerate(runs):
        if k:
            print(f"=== seed {ctx.options['seed']} ({k + 1} of {seeds}) ===", file=sys.stderr, flush=True)
        results.append(run_stages(ctx, all_stages))
    ctx, all_stages = runs[0]
    seed_stats = seed_results = None
    if len(runs) > 1:
        seed_stats = seed_statistics([build_results(c, s, r) for (c, s), r in zip(runs, results)])
        seed_results = merge_seeds(ctx, results)
    timing = {"wall_time_s": round(time.perf_counter() - t0, 1), **builds.tally(builds.since(built_at[:2])),
              "training": training_since(built_at[2])}
    return write_outputs(ctx, all_stages, results[0], wall_time_s=timing["wall_time_s"],
                         seed_stats=seed_stats, seed_results=seed_results, timing=timing)


def merge_seeds(ctx: RunContext, results: list[dict]) -> dict:
    """The seeded stages' results merged over the seeds (seeds.merge_results), metric figures
    redrawn with the spread in DIR/seeds/."""
    from .seeds import merge_results, spread_figures

    names = [n for n in seeded_stages() if all(n in r for r in results)]
    merged = {n: merge_results([r[n] for r in results]) for n in names}
    return spread_figures(merged, ctx.out / "seeds", len(results))


def _plan(out: Path, quick: bool, opts: dict, only, engine) -> tuple[RunContext, list[Stage]]:
    """A seed's run: its context and the stages it runs."""
    ctx = RunContext(out=out, quick=quick, options=opts, engine=engine)
    ctx.out.mkdir(parents=True, exist_ok=True)
    all_stages = stages()
    # A stage switched off by the study (e.g. [robustness] enabled = false) runs only when --only names it.
    all_stages = [s for s in all_stages if s.enabled is None or s.enabled(ctx) or s.name in (only or ())]
    if only:
        by_name = {s.name: s for s in all_stages}
        unknown = sorted(set(only) - set(by_name))
        if unknown:
            raise ValueError(f"unknown stage(s) {unknown}; stages are {list(by_name)}")
        keep, todo = set(), list(only)
        while todo:  # the stages asked for and everything they need
            name = todo.pop()
            if name not in keep:
                keep.add(name)
                todo.extend(by_name[name].requires)
        all_stages = [s for s in all_stages if s.name in keep]
    return ctx, all_stages


def write_outputs(ctx: RunContext, all_stages: list[Stage], results: dict, wall_time_s: float | None,
                  seed_stats: dict | None = None, seed_results: dict | None = None, timing: dict | None = None) -> dict:
    """results.json (the first seed's numbers, plus "seeds": mean/std/values per quantity; "timing": this
    run's wall time and solver builds), report.md and report.html (with seed_results: every seeded
    stage's tables as mean ± std over the seeds)."""
    from .report.html import markdown_to_html

    doc = build_results(ctx, all_stages, results)
    doc["wall_time_s"] = wall_time_s
    if timing is not None:
        doc["timing"] = timing
    doc["summary"] = [f"{s.title}: {s.summary(results[s.name])}" for s in all_stages
                      if s.summary and s.name in results]
    if seed_stats:
        doc["seeds"] = seed_stats
    md = build_report(ctx, all_stages, {**results, **(seed_results or {})})
    if seed_results:
        from .seeds import seed_note

        head, _, rest = md.partition("\n")
        md = f"{head}\n\n{seed_note(seed_stats['n'], int(ctx.options.get('seed', 0)))}{rest}"
    atomic_write_json(ctx.out / "results.json", doc)
    atomic_write_text(ctx.out / "report.md", md)
    atomic_write_text(ctx.out / "report.html", markdown_to_html(md, ctx.out))
    return doc


def rebuild_report(out: str | Path) -> dict:
    """Rebuild results.json, report.md and report.html from finished stages; runs nothing."""
    out = Path(out)
    prev = out / "results.json"
    if not prev.is_file():
        raise FileNotFoundError(f"{out}: no results.json; run `usv-nmpc reproduce --out {out}` first")
    old = read_json(prev, "the results of `usv-nmpc reproduce`")
    ctx = RunContext(out=out, quick=bool(old.get("quick")), options=dict(old.get("options") or {}))
    select_models(ctx.options.get("models"))
    try:
        all_stages = stages()
        results = load_stages(ctx, all_stages)
        if not results:
            raise FileNotFoundError(f"{out}/stages: no finished stage matches the settings in results.json")
        n = int((old.get("seeds") or {}).get("n", 1))
        seed_results = None
        if n > 1:  # the other seeds' finished stages
            first = int(ctx.options.get("seed", 0))
            per = [results] + [load_stages(RunContext(out=out, quick=ctx.quick,
                                                      options=dict(ctx.options, seed=first + k)), all_stages)
                               for k in range(1, n)]
            seed_results = merge_seeds(ctx, per)
        return write_outputs(ctx, all_stages, results, wall_time_s=old.get("wall_time_s"),
                             seed_stats=old.get("seeds"), seed_results=seed_results, timing=old.get("timing"))
    finally:
        select_models(None)
