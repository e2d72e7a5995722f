"""The identification stages of the study (thesis 4.3-4.4), in study order.

- one stage per identified (non-network) model, named after it: fit on the training record;
- "neural": every registered network at each horizon, and noise-trained at the longest (4.5.3);
- "identification": Table 4.5 and Figs. 4.8-4.13 on the validation set;
- "sweep": width x depth sweeps (Figs. 4.5-4.7); "latency": MSE against actuation latency.
The models come from the registry (`study_models`); how the noise-trained networks are trained and
why is in docs/noise-training.md.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ...config import NOISE_STD, THESIS_ID_MSE
from ...models.neural import MIN_LR_STEP
from ...models.registry import label, predictor_class
from ...utils.io import atomic_write_json
from ..report.captions import figure_md
from ..evaluation import evaluate_horizon
from .identification_figures import horizon_figures, latency_order, plot_rmse_growth
from ..jobs import run_jobs
from .latency import LATENCIES, latency_jobs, latency_study
from ..study_models import (budget_epochs, identified_models, in_study_order, is_reference, load_identified,
                           load_networks, networks, selected_architectures, study_horizons, study_models,
                           thesis_epochs)
from .sweep import FULL_GRID, SMALL_GRID, run_sweep, sweep_jobs
from ..report.tables import format_mse_table, study_is_on_the_heron, without_thesis_columns

LR_SCHEDULE = f"compressed to the epochs, halving period >= {MIN_LR_STEP}"


def _scale(ctx, n: int) -> int:
    return max(1, int(round(n * float(ctx.options.get("epochs_scale", 1.0)))))


def _scaled(ctx, epochs: dict) -> dict:
    return {m: _scale(ctx, e) for m, e in epochs.items()}


def _rel(ctx, stage: str, name: str) -> str:
    return os.path.relpath(ctx.stage_dir(stage) / name, ctx.out)


def _and(names) -> str:
    labels = [label(n) for n in names]
    return labels[0] if len(labels) == 1 else ", ".join(labels[:-1]) + " and " + labels[-1]


# ---------------------------------------------------------------- identified (non-network) models
def _identified_stage(name: str):
    from ..pipeline import Stage
    from ..report.thesis_tables import identified_section

    section = identified_section(name)

    def run(ctx, folder: Path) -> dict:
        from ...data.dataset import read_dataset
        from ...models.truth import ModelUnavailable

        train, val = read_dataset(ctx.path("data", "train")), read_dataset(ctx.path("data", "val"))
        try:
            model = predictor_class(name)().fit(train, val, progress=ctx.progress)
        except ModelUnavailable as exc:
            if not is_reference(name):
                raise
            return {name: {"available": False, "note": str(exc)}}  # no model folder: its rows say so
        summary = dict(getattr(model, "summary", {}) or {})
        model.save(folder / name)
        atomic_write_json(folder / f"{name}.json", summary)
        return {name: summary, "model_dir": name}

    return Stage(name, f"identify the {label(name)} model", run, requires=("data",),
                 publish=lambda results, res: results.__setitem__(name, res[name]),
                 report=lambda ctx, res: f"## {section.heading}\n\n" + (
                     section.tables(res[name]) if study_is_on_the_heron(ctx)
                     else without_thesis_columns(section.tables(res[name]))),
                 summary=lambda res: section.summary(res[name]), weight=1.0)


# ---------------------------------------------------------------- neural
def neural_settings(ctx) -> dict:
    """What determines the trained networks (the cache key of the "neural" stage).

    Epochs per network from thesis_study.EPOCH_BUDGETS (about 850 core-seconds: ~7 min on 2
    workers); options["thesis_epochs"] trains the clean models at the thesis's epochs (4.4.2,
    ~20 min more); options["epochs_scale"] scales every count.
    """
    if ctx.quick:
        epochs = noisy_epochs = budget_epochs("neural_quick")
    else:
        epochs = ({m: thesis_epochs(m) for m in networks()} if ctx.options.get("thesis_epochs")
                  else budget_epochs("neural"))
        noisy_epochs = budget_epochs("neural_noisy")
    return {
        "quick": bool(ctx.quick),
        "horizons": study_horizons(ctx),
        "noisy_horizons": [max(study_horizons(ctx))],  # thesis 4.5.3: noisy experiments at H = 20 only
        "architectures": selected_architectures(),
        "epochs": _scaled(ctx, epochs),
        "noisy_epochs": _scaled(ctx, noisy_epochs),
        "lr_schedule": LR_SCHEDULE,
        "noise_std": NOISE_STD,
        "noisy_training": "input augmentation, clean targets, clean-validation checkpoint",  # 4.5.3
        "seed": int(ctx.options.get("seed", 0)),
    }


def model_key(model: str, horizon: int, noisy: bool = False) -> str:
    """Folder name of a trained network in the neural stage, e.g. "<model>_H20_noisy"."""
    return f"{model}_H{int(horizon)}" + ("_noisy" if noisy else "")


def _neural_jobs(ctx, folder: Path | None = None) -> list[dict]:
    """The neural stage's training jobs; with `folder`, each model is written to folder/<key>."""
    from ...data.dataset import read_dataset

    s = neural_settings(ctx)
    train, val = read_dataset(ctx.path("data", "train")), read_dataset(ctx.path("data", "val"))
    val_n = read_dataset(ctx.path("data", "val_noisy"))
    jobs = []
    for noisy in (False, True):
        for m in s["architectures"]:
            for H in (s["noisy_horizons"] if noisy else s["horizons"]):
                key = model_key(m, H, noisy)
                ep = (s["noisy_epochs"] if noisy else s["epochs"])[m]
                cfg = dict(s["architectures"][m], epochs=ep, seed=s["seed"])
                if noisy:
                    cfg["noise_std"] = s["noise_std"]  # augmented inputs, clean targets (docs/noise-training.md)
                ev = {"val": val, "val_noisy": val_n} if noisy else {"val": val}
                jobs.append({"key": key, "model": m, "horizon": H, "config": cfg, "train": train, "val": val,
                             "eval": ev, "save": True, "save_to": None if folder is None else str(folder / key)})
    return jobs


def _run_neural(ctx, folder: Path) -> dict:
    jobs = _neural_jobs(ctx, folder)
    res = run_jobs(jobs, workers=ctx.options.get("workers"), progress=ctx.progress, desc="neural models",
                   engine=ctx.engine, cache=ctx.job_cache("neural"), networks=ctx.network_cache())
    out: dict = {"models": {}, "noisy_models": {}, "training": {}}
    for job, r in zip(jobs, res):
        key = job["key"]
        out[key] = key  # ctx.path("neural", "<model>_H20") -> the model folder
        group = "noisy_models" if key.endswith("_noisy") else "models"
        out[group].setdefault(job["model"], {})[str(job["horizon"])] = key
        out["training"][key] = {"epochs": job["config"]["epochs"], "fit_seconds": round(r["fit_seconds"], 2),
                                "seconds_per_epoch": round(r.get("seconds_per_epoch", math.nan), 4),
                                "val_mse": r["mse"]}
    return out


def _summary_neural(result: dict) -> str:
    t = result.get("training", {})
    return f"{len(t)} networks, {sum(v['fit_seconds'] for v in t.values()):.0f} s of training in total"


# ---------------------------------------------------------------- identification (Table 4.5)
def identification_settings(ctx) -> dict:
    return {"quick": bool(ctx.quick), "horizons": study_horizons(ctx),
            "segment_seed": int(ctx.options.get("seed", 0)), "segment_duration": 15.0}


def _run_identification(ctx, folder: Path) -> dict:
    from ...data.dataset import read_dataset

    s = identification_settings(ctx)
    val = read_dataset(ctx.path("data", "val"))
    val_n = read_dataset(ctx.path("data", "val_noisy"))
    fixed = load_identified(ctx)
    nets, noisy = load_networks(ctx), load_networks(ctx, noisy=True)
    mse, figures, details = {}, [], {}
    for H in s["horizons"]:
        group = dict(fixed)
        group.update({m: hs[str(H)] for m, hs in nets.items() if str(H) in hs})
        ev = evaluate_horizon(group, val, H)
        mse[str(H)] = ev.mse
        details[str(H)] = ev.to_dict()
        figures += [p.name for p in horizon_figures(ev, val, folder, seed=s["segment_seed"])]
    noisy_clean, noisy_noisy = {}, {}
    for H in sorted({H for hs in noisy.values() for H in hs}, key=int):
        group = {m: hs[H] for m, hs in noisy.items() if H in hs}
        noisy_clean[H] = evaluate_horizon(group, val, int(H)).mse
        noisy_noisy[H] = evaluate_horizon(group, val_n, int(H)).mse
        # Compare with the clean models at the same horizon on the clean validation windows.
        both = {**fixed, **{m: nets[m][H] for m in nets if H in nets[m]},
                **{f"{m} (noise-trained)": g for m, g in group.items()}}
        ev = evaluate_horizon(both, val, int(H))
        figures.append(plot_rmse_growth(ev, folder / f"noisy_rmse_growth_H{H}.png",
                                        title=f"Clean vs noise-trained models, clean validation set, H = {H}").name)
    return {"identification_mse": mse, "noisy_models_clean_val_mse": noisy_clean,
            "noisy_models_noisy_val_mse": noisy_noisy, "windows": {H: d["windows"] for H, d in details.items()},
            "details": details, "figures": figures}


def _publish_identification(results: dict, result: dict) -> None:
    results["identification_mse"] = result["identification_mse"]
    results["noisy_models_clean_val_mse"] = result["noisy_models_clean_val_mse"]


def format_noisy_table(result: dict) -> list[str]:
    """The noise-trained networks' MSE(H) on the clean and noisy validation sets (thesis 4.5.3)."""
    lines = ["Noise-trained networks (thesis 4.5.3: velocity inputs of the training windows augmented with "
             f"sigma = {NOISE_STD} Gaussian noise, clean targets, checkpoint chosen on the clean validation "
             "set), MSE(H) on "
             "the clean and on the noisy validation set, "
             "beside the clean-trained network on the clean set. On the noisy set the targets carry the "
             f"noise too, so even a perfect model scores about 3 sigma^2 = {3 * NOISE_STD ** 2:.2f}.", "",
             "| Horizon | model | noise-trained, clean validation | noise-trained, noisy validation "
             "| clean-trained, clean validation |", "|---|---|---:|---:|---:|"]
    fmt = lambda v: "-" if v is None else f"{v:.6f}"  # noqa: E731
    for H, d in result["noisy_models_clean_val_mse"].items():
        for m in in_study_order(d):
            v = d[m]
            vn = result.get("noisy_models_noisy_val_mse", {}).get(H, {}).get(m)
            vc = result["identification_mse"].get(H, {}).get(m)
            lines.append(f"| H = {H} | {label(m)} | {fmt(v)} | {fmt(vn)} | {fmt(vc)} |")
    return lines + [""]


def _report_identification(ctx, result: dict) -> str:
    fixed = [m for m in identified_models() if any(m in d for d in result["identification_mse"].values())]
    rolled = f"; {_and(fixed)} rolled out recursively" if fixed else ""
    lines = ["## Identification (thesis 4.4.3, Table 4.5)", "",
             "Validation MSE(H), eq. (4.7), in physical units; all models on the same validation windows "
             f"({', '.join(f'H = {h}: {n}' for h, n in result['windows'].items())}){rolled}.",
             "", format_mse_table(result["identification_mse"],
                                  **({} if study_is_on_the_heron(ctx) else {"thesis": {}}))]
    if result.get("noisy_models_clean_val_mse"):
        lines += format_noisy_table(result)
    for f in result["figures"]:
        lines.append(figure_md(_rel(ctx, 'identification', f)))
    return "\n".join(lines) + "\n"


def _summary_identification(result: dict) -> str:
    H = max(result["identification_mse"], key=int)
    mse = result["identification_mse"][H]
    order = study_models()
    ours = ", ".join(f"{label(n)} {mse[n]:.2e}" for n in order if n in mse)
    ref = THESIS_ID_MSE.get(H)
    if not ref:
        return f"MSE(H={H}) {ours}"
    return f"MSE(H={H}) {ours} (thesis: {', '.join(f'{label(n)} {ref[n]:.2e}' for n in order if n in ref)})"


# ---------------------------------------------------------------- sweep (Figs. 4.5-4.7)
def sweep_settings(ctx) -> dict:
    """Grid, horizons and epochs of the sweeps (thesis_study.EPOCH_BUDGETS "sweep*").

    Default grid 2 x 2 (widths 32, 64 x layers 1, 2: it holds the selected architectures), 3
    horizons. options["full_sweep"]: the thesis-like 4 x 3 grid.
    """
    full = bool(ctx.options.get("full_sweep"))
    grid = FULL_GRID if full else SMALL_GRID
    if ctx.quick:
        epochs, horizons = budget_epochs("sweep_quick"), [5]
    else:
        epochs, horizons = budget_epochs("sweep_full" if full else "sweep"), study_horizons(ctx)
    return {"quick": bool(ctx.quick), "full_sweep": full, "widths": list(grid["widths"]),
            "layers": list(grid["layers"]),
            "horizons": horizons, "epochs": _scaled(ctx, epochs), "lr_schedule": LR_SCHEDULE,
            "seed": int(ctx.options.get("seed", 0))}


def _run_sweep(ctx, folder: Path) -> dict:
    from ...data.dataset import read_dataset

    s = sweep_settings(ctx)
    train, val = read_dataset(ctx.path("data", "train")), read_dataset(ctx.path("data", "val"))
    return run_sweep(train, val, horizons=s["horizons"], widths=s["widths"], layers=s["layers"],
                     models=list(s["epochs"]), epochs=s["epochs"], seed=s["seed"],
                     workers=ctx.options.get("workers"), progress=ctx.progress, out_dir=folder,
                     engine=ctx.engine, cache=ctx.job_cache("sweep"), networks=ctx.network_cache())


def _sweep_jobs(ctx) -> list[dict]:
    from ...data.dataset import read_dataset

    s = sweep_settings(ctx)
    train, val = read_dataset(ctx.path("data", "train")), read_dataset(ctx.path("data", "val"))
    return sweep_jobs(train, val, horizons=s["horizons"], widths=s["widths"], layers=s["layers"],
                      models=list(s["epochs"]), epochs=s["epochs"], seed=s["seed"])


def _publish_sweep(results: dict, result: dict) -> None:
    results["sweep_mse"] = {k: result[k] for k in ("widths", "layers", "horizons", "epochs", "mse")}


def _report_sweep(ctx, result: dict) -> str:
    lines = ["## Architecture sweeps (thesis Figs. 4.5-4.7)", "",
             f"Validation MSE over widths {result['widths']} x layers {result['layers']}, "
             f"epochs {result['epochs']} (fewer than the thesis's, so the values rank architectures "
             "rather than reproduce Table 4.5); red box: the selected architecture.", ""]
    lines += [figure_md(_rel(ctx, 'sweep', f)) for f in result["figures"]]
    return "\n".join(lines) + "\n"


def _summary_sweep(result: dict) -> str:
    parts = []
    for m in result["models"]:
        for H in map(str, result["horizons"]):
            g = np.asarray(result["mse"][m][H], float)
            if np.isfinite(g).any():
                i, j = np.unravel_index(np.nanargmin(g), g.shape)
                parts.append(f"{label(m)} H={H} best {result['layers'][i]}x{result['widths'][j]}")
    return "; ".join(parts)


# ---------------------------------------------------------------- latency study
def latency_settings(ctx) -> dict:
    """Latencies, data and epochs of the latency study, on the study's boat.

    Full: 4 latencies (0, 25, 50, 100 ms), thesis-size data (4.2), H = 20 (~3.5 min on 2 workers).
    Quick: 2 latencies (0, 50 ms), 120 s / 40 s of data, H = 5.
    """
    seed = int(ctx.options.get("seed", 0)) + 100  # excitation draws of their own, same for every latency
    if ctx.quick:
        out = {"quick": True, "latencies": [0.0, 0.05], "train_duration": 120.0, "val_duration": 40.0,
               "epochs": _scaled(ctx, budget_epochs("latency_quick")), "horizon": 5, "seed": seed,
               "lr_schedule": LR_SCHEDULE}
    else:
        out = {"quick": False, "latencies": list(LATENCIES), "train_duration": 764.1, "val_duration": 180.0,
               "epochs": _scaled(ctx, budget_epochs("latency")), "horizon": 20, "seed": seed,
               "lr_schedule": LR_SCHEDULE}
    spec, args = str(ctx.options.get("plant", "builtin")), dict(ctx.options.get("plant_args") or {})
    if spec != "builtin" or args:  # the built-in Heron's settings stay as they were (its cached stage with them)
        out["plant"] = {"spec": spec, "args": args}
    return out


def _latency_plant(s: dict) -> tuple[str, dict]:
    p = s.get("plant") or {}
    return p.get("spec", "builtin"), dict(p.get("args") or {})


def _run_latency(ctx, folder: Path) -> dict:
    s = latency_settings(ctx)
    spec, args = _latency_plant(s)
    if spec.startswith("ws://"):
        return {"skipped": f"not run on {spec}: the study collects data at every latency, which a real boat is not "
                           "made to do unasked (run it on a simulator)"}
    return latency_study(s["latencies"], s["train_duration"], s["val_duration"], s["epochs"], horizon=s["horizon"],
                         seed=s["seed"], models=list(s["epochs"]), workers=ctx.options.get("workers"),
                         progress=ctx.progress, out_dir=folder, engine=ctx.engine, cache=ctx.job_cache("latency"),
                         plant_spec=spec, plant_args=args, networks=ctx.network_cache())


def _latency_jobs(ctx) -> list[dict]:
    s = latency_settings(ctx)
    spec, args = _latency_plant(s)
    if spec.startswith("ws://"):
        return []
    return latency_jobs(s["latencies"], s["train_duration"], s["val_duration"], s["epochs"], horizon=s["horizon"],
                        seed=s["seed"], models=list(s["epochs"]), plant_spec=spec, plant_args=args)[0]


def _publish_latency(results: dict, result: dict) -> None:
    if result.get("skipped"):
        results["latency_mse"] = {"skipped": result["skipped"]}
        return
    results["latency_mse"] = {k: result[k] for k in ("latencies_ms", "horizon", "mse")}


def _report_latency(ctx, result: dict) -> str:
    if result.get("skipped"):
        return f"## Prediction error against actuation latency (not in the thesis)\n\n{result['skipped']}.\n"
    names = latency_order(result["mse"])
    lines = ["## Prediction error against actuation latency (not in the thesis)", "",
             *([] if study_is_on_the_heron(ctx) else [
                 f"Run on the study's boat; the latency applied by {result.get('latency_applied', 'its own setting')}.",
                 ""]),
             f"Validation MSE at H = {result['horizon']}; each latency has its own data "
             f"({result['train_duration']:g} s training, {result['val_duration']:g} s validation) and models "
             f"(network epochs {result['epochs']}).", "",
             "| latency [ms] | " + " | ".join(label(n) for n in names) + " |",
             "|---:|" + "---:|" * len(names)]
    for i, L in enumerate(result["latencies_ms"]):
        lines.append(f"| {L:g} | " + " | ".join(f"{result['mse'][n][i]:.6f}" for n in names) + " |")
    if result.get("figure"):
        lines += ["", figure_md(_rel(ctx, 'latency', result['figure']))]
    return "\n".join(lines) + "\n"


def _summary_latency(result: dict) -> str:
    if result.get("skipped"):
        return result["skipped"]
    return "; ".join(f"{label(n)} " + " / ".join(f"{v:.1e}" for v in result["mse"][n])
                     for n in latency_order(result["mse"])) + \
        f" at {' / '.join(f'{L:g}' for L in result['latencies_ms'])} ms"


# ---------------------------------------------------------------- the stages
def stages() -> list:
    """The identification stages, in order (after the "data" stage)."""
    from ..pipeline import Stage

    fixed = identified_models()
    return [
        *[_identified_stage(m) for m in fixed],
        Stage("neural", f"Train the selected {_and(networks())} models (clean and noise-trained)", _run_neural,
              settings=neural_settings, requires=("data",), summary=_summary_neural, weight=300.0,
              jobs=_neural_jobs),
        Stage("identification", "Evaluate the models (Table 4.5, Figs. 4.8-4.13)", _run_identification,
              settings=identification_settings, requires=("data", *fixed, "neural"),
              publish=_publish_identification, report=_report_identification, summary=_summary_identification,
              weight=10.0),
        Stage("sweep", "Architecture sweeps (Figs. 4.5-4.7)", _run_sweep, settings=sweep_settings,
              requires=("data",), publish=_publish_sweep, report=_report_sweep, summary=_summary_sweep, weight=350.0,
              jobs=_sweep_jobs),
        Stage("latency", "Prediction error against actuation latency", _run_latency, settings=latency_settings,
              publish=_publish_latency, report=_report_latency, summary=_summary_latency, weight=200.0,
              jobs=_latency_jobs),
    ]
