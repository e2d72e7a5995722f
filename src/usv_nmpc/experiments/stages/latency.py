"""Validation MSE at one horizon against the plant's actuation latency (not a thesis figure;
heron.md explains why the latency matters): each latency gets its own data and models.

Run on the study's boat: the latency is the plant's own setting where it has one (the built-in
Heron switches the delayed command inside its integrator), else the generic wrapper of
plant/wrappers.py (a latency that is not whole steps: the time-weighted mean of the two commands
sharing a step)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

from ...models.registry import model_info, predictor_class
from ..evaluation import evaluate_horizon
from .identification_figures import plot_latency
from ..jobs import run_jobs
from ..study_models import identified_models, is_reference, networks
from .sweep import epochs_map

LATENCIES = (0.0, 0.025, 0.05, 0.1)  # [s] actuation latencies of the latency study


def latency_study(latencies: Sequence[float] = LATENCIES, train_duration: float = 764.1, val_duration: float = 180.0,
                  epochs: Mapping[str, int] | int | None = None, *, horizon: int = 20, seed: int = 0,
                  val_seed: int | None = None, models: Sequence[str] | None = None, workers: int | None = None,
                  progress: bool = True, out_dir=None, engine=None, cache=None, plant_spec: str = "builtin",
                  plant_args=None, networks=None) -> dict:
    """Validation MSE(H) of the identified models and the selected networks against the actuation latency [s].

    Every latency gets its own training and validation data (same excitation seeds for all
    latencies, so only the plant differs) and its own identification and training.
    Returns {"latencies_ms", "horizon", "mse": {model: [per latency]}, "figure"}. engine, cache, networks:
    as jobs.run_jobs. plant_spec, plant_args: the boat (the built-in Heron by default).
    """
    models = networks() if models is None else list(models)
    val_seed = seed + 1 if val_seed is None else int(val_seed)
    ep = epochs_map(epochs, models)
    jobs, fixed_mse = latency_jobs(latencies, train_duration, val_duration, ep, horizon=horizon, seed=seed,
                                   val_seed=val_seed, models=models, plant_spec=plant_spec, plant_args=plant_args)
    lats = [float(x) for x in latencies]
    res = run_jobs(jobs, workers=workers, progress=progress, desc="latency study", engine=engine, cache=cache,
                   networks=networks)
    mse = dict(fixed_mse)
    for m in models:
        mse[m] = [float(r["mse"]["val"]) for j, r in zip(jobs, res) if j["model"] == m]
    out = {"latencies_ms": [1000 * L for L in lats], "horizon": int(horizon), "mse": mse,
           "epochs": {m: ep[m] for m in models}, "train_duration": float(train_duration),
           "val_duration": float(val_duration), "seed": int(seed), "val_seed": val_seed,
           "latency_applied": latency_applied(jobs[0]["train"] if jobs else None)}
    if out_dir is not None:
        out["figure"] = plot_latency(out, Path(out_dir) / "latency.png").name
    return out


def latency_jobs(latencies: Sequence[float], train_duration: float, val_duration: float, epochs, *, horizon: int,
                 seed: int, val_seed: int | None = None, models: Sequence[str] | None = None,
                 plant_spec: str = "builtin", plant_args=None) -> tuple[list[dict], dict[str, list[float]]]:
    """The latency study's training jobs, and the identified models' MSE per latency (fitted here:
    each latency's data is collected here, once, on the plant of plant_spec)."""
    from ...data.collect import collect_dataset

    models = networks() if models is None else list(models)
    val_seed = seed + 1 if val_seed is None else int(val_seed)
    lats = [float(x) for x in latencies]
    if not lats or any(not math.isfinite(x) or x < 0 for x in lats):
        raise ValueError(f"latencies must be finite and >= 0 s, got {latencies}")
    ep = epochs_map(epochs, models)
    fixed = [m for m in identified_models() if not is_reference(m)]  # a reference's MSE is ~0 at every latency
    fixed_mse, jobs = {m: [] for m in fixed}, []
    for L in lats:
        kw = {"latency": L}
        if plant_spec == "builtin" and not plant_args:  # the built-in Heron, as it always was
            train = collect_dataset(train_duration, seed, plant_kwargs=kw, progress=False)
            val = collect_dataset(val_duration, val_seed, plant_kwargs=kw, progress=False)
        else:  # the study's boat: its own latency setting, or the wrapper's
            train = collect_dataset(train_duration, seed, plant=plant_spec, plant_args=plant_args, plant_kwargs=kw,
                                    progress=False)
            val = collect_dataset(val_duration, val_seed, plant=plant_spec, plant_args=plant_args, plant_kwargs=kw,
                                  progress=False)
        for m in fixed:
            model = predictor_class(m)().fit(train, val, progress=False)
            fixed_mse[m].append(evaluate_horizon({m: model}, val, horizon).mse[m])
        for m in models:
            cfg = dict(model_info(m).architecture, seed=int(seed))
            if ep[m] is not None:
                cfg["epochs"] = ep[m]
            jobs.append({"key": f"{m} latency={1000 * L:g} ms", "model": m, "horizon": int(horizon), "config": cfg,
                         "train": train, "val": val, "eval": {"val": val}})
    return jobs, fixed_mse


def latency_applied(ds) -> str:
    """How a latency record's plant was delayed: by its own setting or by the generic wrapper."""
    wraps = ((getattr(ds, "meta", None) or {}).get("plant") or {}).get("wrappers") or []
    if any(w.get("wrapper") == "ActuationLatency" for w in wraps):
        return ("the generic wrapper (plant/wrappers.py: whole steps of delay; a fraction of a step as the "
                "time-weighted mean of the two commands sharing it)")
    return "the plant's own latency setting"
