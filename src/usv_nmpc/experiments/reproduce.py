"""`usv-nmpc reproduce`: the study of the thesis as a list of cached stages.

Writes DIR/results.json (one key per table family) and DIR/report.md (each table beside the
thesis's values). Adding a stage = one entry in `stages()`.
"""
from __future__ import annotations

import importlib
import platform
import time
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..utils.io import atomic_write_json, atomic_write_text
from .pipeline import RunContext, Stage, load_stages, prune_stale, run_stages


@dataclass(frozen=True)
class DataSettings:
    train_duration: float = 764.1  # thesis 4.2: 7641 samples
    val_duration: float = 180.0  # thesis 4.2: 1800 samples
    train_seed: int = 0
    val_seed: int = 1  # an independent excitation draw (thesis 4.2)
    noise_std: float = 0.1  # thesis 4.5.3: sigma of the noise-trained models' data


QUICK_DATA = DataSettings(train_duration=150.0, val_duration=50.0)


def data_settings(ctx: RunContext) -> DataSettings:
    return QUICK_DATA if ctx.quick else DataSettings()


# ---------------------------------------------------------------- data
def _data_run(ctx: RunContext, folder: Path) -> dict:
    from ..data.collect import collect_dataset
    from ..data.dataset import write_dataset
    from ..data.figures import plot_dataset

    s = data_settings(ctx)
    jobs = {
        "train": (s.train_duration, s.train_seed, 0.0),
        "val": (s.val_duration, s.val_seed, 0.0),
        "train_noisy": (s.train_duration, s.train_seed, s.noise_std),
        "val_noisy": (s.val_duration, s.val_seed, s.noise_std),
    }
    out: dict = {"summary": {}}
    for key, (duration, seed, noise) in jobs.items():
        ds = collect_dataset(duration, seed, noise_std=noise, progress=ctx.progress)
        write_dataset(folder / f"{key}.csv", ds)
        out[key] = f"{key}.csv"
        out["summary"][key] = {"rows": len(ds), "duration_s": ds.duration, "seed": seed, "noise_std": noise,
                               "nu_min": ds.nu.min(axis=0).tolist(), "nu_max": ds.nu.max(axis=0).tolist()}
        if noise == 0.0:
            fig = f"{key}_snapshot.png"
            plot_dataset(ds, folder / fig, t0=0.0, t1=min(120.0, ds.duration))
            out[f"figure_{key}"] = fig
    return out


def _data_report(ctx: RunContext, res: dict) -> str:
    from ..config import NU_MAX, NU_MIN

    rows = ["| dataset | rows | duration [s] | seed | noise sigma | u range [m/s] | v range [m/s] | r range [rad/s] |",
            "|---|---|---|---|---|---|---|---|"]
    for key, s in res["summary"].items():
        rng = " | ".join(f"{lo:.2f} .. {hi:.2f}" for lo, hi in zip(s["nu_min"], s["nu_max"]))
        rows.append(f"| {key} | {s['rows']} | {s['duration_s']:.1f} | {s['seed']} | {s['noise_std']} | {rng} |")
    lim = " | ".join(f"{lo:.2f} .. {hi:.2f}" for lo, hi in zip(NU_MIN, NU_MAX))
    rows.append(f"| thesis (Table 4.4 limits; 7641 / 1800 rows) | | 764.1 / 180.0 | | | {lim} |")
    figs = "".join(f"\n![{k}](stages/{ctx.stage_dir('data').name}/{res[k]})\n" for k in res if k.startswith("figure_"))
    return ("## Identification data (thesis 4.2, Figs. 4.3/4.4)\n\n" + "\n".join(rows) + "\n"
            + "\nThrusts and velocities over the first two minutes of each record; look for the mix of "
              "sinusoids, chirps, constant-thrust steps and breaks, and velocities reaching the Table 4.4 limits.\n"
            + figs)


# ---------------------------------------------------------------- fossen
def _fossen_run(ctx: RunContext, folder: Path) -> dict:
    from ..data.dataset import read_dataset
    from ..models.fossen import identify_fossen

    train = read_dataset(ctx.path("data", "train"))
    val = read_dataset(ctx.path("data", "val"))
    model, summary = identify_fossen(train, val, progress=ctx.progress)
    model.save(folder / "fossen")
    atomic_write_json(folder / "fossen.json", summary)
    return {"fossen": summary, "model_dir": "fossen"}


def _fossen_report(ctx: RunContext, res: dict) -> str:
    from ..models.fossen import format_fossen_tables

    return "## Fossen identification (thesis 4.3, Tables 4.2 and 4.3)\n\n" + format_fossen_tables(res["fossen"])


def base_stages() -> list[Stage]:
    return [
        Stage("data", "collect identification data from the built-in Heron", _data_run,
              settings=lambda ctx: vars(data_settings(ctx)) | {"version": __version__}, report=_data_report,
              weight=1.0),
        Stage("fossen", "identify the discrete Fossen model (eq. 3.1)", _fossen_run, requires=("data",),
              publish=lambda results, res: results.__setitem__("fossen", res["fossen"]),
              report=_fossen_report, weight=0.5),
    ]


# Later stages come from their own modules, each exposing `stages() -> list[Stage]`, in study order.
STAGE_MODULES = (
    "usv_nmpc.experiments.identification",  # neural training, Table 4.5, sweeps, latency study
    "usv_nmpc.experiments.velocity",  # Tables 4.6-4.8
    "usv_nmpc.experiments.position",  # Tables 4.9-4.11
)


def stages() -> list[Stage]:
    out = base_stages()
    for name in STAGE_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        if hasattr(mod, "stages"):
            out.extend(mod.stages())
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
    if ctx.quick:
        parts.append("> **Quick run** (`--quick`): short data, few epochs, H = 5 only. The numbers show that "
                     "the pipeline works end to end; they are not comparable with the thesis.\n")
    parts.append("Each table shows our value beside the thesis's (Chapter 4). Figures are under `stages/`.\n")
    for stage in all_stages:
        if stage.report and stage.name in results:
            parts.append(stage.report(ctx, results[stage.name]).rstrip() + "\n")
    return "\n".join(parts)


def reproduce(out: str | Path, *, quick: bool = False, options: dict | None = None,
              only: list[str] | None = None) -> dict:
    opts = dict(options or {})
    ctx = RunContext(out=Path(out), quick=quick, options=opts)
    ctx.out.mkdir(parents=True, exist_ok=True)
    all_stages = stages()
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
    t0 = time.perf_counter()
    results = run_stages(ctx, all_stages)
    doc = write_outputs(ctx, all_stages, results, wall_time_s=round(time.perf_counter() - t0, 1))
    if opts.get("prune", True) and not only:
        prune_stale(ctx)
    return doc


def write_outputs(ctx: RunContext, all_stages: list[Stage], results: dict, wall_time_s: float | None) -> dict:
    from .report_html import markdown_to_html

    doc = build_results(ctx, all_stages, results)
    doc["wall_time_s"] = wall_time_s
    doc["summary"] = [f"{s.title}: {s.summary(results[s.name])}" for s in all_stages
                      if s.summary and s.name in results]
    md = build_report(ctx, all_stages, results)
    atomic_write_json(ctx.out / "results.json", doc)
    atomic_write_text(ctx.out / "report.md", md)
    atomic_write_text(ctx.out / "report.html", markdown_to_html(md, ctx.out))
    return doc


def rebuild_report(out: str | Path) -> dict:
    """Rebuild results.json, report.md and report.html from finished stages; runs nothing."""
    import json

    out = Path(out)
    prev = out / "results.json"
    if not prev.is_file():
        raise FileNotFoundError(f"{out}: no results.json; run `usv-nmpc reproduce --out {out}` first")
    old = json.loads(prev.read_text())
    ctx = RunContext(out=out, quick=bool(old.get("quick")), options=dict(old.get("options") or {}))
    all_stages = stages()
    results = load_stages(ctx, all_stages)
    if not results:
        raise FileNotFoundError(f"{out}/stages: no finished stage matches the settings in results.json")
    return write_outputs(ctx, all_stages, results, wall_time_s=old.get("wall_time_s"))
