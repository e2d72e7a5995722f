"""Identification results of thesis 4.4: evaluation, figures, architecture sweeps, latency study.

- `evaluate_horizon` / `evaluate_models`: MSE(H) of eq. (4.7) in physical units on the
  validation set, every model on the SAME windows (built with the longest histories any of the
  models needs; each model gets its own history sliced from the end), plus the per-step RMSE of
  each state (the growth curves of Figs. 4.8/4.10/4.12). The Fossen model is rolled out
  recursively by its own `predict`.
- `plot_rmse_growth`, `plot_example_segment`: Figs. 4.8-4.13.
- `run_sweep`, `plot_sweep_heatmap`: the width x depth sweeps of Figs. 4.5-4.7, trained in
  parallel worker processes (spawn, one torch thread each, every job seeded).
- `latency_study`: validation MSE at H = 20 of the three models against the plant's actuation
  latency (not a thesis figure; heron.md explains why the latency matters).
- `stages()`: the pipeline stages "neural", "identification", "sweep" and "latency".

Noise-trained models (thesis 4.5.3): the thesis retrains the selected networks on training
data "augmented with the same type of noise" (zero-mean Gaussian, sigma = 0.1, on the measured
velocities). We collect that training set from the plant with measurement noise, with the same
seed as the clean one (so the excitation is identical and only the measurements differ), and
select the checkpoint on a validation set measured with the same noise: a deployed boat has
only noisy measurements to select with. Their MSE is reported on the clean validation set (and
on the noisy one). The thesis only uses them at H = 20 (4.5.3), so they are trained only for
the longest horizon of the run.
"""
from __future__ import annotations

import importlib
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..config import HORIZONS, NU_NAMES, THESIS_ID_MSE, TS
from ..data.windows import Windows, make_windows
from ..models.base import Predictor, load_predictor, predictor_class
from ..models.metrics import horizon_mse

# Thesis 4.4.3: the architectures selected from the sweeps for the control experiments.
SELECTED = {
    "msmlp": {"layers": 2, "width": 64},  # 2 hidden layers of 64
    "seq2seq": {"layers": 1, "width": 32},  # 1 encoder + 1 decoder LSTM layer, hidden size 32
}
NEURAL_MODELS = ("msmlp", "seq2seq")
MODEL_ORDER = ("seq2seq", "msmlp", "fossen")  # column order of Table 4.5
LABELS = {"fossen": "Fossen", "msmlp": "MS-MLP", "seq2seq": "Seq2Seq LSTM"}
COLORS = {"fossen": "tab:red", "msmlp": "tab:blue", "seq2seq": "tab:green"}
NOISE_STD = 0.1  # thesis 4.5.3: zero-mean Gaussian velocity noise, sigma = 0.1
THESIS_EPOCHS = {"msmlp": 1000, "seq2seq": 2000}  # thesis 4.4.2
SMALL_GRID = {"widths": (16, 64), "layers": (1, 2)}  # default sweep: corners of the thesis grid
FULL_GRID = {"widths": (16, 32, 64, 128), "layers": (1, 2, 3)}  # thesis-like grid (Figs. 4.5-4.7)
LATENCIES = (0.0, 0.025, 0.05, 0.1)  # [s] actuation latencies of the latency study
_MODEL_MODULES = {"fossen": "usv_nmpc.models.fossen", "msmlp": "usv_nmpc.models.msmlp",
                  "seq2seq": "usv_nmpc.models.seq2seq"}


def model_class(name: str) -> type[Predictor]:
    """The registered Predictor class `name`, importing the module that ships it if needed."""
    mod = _MODEL_MODULES.get(name)
    if mod is not None:
        importlib.import_module(mod)
    return predictor_class(name)


def import_models() -> None:
    """Register every shipped model (load_predictor needs the class of a saved folder)."""
    for mod in _MODEL_MODULES.values():
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


def label(name: str) -> str:
    base, _, rest = name.partition(" ")
    return (LABELS.get(base, base) + (" " + rest if rest else "")).strip()


# --------------------------------------------------------------------------------------------
# evaluation (thesis 4.4.3)


@dataclass
class HorizonEvaluation:
    """All models at one horizon, on one set of windows."""

    horizon: int
    windows: Windows  # built with the longest histories among the models
    predictions: dict[str, np.ndarray]  # name -> (N, H, 3) physical units
    mse: dict[str, float]  # name -> MSE(H), eq. (4.7)
    rmse_per_step: dict[str, np.ndarray]  # name -> (H, 3) RMSE of u, v, r at step j = 1..H
    vel_history: int = 1
    thrust_history: int = 0

    @property
    def n_windows(self) -> int:
        return len(self.windows)

    def to_dict(self) -> dict:
        return {"horizon": self.horizon, "windows": self.n_windows, "mse": dict(self.mse),
                "vel_history": self.vel_history, "thrust_history": self.thrust_history,
                "rmse_per_step": {n: {s: r[:, i].tolist() for i, s in enumerate(NU_NAMES)}
                                  for n, r in self.rmse_per_step.items()}}


def common_windows(models: Mapping[str, Predictor], ds, horizon: int) -> Windows:
    """Windows of `ds` that every model can be evaluated on (longest velocity and thrust history)."""
    if not models:
        raise ValueError("no models to evaluate")
    hv = max(int(m.vel_history) for m in models.values())
    hu = max(int(m.thrust_history) for m in models.values())
    try:
        return make_windows(ds.nu, ds.tau, hv, hu, int(horizon))
    except ValueError as exc:
        where = f"{ds.path}: " if getattr(ds, "path", None) else ""
        raise ValueError(f"{where}validation data too short for H = {horizon}: {exc}") from None


def model_inputs(model: Predictor, w: Windows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's own history lengths, sliced from the end of the common windows."""
    hv, hu = int(model.vel_history), int(model.thrust_history)
    if hv > w.nu_hist.shape[1] or hu > w.tau_hist.shape[1]:
        raise ValueError(f"{model.name} needs histories ({hv}, {hu}) but the windows hold "
                         f"({w.nu_hist.shape[1]}, {w.tau_hist.shape[1]})")
    nu_hist = w.nu_hist[:, w.nu_hist.shape[1] - hv:]
    tau_hist = w.tau_hist[:, w.tau_hist.shape[1] - hu:]
    return nu_hist, tau_hist, w.tau_future


def predict_windows(model: Predictor, w: Windows, name: str | None = None, batch: int = 4096) -> np.ndarray:
    """(N, H, 3) predictions of `model` on the windows, in batches; checks shape and finiteness."""
    name = name or model.name
    nu_hist, tau_hist, tau_future = model_inputs(model, w)
    out = []
    for s in range(0, len(w), batch):
        out.append(np.asarray(model.predict(nu_hist[s:s + batch], tau_hist[s:s + batch], tau_future[s:s + batch]),
                              dtype=float))
    pred = np.concatenate(out, axis=0) if out else np.zeros(w.target.shape)
    if pred.shape != w.target.shape:
        raise ValueError(f"model '{name}' predicted shape {pred.shape}, expected {w.target.shape}")
    if not np.all(np.isfinite(pred)):
        raise ValueError(f"model '{name}' predicted non-finite velocities on the validation windows")
    return pred


def evaluate_horizon(models: Mapping[str, Predictor], val, horizon: int) -> HorizonEvaluation:
    """MSE(H) (eq. 4.7) and per-step RMSE of every model on the same validation windows."""
    horizon = int(horizon)
    for name, m in models.items():
        if m.trained_horizon is not None and int(m.trained_horizon) != horizon:
            raise ValueError(f"model '{name}' was trained for H = {m.trained_horizon}, cannot evaluate at H = {horizon}")
    w = common_windows(models, val, horizon)
    preds, mse, rmse = {}, {}, {}
    for name, m in models.items():
        p = predict_windows(m, w, name)
        preds[name] = p
        mse[name] = horizon_mse(p, w.target)
        rmse[name] = np.sqrt(np.mean((p - w.target) ** 2, axis=0))  # (H, 3)
    return HorizonEvaluation(horizon, w, preds, mse, rmse, w.nu_hist.shape[1], w.tau_hist.shape[1])


def evaluate_models(models: Mapping[str, Predictor], val, horizons: Iterable[int]) -> dict[str, dict[str, float]]:
    """{"H": {name: MSE(H)}} on the validation set; a model trained for a fixed horizon appears
    only at that horizon, a one-step model (Fossen) at every horizon."""
    out: dict[str, dict[str, float]] = {}
    for H in horizons:
        group = {n: m for n, m in models.items() if m.trained_horizon is None or int(m.trained_horizon) == int(H)}
        if group:
            out[str(int(H))] = evaluate_horizon(group, val, int(H)).mse
    return out


# --------------------------------------------------------------------------------------------
# figures


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _color(name: str, i: int) -> str:
    base = name.split(" ")[0]
    return COLORS.get(base, f"C{i + 3}")


_STATE_LABELS = ("surge u [m/s]", "sway v [m/s]", "yaw rate r [rad/s]")


def plot_rmse_growth(ev: HorizonEvaluation, path, title: str | None = None) -> Path:
    """Figs. 4.8/4.10/4.12: RMSE of u, v, r against the step ahead j = 1..H, one line per model."""
    plt = _plt()
    H = ev.horizon
    steps = np.arange(1, H + 1)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), constrained_layout=True)
    for i, ax in enumerate(axes):
        for k, (name, r) in enumerate(ev.rmse_per_step.items()):
            ax.plot(steps * TS, r[:, i], marker="o", ms=3, lw=1.6, color=_color(name, k),
                    label=f"{label(name)} (MSE {ev.mse[name]:.2e})")
        ax.set_title(_STATE_LABELS[i].split(" [")[0])
        ax.set_xlabel("prediction time ahead [s]")
        ax.set_ylabel("RMSE " + _STATE_LABELS[i].split(" ", 1)[1])
        ax.set_xlim(0, H * TS * 1.02)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    fig.suptitle(title or f"Horizon-wise RMSE growth on the validation set, H = {H} ({H * TS:.1f} s), "
                 f"{ev.n_windows} windows")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def segment_anchors(ev: HorizonEvaluation, seed: int = 0, duration: float = 15.0,
                    spacing: int | None = None) -> tuple[int, int, np.ndarray]:
    """A seeded random stretch of the validation record and the anchors predicted from in it.

    Returns (first row, last row, window indices). Anchors are every `spacing` rows (default
    max(H, 10): back-to-back predictions for long horizons, one per second for short ones).
    """
    H = ev.horizon
    anchors = ev.windows.anchor
    n = max(int(round(duration / TS)), H + 1)
    spacing = int(spacing or max(H, 10))
    last_start = int(anchors[-1]) - (n - H)  # the stretch's last prediction must end inside it
    lo = int(anchors[0])
    rng = np.random.default_rng(seed)
    start = int(rng.integers(lo, max(lo, last_start) + 1))
    ks = np.arange(start, min(start + n - H, int(anchors[-1])) + 1, spacing)
    idx = np.searchsorted(anchors, ks)
    idx = idx[(idx < len(anchors)) & (anchors[np.minimum(idx, len(anchors) - 1)] == ks)]
    return start, start + n, idx


def plot_example_segment(ev: HorizonEvaluation, val, path, *, seed: int = 0, duration: float = 15.0,
                         spacing: int | None = None, title: str | None = None) -> Path:
    """Figs. 4.9/4.11/4.13: measured u, v, r over a random validation stretch and the models'
    H-step predictions from several anchors (each drawn from the measured nu_k at its anchor)."""
    plt = _plt()
    start, stop, idx = segment_anchors(ev, seed, duration, spacing)
    stop = min(stop, len(val.nu))
    t = np.asarray(val.t, float)
    H = ev.horizon
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True, constrained_layout=True)
    for i, ax in enumerate(axes):
        ax.plot(t[start:stop], val.nu[start:stop, i], color="black", lw=2.2, alpha=0.75,
                label="measured" if i == 0 else None)
        for k, (name, p) in enumerate(ev.predictions.items()):
            c = _color(name, k)
            for j, w in enumerate(idx):
                a = int(ev.windows.anchor[w])
                tt = t[a:a + H + 1]
                yy = np.concatenate([[val.nu[a, i]], p[w, :, i]])
                ax.plot(tt, yy, color=c, lw=1.4, label=label(name) if (i == 0 and j == 0) else None)
        for w in idx:
            a = int(ev.windows.anchor[w])
            ax.plot(t[a], val.nu[a, i], "o", ms=3.5, color="black", zorder=5)
        ax.set_ylabel(_STATE_LABELS[i])
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(fontsize=8, ncol=4, loc="upper left")
    fig.suptitle(title or f"Validation segment: measured vs {H}-step predictions (H = {H}, {H * TS:.1f} s) "
                 f"from the marked anchors")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def horizon_figures(ev: HorizonEvaluation, val, out_dir, *, seed: int = 0, prefix: str = "") -> list[Path]:
    out_dir = Path(out_dir)
    return [plot_rmse_growth(ev, out_dir / f"{prefix}rmse_growth_H{ev.horizon}.png"),
            plot_example_segment(ev, val, out_dir / f"{prefix}segment_H{ev.horizon}.png", seed=seed)]


# --------------------------------------------------------------------------------------------
# training jobs, run in worker processes


def _init_worker() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set in this process
        pass


def _as_dataset(obj):
    if obj is None or hasattr(obj, "nu"):
        return obj
    from ..data.dataset import read_dataset

    return read_dataset(obj)


def schedule_for(name: str, epochs: int | None) -> dict:
    """{"epochs", "lr_step_epochs"} with the model's learning-rate schedule compressed to `epochs`.

    The thesis set-up halves the step every 100 (MS-MLP) / 200 (Seq2Seq) of 1000 / 2000 epochs;
    a shorter run keeps the same number of halvings, so it still ends at a small step.
    """
    defaults = model_class(name).config_cls()
    if epochs is None:
        return {}
    epochs = max(1, int(epochs))
    step = max(1, int(round(defaults.lr_step_epochs * epochs / defaults.epochs)))
    return {"epochs": epochs, "lr_step_epochs": step}


def train_model(name: str, train, val, horizon: int, *, progress: bool = False, scale_schedule: bool = True,
                **config) -> Predictor:
    """A fresh `name` network for `horizon` with the given config overrides, fitted on train (val
    selects the checkpoint). With `scale_schedule`, an `epochs` override without `lr_step_epochs`
    compresses the learning-rate schedule to it (`schedule_for`)."""
    if scale_schedule and config.get("epochs") is not None and "lr_step_epochs" not in config:
        config = {**config, **schedule_for(name, config["epochs"])}
    model = model_class(name)(horizon=int(horizon), **config)
    model.fit(train, val, progress=progress)
    return model


def _train_job(job: dict) -> dict:
    """One network: fit, evaluate MSE(H) on each dataset in job["eval"], optionally save it."""
    t0 = time.perf_counter()
    train, val = _as_dataset(job["train"]), _as_dataset(job.get("val"))
    cfg = dict(job.get("config", {}))
    cfg.setdefault("torch_threads", 1)
    model = train_model(job["model"], train, val, job["horizon"], progress=job.get("progress", False), **cfg)
    fit_s = time.perf_counter() - t0
    out = {"key": job.get("key"), "model": job["model"], "horizon": int(job["horizon"]), "config": cfg,
           "fit_seconds": fit_s, "mse": {}}
    epochs = int(cfg.get("epochs") or getattr(getattr(model, "config", None), "epochs", 0) or 0)
    if epochs:
        out["seconds_per_epoch"] = fit_s / epochs
    for tag, ds in (job.get("eval") or {}).items():
        ev = evaluate_horizon({job["model"]: model}, _as_dataset(ds), job["horizon"])
        out["mse"][tag] = ev.mse[job["model"]]
        out.setdefault("rmse_per_step", {})[tag] = ev.rmse_per_step[job["model"]].tolist()
    if job.get("save_to"):
        model.save(job["save_to"])
        out["saved"] = str(job["save_to"])
    return out


def default_workers(n_jobs: int) -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, n_jobs))


def run_jobs(jobs: Sequence[dict], *, workers: int | None = None, progress: bool = True,
             desc: str = "training") -> list[dict]:
    """Run training jobs (in the given order of results) over `workers` spawned processes.

    workers=1 runs in this process (no start-up cost); jobs are submitted longest first
    (job["cost"]) so the pool finishes together. A failing job raises with its key.
    """
    from tqdm.auto import tqdm

    jobs = list(jobs)
    if not jobs:
        return []
    workers = default_workers(len(jobs)) if workers is None else max(1, min(int(workers), len(jobs)))
    order = sorted(range(len(jobs)), key=lambda i: -float(jobs[i].get("cost", 1.0)))
    results: list[dict | None] = [None] * len(jobs)
    bar = tqdm(total=len(jobs), desc=desc, unit="job", disable=None if progress else True, smoothing=0.0)
    try:
        if workers == 1:
            import torch

            before = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                for i in order:
                    results[i] = _run_one(jobs[i])
                    bar.set_postfix_str(str(jobs[i].get("key", "")), refresh=False)
                    bar.update(1)
            finally:
                torch.set_num_threads(before)
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool:
                futures = {pool.submit(_train_job, jobs[i]): i for i in order}
                try:
                    for fut in as_completed(futures):
                        i = futures[fut]
                        try:
                            results[i] = fut.result()
                        except Exception as exc:
                            raise RuntimeError(f"training job {jobs[i].get('key', i)} failed: {exc}") from exc
                        bar.set_postfix_str(str(jobs[i].get("key", "")), refresh=False)
                        bar.update(1)
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
    finally:
        bar.close()
    return results  # type: ignore[return-value]


def _run_one(job: dict) -> dict:
    try:
        return _train_job(job)
    except Exception as exc:
        raise RuntimeError(f"training job {job.get('key', '')} failed: {exc}") from exc


# --------------------------------------------------------------------------------------------
# architecture sweeps (Figs. 4.5-4.7)


def run_sweep(train, val, *, horizons: Sequence[int] = HORIZONS, widths: Sequence[int] = SMALL_GRID["widths"],
              layers: Sequence[int] = SMALL_GRID["layers"], models: Sequence[str] = NEURAL_MODELS,
              epochs: Mapping[str, int] | int | None = None, seed: int = 0, workers: int | None = None,
              progress: bool = True, out_dir=None) -> dict:
    """Validation MSE(H) over widths x layers for each model and horizon; heatmaps in out_dir.

    epochs: per model ({"msmlp": 100, ...}) or one number; None = the model's default (thesis).
    Returns {"widths", "layers", "horizons", "epochs", "seed", "mse": {model: {"H": [[layers x widths]]}},
    "seconds": {...}, "figures": [file names in out_dir]}.
    """
    widths, layers, horizons = [int(w) for w in widths], [int(n) for n in layers], [int(h) for h in horizons]
    if not widths or not layers or not horizons or not models:
        raise ValueError("sweep needs at least one width, layer count, horizon and model")
    ep = _epochs_map(epochs, models)
    jobs = []
    for m in models:
        for H in horizons:
            for L in layers:
                for W in widths:
                    cfg = {"layers": L, "width": W, "seed": int(seed)}
                    if ep[m] is not None:
                        cfg["epochs"] = ep[m]
                    jobs.append({"key": f"{m} H={H} {L}x{W}", "model": m, "horizon": H, "config": cfg,
                                 "train": train, "val": val, "eval": {"val": val},
                                 "cost": (ep[m] or THESIS_EPOCHS.get(m, 1)) * H * L * W * (3 if m == "seq2seq" else 1)})
    res = run_jobs(jobs, workers=workers, progress=progress, desc="sweep")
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


def _epochs_map(epochs, models) -> dict[str, int | None]:
    if epochs is None or isinstance(epochs, (int, np.integer)):
        return {m: (None if epochs is None else max(1, int(epochs))) for m in models}
    return {m: (None if epochs.get(m) is None else max(1, int(epochs[m]))) for m in models}


def plot_sweep_heatmap(sweep: dict, horizon: int, path, selected: Mapping[str, dict] = SELECTED) -> Path:
    """One figure per horizon: a heatmap per model (rows layers, columns widths), log colour
    scale shared by both panels, value in each cell, the selected architecture outlined."""
    plt = _plt()
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle

    H = str(int(horizon))
    widths, layers, models = sweep["widths"], sweep["layers"], sweep["models"]
    grids = {m: np.asarray(sweep["mse"][m][H], float) for m in models}
    vals = np.concatenate([g[np.isfinite(g) & (g > 0)] for g in grids.values()])
    lo, hi = (vals.min(), vals.max()) if vals.size else (1e-4, 1e-2)
    if hi <= lo:
        lo, hi = lo / 1.5, hi * 1.5
    norm = LogNorm(vmin=lo, vmax=hi)
    fig, axes = plt.subplots(1, len(models), figsize=(1.2 + 1.5 * len(widths) * len(models), 1.6 + 0.9 * len(layers)),
                             constrained_layout=True, squeeze=False)
    im = None
    for ax, m in zip(axes[0], models):
        g = np.ma.masked_invalid(grids[m])
        im = ax.imshow(g, norm=norm, cmap="viridis_r", aspect="auto", origin="lower")
        for i in range(len(layers)):
            for j in range(len(widths)):
                v = grids[m][i, j]
                txt = "failed" if not np.isfinite(v) else f"{v:.2e}"
                dark = np.isfinite(v) and v > 0 and norm(v) > 0.55
                ax.text(j, i, txt, ha="center", va="center", fontsize=9, color="white" if dark else "black")
        sel = selected.get(m)
        if sel and sel["layers"] in layers and sel["width"] in widths:
            i, j = layers.index(sel["layers"]), widths.index(sel["width"])
            ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=3))
        ax.set_xticks(range(len(widths)), [str(w) for w in widths])
        ax.set_yticks(range(len(layers)), [str(n) for n in layers])
        ax.set_xlabel("hidden width")
        ax.set_ylabel("layers")
        ep = sweep.get("epochs", {}).get(m)
        ax.set_title(f"{label(m)}" + (f" ({ep} epochs)" if ep else ""))
    cb = fig.colorbar(im, ax=axes[0].tolist(), shrink=0.9)
    cb.set_label("validation MSE (physical units)")
    fig.suptitle(f"Validation MSE, H = {H} ({int(H) * TS:.1f} s); red box: selected architecture")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# latency study


def latency_study(latencies: Sequence[float] = LATENCIES, train_duration: float = 764.1, val_duration: float = 180.0,
                  epochs: Mapping[str, int] | int | None = None, *, horizon: int = 20, seed: int = 0,
                  val_seed: int | None = None, models: Sequence[str] = NEURAL_MODELS, workers: int | None = None,
                  progress: bool = True, out_dir=None) -> dict:
    """Validation MSE(H) of Fossen and the selected networks against the actuation latency [s].

    Every latency gets its own training and validation data (same excitation seeds for all
    latencies, so only the plant differs) and its own identification and training.
    Returns {"latencies_ms", "horizon", "mse": {model: [per latency]}, "figure"}.
    """
    from ..data.collect import collect_dataset
    from ..models.fossen import identify_fossen

    val_seed = seed + 1 if val_seed is None else int(val_seed)
    lats = [float(x) for x in latencies]
    if not lats or any(not math.isfinite(x) or x < 0 for x in lats):
        raise ValueError(f"latencies must be finite and >= 0 s, got {latencies}")
    ep = _epochs_map(epochs, models)
    data, fossen_mse, jobs = {}, [], []
    for L in lats:
        kw = {"latency": L}
        train = collect_dataset(train_duration, seed, plant_kwargs=kw, progress=False)
        val = collect_dataset(val_duration, val_seed, plant_kwargs=kw, progress=False)
        data[L] = (train, val)
        fossen, _ = identify_fossen(train, val, progress=False)
        fossen_mse.append(evaluate_horizon({"fossen": fossen}, val, horizon).mse["fossen"])
        for m in models:
            cfg = dict(SELECTED[m], seed=int(seed))
            if ep[m] is not None:
                cfg["epochs"] = ep[m]
            jobs.append({"key": f"{m} latency={1000 * L:g} ms", "model": m, "horizon": int(horizon), "config": cfg,
                         "train": train, "val": val, "eval": {"val": val},
                         "cost": (ep[m] or THESIS_EPOCHS.get(m, 1)) * (3 if m == "seq2seq" else 1)})
    res = run_jobs(jobs, workers=workers, progress=progress, desc="latency study")
    mse = {"fossen": fossen_mse}
    for m in models:
        mse[m] = [float(r["mse"]["val"]) for j, r in zip(jobs, res) if j["model"] == m]
    out = {"latencies_ms": [1000 * L for L in lats], "horizon": int(horizon), "mse": mse,
           "epochs": {m: ep[m] for m in models}, "train_duration": float(train_duration),
           "val_duration": float(val_duration), "seed": int(seed), "val_seed": val_seed}
    if out_dir is not None:
        out["figure"] = plot_latency(out, Path(out_dir) / "latency.png").name
    return out


def plot_latency(study: dict, path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
    x = study["latencies_ms"]
    for k, name in enumerate(["fossen", *[m for m in study["mse"] if m != "fossen"]]):
        if name in study["mse"]:
            ax.plot(x, study["mse"][name], marker="o", lw=1.8, color=_color(name, k), label=label(name))
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xlabel("actuation latency of the plant [ms]")
    ax.set_ylabel(f"validation MSE, H = {study['horizon']}")
    ax.set_title("Prediction error against actuation latency")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# tables


def format_mse_table(mse: Mapping[str, Mapping[str, float]], thesis: Mapping = THESIS_ID_MSE,
                     names: Sequence[str] | None = None, markdown: bool = True) -> str:
    """Table 4.5: MSE(H) ours beside the thesis, one row per horizon."""
    horizons = sorted(mse, key=int)
    if names is None:
        seen = {n for h in horizons for n in mse[h]}
        names = [n for n in MODEL_ORDER if n in seen] + sorted(seen - set(MODEL_ORDER))
    head = ["Horizon"]
    for n in names:
        head += [f"{label(n)} ours"] + ([f"{label(n)} thesis"] if _thesis_has(thesis, n) else [])
    rows = []
    for h in horizons:
        row = [f"H = {h}"]
        for n in names:
            v = mse[h].get(n)
            row.append("-" if v is None else f"{v:.6f}")
            if _thesis_has(thesis, n):
                t = thesis.get(h, {}).get(n.split(" ")[0])
                row.append("-" if t is None else f"{t:.6f}")
        rows.append(row)
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" + "---:|" * (len(head) - 1)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    fmt = lambda r: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([fmt(head), "  ".join("-" * w for w in widths), *map(fmt, rows)]) + "\n"


def _thesis_has(thesis, name: str) -> bool:
    base = name.split(" ")[0]
    return name == base and any(base in v for v in thesis.values())


# --------------------------------------------------------------------------------------------
# pipeline stages


def _scale(ctx, n: int) -> int:
    return max(1, int(round(n * float(ctx.options.get("epochs_scale", 1.0)))))


def _horizons(ctx) -> list[int]:
    return [5] if ctx.quick else list(HORIZONS)


def neural_settings(ctx) -> dict:
    """What determines the trained networks. Budget (2 cores, whole study ~60 min): see below."""
    if ctx.quick:
        # Quick mode: short data (data stage) and 20 epochs: a smoke run of every path.
        epochs = {"msmlp": 20, "seq2seq": 20}
        noisy_epochs = {"msmlp": 20, "seq2seq": 20}
    else:
        # Clean selected models at the thesis epochs (4.4.2): they are what Table 4.5 reports.
        epochs = dict(THESIS_EPOCHS)
        # Noise-trained models (4.5.3, H = 20 only) at half the epochs: the noise keeps the
        # validation loss from improving much after that, and the budget is tight.
        noisy_epochs = {"msmlp": 500, "seq2seq": 1000}
    return {
        "quick": bool(ctx.quick),
        "horizons": _horizons(ctx),
        "noisy_horizons": [max(_horizons(ctx))],  # thesis 4.5.3: noisy experiments at H = 20 only
        "architectures": SELECTED,
        "epochs": {m: _scale(ctx, e) for m, e in epochs.items()},
        "noisy_epochs": {m: _scale(ctx, e) for m, e in noisy_epochs.items()},
        "noise_std": NOISE_STD,
        "seed": int(ctx.options.get("seed", 0)),
    }


def _model_key(model: str, horizon: int, noisy: bool = False) -> str:
    return f"{model}_H{int(horizon)}" + ("_noisy" if noisy else "")


def _run_neural(ctx, folder: Path) -> dict:
    from ..data.dataset import read_dataset

    s = neural_settings(ctx)
    train, val = read_dataset(ctx.path("data", "train")), read_dataset(ctx.path("data", "val"))
    train_n, val_n = read_dataset(ctx.path("data", "train_noisy")), read_dataset(ctx.path("data", "val_noisy"))
    jobs = []
    for noisy in (False, True):
        for m in NEURAL_MODELS:
            for H in (s["noisy_horizons"] if noisy else s["horizons"]):
                key = _model_key(m, H, noisy)
                ep = (s["noisy_epochs"] if noisy else s["epochs"])[m]
                cfg = dict(SELECTED[m], epochs=ep, seed=s["seed"])
                ev = {"val": val, "val_noisy": val_n} if noisy else {"val": val}
                jobs.append({"key": key, "model": m, "horizon": H, "config": cfg,
                             "train": train_n if noisy else train, "val": val_n if noisy else val, "eval": ev,
                             "save_to": str(folder / key),
                             "cost": ep * (3 if m == "seq2seq" else 1) * (1 + H / 10)})
    res = run_jobs(jobs, workers=ctx.options.get("workers"), progress=ctx.progress, desc="neural models")
    out: dict = {"models": {}, "noisy_models": {}, "training": {}}
    for job, r in zip(jobs, res):
        key = job["key"]
        out[key] = key  # ctx.path("neural", "msmlp_H20") -> the model folder
        group = "noisy_models" if key.endswith("_noisy") else "models"
        out[group].setdefault(job["model"], {})[str(job["horizon"])] = key
        out["training"][key] = {"epochs": job["config"]["epochs"], "fit_seconds": round(r["fit_seconds"], 2),
                                "seconds_per_epoch": round(r.get("seconds_per_epoch", math.nan), 4),
                                "val_mse": r["mse"]}
    return out


def _load_neural(ctx, noisy: bool = False) -> dict[str, dict[str, Predictor]]:
    import_models()
    res = ctx.result("neural")
    group = res["noisy_models" if noisy else "models"]
    return {m: {H: load_predictor(ctx.stage_dir("neural") / d) for H, d in hs.items()} for m, hs in group.items()}


def identification_settings(ctx) -> dict:
    return {"quick": bool(ctx.quick), "horizons": _horizons(ctx), "segment_seed": int(ctx.options.get("seed", 0)),
            "segment_duration": 15.0}


def _run_identification(ctx, folder: Path) -> dict:
    from ..data.dataset import read_dataset

    s = identification_settings(ctx)
    import_models()
    val = read_dataset(ctx.path("data", "val"))
    val_n = read_dataset(ctx.path("data", "val_noisy"))
    fossen = load_predictor(ctx.path("fossen", "model_dir"))
    nets = _load_neural(ctx)
    noisy = _load_neural(ctx, noisy=True)
    mse, figures, details = {}, [], {}
    for H in s["horizons"]:
        group = {"fossen": fossen}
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
        both = {"fossen": fossen, **{m: nets[m][H] for m in nets if H in nets[m]},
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


def _rel(ctx, stage: str, name: str) -> str:
    return os.path.relpath(ctx.stage_dir(stage) / name, ctx.out)


def _report_identification(ctx, result: dict) -> str:
    lines = ["## Identification (thesis 4.4.3, Table 4.5)", "",
             "Validation MSE(H), eq. (4.7), in physical units; all models on the same validation windows "
             f"({', '.join(f'H = {h}: {n}' for h, n in result['windows'].items())}); Fossen rolled out recursively.",
             "", format_mse_table(result["identification_mse"])]
    if result.get("noisy_models_clean_val_mse"):
        lines += ["Noise-trained networks (thesis 4.5.3: training and checkpoint-selection data measured with "
                  f"sigma = {NOISE_STD} velocity noise), MSE on the clean and on the noisy validation set:", "",
                  "| Horizon | model | clean validation | noisy validation |", "|---|---|---:|---:|"]
        for H, d in result["noisy_models_clean_val_mse"].items():
            for m, v in d.items():
                vn = result.get("noisy_models_noisy_val_mse", {}).get(H, {}).get(m)
                lines.append(f"| H = {H} | {label(m)} | {v:.6f} | {'-' if vn is None else f'{vn:.6f}'} |")
        lines.append("")
    for f in result["figures"]:
        lines.append(f"![{f}]({_rel(ctx, 'identification', f)})")
    return "\n".join(lines) + "\n"


def sweep_settings(ctx) -> dict:
    full = bool(ctx.options.get("full_sweep"))
    grid = FULL_GRID if full else SMALL_GRID
    if ctx.quick:
        epochs, horizons = {"msmlp": 10, "seq2seq": 10}, [5]
    else:
        # Reduced epochs: the sweep ranks architectures, it need not converge them fully.
        epochs, horizons = ({"msmlp": 150, "seq2seq": 150} if not full else {"msmlp": 300, "seq2seq": 300}), list(HORIZONS)
    return {"quick": bool(ctx.quick), "full_sweep": full, "widths": list(grid["widths"]), "layers": list(grid["layers"]),
            "horizons": horizons, "epochs": {m: _scale(ctx, e) for m, e in epochs.items()},
            "seed": int(ctx.options.get("seed", 0))}


def _run_sweep(ctx, folder: Path) -> dict:
    from ..data.dataset import read_dataset

    s = sweep_settings(ctx)
    train, val = read_dataset(ctx.path("data", "train")), read_dataset(ctx.path("data", "val"))
    return run_sweep(train, val, horizons=s["horizons"], widths=s["widths"], layers=s["layers"], epochs=s["epochs"],
                     seed=s["seed"], workers=ctx.options.get("workers"), progress=ctx.progress, out_dir=folder)


def _publish_sweep(results: dict, result: dict) -> None:
    results["sweep_mse"] = {k: result[k] for k in ("widths", "layers", "horizons", "epochs", "mse")}


def _report_sweep(ctx, result: dict) -> str:
    lines = ["## Architecture sweeps (thesis Figs. 4.5-4.7)", "",
             f"Validation MSE over widths {result['widths']} x layers {result['layers']}, "
             f"epochs {result['epochs']} (fewer than the thesis's, so the values rank architectures "
             "rather than reproduce Table 4.5); red box: the selected architecture.", ""]
    lines += [f"![{f}]({_rel(ctx, 'sweep', f)})" for f in result["figures"]]
    return "\n".join(lines) + "\n"


def latency_settings(ctx) -> dict:
    if ctx.quick:
        # Two latencies, short data, few epochs: checks the path, not the numbers.
        return {"quick": True, "latencies": [0.0, 0.05], "train_duration": 120.0, "val_duration": 40.0,
                "epochs": {"msmlp": _scale(ctx, 10), "seq2seq": _scale(ctx, 10)}, "horizon": 5,
                "seed": int(ctx.options.get("seed", 0)) + 100}
    return {"quick": False, "latencies": list(LATENCIES), "train_duration": 764.1, "val_duration": 180.0,
            # Thesis-size data (4.2); reduced epochs (the trend over latency, not the last digit, matters).
            "epochs": {"msmlp": _scale(ctx, 200), "seq2seq": _scale(ctx, 200)}, "horizon": 20,
            "seed": int(ctx.options.get("seed", 0)) + 100}


def _run_latency(ctx, folder: Path) -> dict:
    s = latency_settings(ctx)
    return latency_study(s["latencies"], s["train_duration"], s["val_duration"], s["epochs"], horizon=s["horizon"],
                         seed=s["seed"], workers=ctx.options.get("workers"), progress=ctx.progress, out_dir=folder)


def _publish_latency(results: dict, result: dict) -> None:
    results["latency_mse"] = {"latencies_ms": result["latencies_ms"], "horizon": result["horizon"], "mse": result["mse"]}


def _report_latency(ctx, result: dict) -> str:
    names = ["fossen", *[m for m in result["mse"] if m != "fossen"]]
    lines = ["## Prediction error against actuation latency (not in the thesis)", "",
             f"Validation MSE at H = {result['horizon']}; each latency has its own data "
             f"({result['train_duration']:g} s training, {result['val_duration']:g} s validation) and models "
             f"(network epochs {result['epochs']}).", "",
             "| latency [ms] | " + " | ".join(label(n) for n in names) + " |",
             "|---:|" + "---:|" * len(names)]
    for i, L in enumerate(result["latencies_ms"]):
        lines.append(f"| {L:g} | " + " | ".join(f"{result['mse'][n][i]:.6f}" for n in names) + " |")
    if result.get("figure"):
        lines += ["", f"![latency]({_rel(ctx, 'latency', result['figure'])})"]
    return "\n".join(lines) + "\n"


def stages() -> list:
    """The identification stages, in order (after the lead's "data" and "fossen")."""
    from .pipeline import Stage

    return [
        Stage("neural", "Train the selected MS-MLP and Seq2Seq models (clean and noise-trained)", _run_neural,
              settings=neural_settings, requires=("data",), weight=8.0),
        Stage("identification", "Evaluate the models (Table 4.5, Figs. 4.8-4.13)", _run_identification,
              settings=identification_settings, requires=("data", "fossen", "neural"),
              publish=_publish_identification, report=_report_identification, weight=0.3),
        Stage("sweep", "Architecture sweeps (Figs. 4.5-4.7)", _run_sweep, settings=sweep_settings,
              requires=("data",), publish=_publish_sweep, report=_report_sweep, weight=3.0),
        Stage("latency", "Prediction error against actuation latency", _run_latency, settings=latency_settings,
              publish=_publish_latency, report=_report_latency, weight=2.0),
    ]


__all__ = ["HorizonEvaluation", "common_windows", "model_inputs", "predict_windows", "evaluate_horizon",
           "evaluate_models", "plot_rmse_growth", "plot_example_segment", "horizon_figures", "train_model",
           "run_jobs", "run_sweep", "plot_sweep_heatmap", "latency_study", "plot_latency", "format_mse_table",
           "stages", "SELECTED", "NOISE_STD", "SMALL_GRID", "FULL_GRID", "LATENCIES"]


# --------------------------------------------------------------------------------------------
# evaluation of saved model folders (the `evaluate` command)


def group_by_horizon(models: Mapping[str, Predictor], horizons: Sequence[int]) -> tuple[dict[int, dict], list[str]]:
    """{H: {name: model}} for the requested horizons: a fixed-horizon model only at its own H,
    a one-step model at every H. Also returns the names of models whose H was not requested."""
    groups: dict[int, dict] = {int(H): {} for H in horizons}
    skipped = []
    for name, m in models.items():
        if m.trained_horizon is None:
            for H in groups:
                groups[H][name] = m
        elif int(m.trained_horizon) in groups:
            groups[int(m.trained_horizon)][name] = m
        else:
            skipped.append(f"{name} (H = {m.trained_horizon})")
    return {H: g for H, g in groups.items() if g}, skipped


def load_model_folders(dirs: Sequence) -> dict[str, Predictor]:
    """Load model folders; each is named by its model name, or "name (folder)" where that repeats
    within one horizon."""
    import_models()
    loaded = [(Path(d), load_predictor(d)) for d in dirs]
    count: dict[tuple, int] = {}
    for _, m in loaded:
        k = (m.name, m.trained_horizon)
        count[k] = count.get(k, 0) + 1
    out: dict[str, Predictor] = {}
    for d, m in loaded:
        name = m.name if count[(m.name, m.trained_horizon)] == 1 else f"{m.name} ({d.name})"
        if name in out:
            name = f"{m.name} ({d})"
        out[name] = m
    return out


def evaluate_folders(val, model_dirs: Sequence, horizons: Sequence[int] = HORIZONS, out_dir=None,
                     seed: int = 0) -> dict:
    """Evaluate saved models on a validation Dataset; with out_dir, write figures and evaluation.json."""
    from ..utils.io import atomic_write_json

    models = load_model_folders(model_dirs)
    groups, skipped = group_by_horizon(models, horizons)
    if not groups:
        raise ValueError(f"no model can be evaluated at the horizons {list(horizons)}; skipped: {skipped}")
    evs = {H: evaluate_horizon(g, val, H) for H, g in sorted(groups.items())}
    res = {"mse": {str(H): ev.mse for H, ev in evs.items()}, "windows": {str(H): ev.n_windows for H, ev in evs.items()},
           "skipped": skipped, "figures": [], "evaluations": evs}
    if out_dir is not None:
        out_dir = Path(out_dir)
        for ev in evs.values():
            res["figures"] += [str(p) for p in horizon_figures(ev, val, out_dir, seed=seed)]
        atomic_write_json(out_dir / "evaluation.json", {
            "val": str(getattr(val, "path", "")), "models": {n: str(d) for n, d in zip(models, model_dirs)},
            "mse": res["mse"], "details": {str(H): ev.to_dict() for H, ev in evs.items()}, "skipped": skipped,
            "figures": [Path(f).name for f in res["figures"]]})
    return res
