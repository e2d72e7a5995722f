"""Architecture sweeps (thesis Figs. 4.5-4.7): validation MSE over widths x layers per network and horizon."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ...config import HORIZONS
from .identification_figures import plot_sweep_heatmap
from ..jobs import run_jobs
from ..study_models import networks

SMALL_GRID = {"widths": (32, 64), "layers": (1, 2)}  # default sweep: holds the selected architectures
FULL_GRID = {"widths": (16, 32, 64, 128), "layers": (1, 2, 3)}  # thesis-like grid (Figs. 4.5-4.7)


def run_sweep(train, val, *, horizons: Sequence[int] = HORIZONS, widths: Sequence[int] = SMALL_GRID["widths"],
              layers: Sequence[int] = SMALL_GRID["layers"], models: Sequence[str] | None = None,
              epochs: Mapping[str, int] | int | None = None, seed: int = 0, workers: int | None = None,
              progress: bool = True, out_dir=None, engine=None, cache=None, networks=None) -> dict:
    """Validation MSE(H) over widths x layers for each model and horizon; heatmaps in out_dir.

    models: network names (default: every registered network). epochs: per model ({name: 100, ...})
    or one number; None = the model's default (thesis).
    Returns {"widths", "layers", "horizons", "epochs", "seed", "mse": {model: {"H": [[layers x widths]]}},
    "seconds": {...}, "figures": [file names in out_dir]}. engine, cache, networks: as jobs.run_jobs.
    """
    models = networks() if models is None else list(models)
    widths, layers, horizons = [int(w) for w in widths], [int(n) for n in layers], [int(h) for h in horizons]
    if not widths or not layers or not horizons or not models:
        raise ValueError("sweep needs at least one width, layer count, horizon and model")
    ep = epochs_map(epochs, models)
    jobs = sweep_jobs(train, val, horizons=horizons, widths=widths, layers=layers, models=models, epochs=ep,
                      seed=seed)
    res = run_jobs(jobs, workers=workers, progress=progress, desc="sweep", engine=engine, cache=cache,
                   networks=networks)
    mse = {m: {str(H): [[math.nan] * len(widths) for _ in layers] for H in horizons} for m in models}
    secs = {m: {str(H): [[math.nan] * len(widths) for _ in layers] for H in horizons} for m in models}
    for job, r in zip(jobs, res):
        i, j = layers.index(job["config"]["layers"]), widths.index(job["config"]["width"])
        mse[job["model"]][str(job["horizon"])][i][j] = float(r["mse"]["val"])
        secs[job["model"]][str(job["horizon"])][i][j] = float(r["fit_seconds"])
    out = {"widths": widths, "layers": layers, "horizons": horizons, "models": list(models),
           "epochs": {m: ep[m] for m in models}, "seed": int(seed), "mse": mse, "fit_seconds": secs, "figures": []}
    if out_dir is not None:
        out_dir = Path(out_dir)
        for H in horizons:
            out["figures"].append(plot_sweep_heatmap(out, H, out_dir / f"sweep_H{H}.png").name)
    return out


def sweep_jobs(train, val, *, horizons: Sequence[int], widths: Sequence[int], layers: Sequence[int],
               models: Sequence[str], epochs, seed: int = 0) -> list[dict]:
    """The sweep's training jobs, one per network, horizon, depth and width."""
    ep = epochs_map(epochs, models)
    jobs = []
    for m in models:
        for H in horizons:
            for L in layers:
                for W in widths:
                    cfg = {"layers": int(L), "width": int(W), "seed": int(seed)}
                    if ep[m] is not None:
                        cfg["epochs"] = ep[m]
                    jobs.append({"key": f"{m} H={H} {L}x{W}", "model": m, "horizon": int(H), "config": cfg,
                                 "train": train, "val": val, "eval": {"val": val}})
    return jobs


def epochs_map(epochs, models) -> dict[str, int | None]:
    if epochs is None or isinstance(epochs, (int, np.integer)):
        return {m: (None if epochs is None else max(1, int(epochs))) for m in models}
    return {m: (None if epochs.get(m) is None else max(1, int(epochs[m]))) for m in models}
