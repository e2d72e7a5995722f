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
velocities). We augment the clean training set: every training window's velocity history gets
Gaussian noise, its targets stay clean (models/neural.py), and the checkpoint is chosen on the
clean validation set of section 4.2. Two variants were tried first and are kept here as
measurements: training on data measured with noise (noisy inputs and targets) with the checkpoint
chosen on a noisy validation set (its floor of 3 sigma^2 = 0.03 swamps model errors of ~1e-3,
so the "best" epoch was nearly arbitrary: 31 of 250) gave a Seq2Seq with clean MSE(20) 2.4e-3
and 0.68 m mean distance on the S map; the same data with a clean-validation checkpoint gave
2.9e-3 and 0.92 m. Their MSE is reported on the clean validation set and on the noisy one. The thesis only uses them at H = 20 (4.5.3), so they are trained only for
the longest horizon of the run.
"""
from __future__ import annotations

import dataclasses
import importlib
import math
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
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
SMALL_GRID = {"widths": (32, 64), "layers": (1, 2)}  # default sweep: holds both selected architectures
FULL_GRID = {"widths": (16, 32, 64, 128), "layers": (1, 2, 3)}  # thesis-like grid (Figs. 4.5-4.7)
LATENCIES = (0.0, 0.025, 0.05, 0.1)  # [s] actuation latencies of the latency study
MIN_LR_STEP = 10  # [epochs] shortest learning-rate halving period of a compressed schedule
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


def model_horizon(model: Predictor) -> int | None:
    """The horizon a model was trained for (None: a one-step model, good at any horizon).

    A Seq2Seq can roll out any horizon (trained_horizon None) but was trained for one
    (its `horizon`); it is compared at that one, as in Table 4.5.
    """
    if model.trained_horizon is not None:
        return int(model.trained_horizon)
    h = getattr(model, "horizon", None)
    return None if h is None else int(h)


def evaluate_models(models: Mapping[str, Predictor], val, horizons: Iterable[int]) -> dict[str, dict[str, float]]:
    """{"H": {name: MSE(H)}} on the validation set; a model trained for one horizon appears only
    at that horizon (`model_horizon`), a one-step model (Fossen) at every horizon."""
    out: dict[str, dict[str, float]] = {}
    for H in horizons:
        group = {n: m for n, m in models.items() if model_horizon(m) in (None, int(H))}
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
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.0), constrained_layout=True)
    for i, ax in enumerate(axes):
        for k, (name, r) in enumerate(ev.rmse_per_step.items()):
            variant = " " in name  # e.g. "msmlp (noise-trained)": same colour, dashed
            ax.plot(steps * TS, r[:, i], marker="o", ms=3, lw=1.6, color=_color(name, k),
                    ls="--" if variant else "-", mfc="white" if variant else None,
                    label=f"{label(name)} (MSE {ev.mse[name]:.2e})" if i == 0 else None)
        ax.set_title(_STATE_LABELS[i].split(" [")[0])
        ax.set_xlabel("prediction time ahead [s]")
        ax.set_ylabel("RMSE " + _STATE_LABELS[i].split(" ", 1)[1])
        ax.set_xlim(0, H * TS * 1.02)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 3), fontsize=9, frameon=False)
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
    fig.suptitle(title or f"Validation segment: measured vs {H}-step predictions (H = {H}, {H * TS:.1f} s) "
                 f"from the marked anchors")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9, frameon=False)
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


_PROGRESS_QUEUE = None  # set in worker processes: (job index, epochs done) messages to the parent


def _init_worker(queue=None) -> None:
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = queue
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
    a shorter run keeps the same number of halvings, so it still ends at a small step, but never
    halves more often than every MIN_LR_STEP epochs (a smoke run of 20 epochs keeps its step).
    """
    defaults = model_class(name).config_cls()
    if epochs is None:
        return {}
    epochs = max(1, int(epochs))
    step = max(min(MIN_LR_STEP, defaults.lr_step_epochs),
               int(round(defaults.lr_step_epochs * epochs / defaults.epochs)))
    return {"epochs": epochs, "lr_step_epochs": step}


def train_model(name: str, train, val, horizon: int, *, progress: bool = False, scale_schedule: bool = True,
                callback=None, **config) -> Predictor:
    """A fresh `name` network for `horizon` with the given config overrides, fitted on train (val
    selects the checkpoint). With `scale_schedule`, an `epochs` override without `lr_step_epochs`
    compresses the learning-rate schedule to it (`schedule_for`). callback(epoch, train_loss,
    val_loss) runs after every epoch."""
    if scale_schedule and config.get("epochs") is not None and "lr_step_epochs" not in config:
        config = {**config, **schedule_for(name, config["epochs"])}
    model = model_class(name)(horizon=int(horizon), **config)
    model.fit(train, val, progress=progress, callback=callback)
    return model


def job_epochs(job: dict) -> int:
    e = job.get("config", {}).get("epochs")
    return int(e) if e is not None else int(model_class(job["model"]).config_cls().epochs)


def estimate_seconds(model: str, horizon: int, layers: int, width: int, epochs: int) -> float:
    """Rough single-thread training time, from per-epoch times measured on thesis-size data
    (7641 training rows): MS-MLP 2x64 ~0.04 s/epoch at any H; Seq2Seq 1x32 ~0.07 + 0.0235 H s/epoch.
    Only used to order jobs and to weigh the progress bar."""
    if model == "seq2seq":
        per = (0.07 + 0.0235 * horizon) * layers ** 0.9 * (0.7 + 0.3 * width / 32)
    else:
        per = 0.04 * (0.6 + 0.4 * layers * width / 128) * (1 + horizon / 100)
    return per * epochs


def _job_cost(job: dict) -> float:
    if job.get("cost") is not None:
        return float(job["cost"])
    cfg = job.get("config", {})
    defaults = SELECTED.get(job["model"], {"layers": 1, "width": 32})
    return estimate_seconds(job["model"], int(job["horizon"]), int(cfg.get("layers", defaults["layers"])),
                            int(cfg.get("width", defaults["width"])), job_epochs(job))


def _train_job(job: dict, index: int | None = None, on_epoch=None) -> dict:
    """One network: fit, evaluate MSE(H) on each dataset in job["eval"], optionally save it."""
    t0 = time.perf_counter()
    train, val = _as_dataset(job["train"]), _as_dataset(job.get("val"))
    cfg = dict(job.get("config", {}))
    cfg.setdefault("torch_threads", 1)
    every = max(1, job_epochs(job) // 100)
    callback = None
    if on_epoch is not None:
        def callback(epoch, train_loss, val_loss):
            on_epoch(index, epoch)
    elif _PROGRESS_QUEUE is not None and index is not None:
        def callback(epoch, train_loss, val_loss):
            if epoch % every == 0:
                _PROGRESS_QUEUE.put((index, epoch))
    model = train_model(job["model"], train, val, job["horizon"], progress=job.get("progress", False),
                        callback=callback, **cfg)
    fit_s = time.perf_counter() - t0
    mcfg = getattr(model, "config", None)
    used = dataclasses.asdict(mcfg) if dataclasses.is_dataclass(mcfg) else cfg
    out = {"key": job.get("key"), "model": job["model"], "horizon": int(job["horizon"]), "config": used,
           "fit_seconds": fit_s, "mse": {}, "training": dict(getattr(model, "training", {}) or {})}
    epochs = int(out["training"].get("epochs_run") or used.get("epochs") or 0)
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


class _WorkBar:
    """tqdm in percent of the estimated work (epochs weighted by each job's estimated cost)."""

    def __init__(self, jobs: Sequence[dict], desc: str, progress: bool):
        from tqdm.auto import tqdm

        self.cost = [max(_job_cost(j), 1e-9) for j in jobs]
        self.epochs = [max(1, job_epochs(j)) for j in jobs]
        self.total = sum(self.cost)
        self.frac = [0.0] * len(jobs)
        self.done = 0
        self.n_jobs = len(jobs)
        self.bar = tqdm(total=100.0, desc=desc, unit="%", disable=None if progress else True, smoothing=0.1,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]{postfix}")
        self._show()

    def epoch(self, i: int, epoch: int) -> None:
        self.frac[i] = min(1.0, epoch / self.epochs[i])
        self._show()

    def finish(self, i: int) -> None:
        self.frac[i] = 1.0
        self.done += 1
        self._show()

    def _show(self) -> None:
        n = 100.0 * sum(c * f for c, f in zip(self.cost, self.frac)) / self.total
        self.bar.set_postfix_str(f"jobs {self.done}/{self.n_jobs}", refresh=False)
        self.bar.update(n - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def run_jobs(jobs: Sequence[dict], *, workers: int | None = None, progress: bool = True,
             desc: str = "training") -> list[dict]:
    """Run training jobs over `workers` spawned processes (one torch thread each); results in job order.

    workers=1 runs in this process (no start-up cost). Jobs are submitted longest first (by
    estimated cost) so the pool finishes together. The progress bar follows the epochs of every
    running job. A failing job raises RuntimeError naming it.
    """
    from concurrent.futures import FIRST_COMPLETED, wait

    jobs = list(jobs)
    if not jobs:
        return []
    workers = default_workers(len(jobs)) if workers is None else max(1, min(int(workers), len(jobs)))
    order = sorted(range(len(jobs)), key=lambda i: -_job_cost(jobs[i]))
    results: list[dict | None] = [None] * len(jobs)
    bar = _WorkBar(jobs, desc, progress)
    try:
        if workers == 1:
            import torch

            before = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                for i in order:
                    results[i] = _run_one(jobs[i], i, bar.epoch)
                    bar.finish(i)
            finally:
                torch.set_num_threads(before)
        else:
            ctx = multiprocessing.get_context("spawn")
            queue = ctx.Queue()
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                       initargs=(queue,))
            try:
                futures = {pool.submit(_train_job, jobs[i], i): i for i in order}
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                    _drain(queue, bar, results)
                    for fut in done:
                        i = futures[fut]
                        try:
                            results[i] = fut.result()
                        except Exception as exc:
                            raise RuntimeError(f"training job {jobs[i].get('key', i)} failed: {exc}") from exc
                        bar.finish(i)
            except BaseException:
                # A failed job or Ctrl-C: stop the workers this call started instead of waiting
                # minutes for their running jobs.
                for proc in list((getattr(pool, "_processes", None) or {}).values()):
                    proc.terminate()
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            else:
                pool.shutdown(wait=True)
            finally:
                queue.close()
    finally:
        bar.close()
    return results  # type: ignore[return-value]


def _drain(queue, bar: _WorkBar, results) -> None:
    import queue as _q

    while True:
        try:
            i, epoch = queue.get_nowait()
        except (_q.Empty, OSError, ValueError):
            return
        if results[i] is None:
            bar.epoch(i, epoch)


def _run_one(job: dict, index: int | None = None, on_epoch=None) -> dict:
    try:
        return _train_job(job, index, on_epoch)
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
                                 "train": train, "val": val, "eval": {"val": val}})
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
        note = ""
        if sel and sel["layers"] in layers and sel["width"] in widths:
            i, j = layers.index(sel["layers"]), widths.index(sel["width"])
            ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=3))
        elif sel:
            note = f"\n(selected {sel['layers']}x{sel['width']} not in this grid)"
        ax.set_xticks(range(len(widths)), [str(w) for w in widths])
        ax.set_yticks(range(len(layers)), [str(n) for n in layers])
        ax.set_xlabel("hidden width")
        ax.set_ylabel("layers")
        ep = sweep.get("epochs", {}).get(m)
        ax.set_title(f"{label(m)}" + (f" ({ep} epoch{'s' if ep != 1 else ''})" if ep else "") + note)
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
                         "train": train, "val": val, "eval": {"val": val}})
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
    ax.axvline(50.0, color="gray", ls="--", lw=1)  # the built-in plant's default latency (heron.md)
    ax.text(50.0, 0.98, " default plant", transform=ax.get_xaxis_transform(), va="top", fontsize=8, color="gray")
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
    """What determines the trained networks (the cache key of the "neural" stage).

    Budget: the whole study must run in about an hour on 2 cores. Measured single-thread
    training times on thesis-size data (7641 rows, shared machine): MS-MLP 2x64 0.024-0.046
    s/epoch at any H; Seq2Seq 1x32 0.19 (H=5), 0.37 (H=12), 0.45-0.74 (H=20) s/epoch. The thesis's
    2000 Seq2Seq epochs would take ~37 core-minutes for the three horizons alone, so:
    - MS-MLP at the thesis's 1000 epochs (4.4.2): cheap, and still improving at 1000;
    - Seq2Seq at 500 epochs with the learning-rate schedule compressed to the same number of
      halvings (`schedule_for`): measured at H = 20, 250 -> 500 epochs took the validation
      MSE from 2.8e-4 to 1.7e-4, already well below the thesis's 8.3e-4 (Table 4.5);
    - noise-trained models (H = 20 only, thesis 4.5.3): MS-MLP 1000, Seq2Seq 500 epochs.
    About 850 core-seconds: ~7 min on 2 workers. options["thesis_epochs"] trains the clean
    models at 1000 / 2000 epochs (~20 min more); options["epochs_scale"] scales every count.
    """
    if ctx.quick:
        # Short data (150 s, data stage): an epoch is a few mini-batches, so a few hundred steps
        # cost seconds; enough for the three models to rank sensibly, not for thesis numbers.
        epochs = {"msmlp": 200, "seq2seq": 100}
        noisy_epochs = {"msmlp": 200, "seq2seq": 100}
    else:
        epochs = dict(THESIS_EPOCHS) if ctx.options.get("thesis_epochs") else {"msmlp": 1000, "seq2seq": 500}
        noisy_epochs = {"msmlp": 1000, "seq2seq": 500}
    return {
        "quick": bool(ctx.quick),
        "horizons": _horizons(ctx),
        "noisy_horizons": [max(_horizons(ctx))],  # thesis 4.5.3: noisy experiments at H = 20 only
        "architectures": SELECTED,
        "epochs": {m: _scale(ctx, e) for m, e in epochs.items()},
        "noisy_epochs": {m: _scale(ctx, e) for m, e in noisy_epochs.items()},
        "lr_schedule": f"compressed to the epochs, halving period >= {MIN_LR_STEP}",
        "noise_std": NOISE_STD,
        "noisy_training": "input augmentation, clean targets, clean-validation checkpoint",  # 4.5.3
        "seed": int(ctx.options.get("seed", 0)),
    }


def _model_key(model: str, horizon: int, noisy: bool = False) -> str:
    return f"{model}_H{int(horizon)}" + ("_noisy" if noisy else "")


def _run_neural(ctx, folder: Path) -> dict:
    from ..data.dataset import read_dataset

    s = neural_settings(ctx)
    train, val = read_dataset(ctx.path("data", "train")), read_dataset(ctx.path("data", "val"))
    val_n = read_dataset(ctx.path("data", "val_noisy"))
    jobs = []
    for noisy in (False, True):
        for m in NEURAL_MODELS:
            for H in (s["noisy_horizons"] if noisy else s["horizons"]):
                key = _model_key(m, H, noisy)
                ep = (s["noisy_epochs"] if noisy else s["epochs"])[m]
                cfg = dict(SELECTED[m], epochs=ep, seed=s["seed"])
                if noisy:
                    cfg["noise_std"] = s["noise_std"]  # augmented inputs, clean targets (module docstring)
                ev = {"val": val, "val_noisy": val_n} if noisy else {"val": val}
                jobs.append({"key": key, "model": m, "horizon": H, "config": cfg,
                             "train": train, "val": val, "eval": ev,
                             "save_to": str(folder / key)})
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


from .captions import figure_md  # noqa: E402


def _rel(ctx, stage: str, name: str) -> str:
    return os.path.relpath(ctx.stage_dir(stage) / name, ctx.out)


def _report_identification(ctx, result: dict) -> str:
    lines = ["## Identification (thesis 4.4.3, Table 4.5)", "",
             "Validation MSE(H), eq. (4.7), in physical units; all models on the same validation windows "
             f"({', '.join(f'H = {h}: {n}' for h, n in result['windows'].items())}); Fossen rolled out recursively.",
             "", format_mse_table(result["identification_mse"])]
    if result.get("noisy_models_clean_val_mse"):
        lines += ["Noise-trained networks (thesis 4.5.3: velocity inputs of the training windows augmented with "
                  f"sigma = {NOISE_STD} Gaussian noise, clean targets, checkpoint chosen on the clean validation "
                  "set), MSE(H) on "
                  "the clean and on the noisy validation set, "
                  "beside the clean-trained network on the clean set. On the noisy set the targets carry the "
                  f"noise too, so even a perfect model scores about 3 sigma^2 = {3 * NOISE_STD ** 2:.2f}.", "",
                  "| Horizon | model | noise-trained, clean validation | noise-trained, noisy validation "
                  "| clean-trained, clean validation |", "|---|---|---:|---:|---:|"]
        fmt = lambda v: "-" if v is None else f"{v:.6f}"  # noqa: E731
        for H, d in result["noisy_models_clean_val_mse"].items():
            for m, v in d.items():
                vn = result.get("noisy_models_noisy_val_mse", {}).get(H, {}).get(m)
                vc = result["identification_mse"].get(H, {}).get(m)
                lines.append(f"| H = {H} | {label(m)} | {fmt(v)} | {fmt(vn)} | {fmt(vc)} |")
        lines.append("")
    for f in result["figures"]:
        lines.append(figure_md(_rel(ctx, 'identification', f)))
    return "\n".join(lines) + "\n"


def sweep_settings(ctx) -> dict:
    """Grid, horizons and epochs of the sweeps. The sweeps rank architectures, they need not
    converge them (compressed learning-rate schedules keep short runs meaningful).

    Default grid 2 x 2 (widths 32, 64 x layers 1, 2: it holds both selected architectures), 3
    horizons, both models = 24 jobs: MS-MLP 200 epochs, Seq2Seq 60 epochs, about 550
    core-seconds (~5 min on 2 workers).
    options["full_sweep"]: the thesis-like 4 x 3 grid at MS-MLP 300 / Seq2Seq 100 epochs, about
    3500 core-seconds (~30 min on 2 workers).
    """
    full = bool(ctx.options.get("full_sweep"))
    grid = FULL_GRID if full else SMALL_GRID
    if ctx.quick:
        epochs, horizons = {"msmlp": 50, "seq2seq": 30}, [5]
    else:
        epochs, horizons = ({"msmlp": 300, "seq2seq": 100} if full else {"msmlp": 200, "seq2seq": 60}), list(HORIZONS)
    return {"quick": bool(ctx.quick), "full_sweep": full, "widths": list(grid["widths"]), "layers": list(grid["layers"]),
            "horizons": horizons, "epochs": {m: _scale(ctx, e) for m, e in epochs.items()},
            "lr_schedule": f"compressed to the epochs, halving period >= {MIN_LR_STEP}",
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
    lines += [figure_md(_rel(ctx, 'sweep', f)) for f in result["figures"]]
    return "\n".join(lines) + "\n"


def latency_settings(ctx) -> dict:
    """Latencies, data and epochs of the latency study.

    Full: 4 latencies (0, 25, 50, 100 ms), thesis-size data (4.2), H = 20, MS-MLP 300 and Seq2Seq
    150 epochs (the trend over latency matters, not the last digit): about 400 core-seconds
    (~3.5 min on 2 workers). Quick: 2 latencies (0, 50 ms), 120 s / 40 s of data, H = 5, 30 epochs.
    """
    seed = int(ctx.options.get("seed", 0)) + 100  # excitation draws of their own, same for every latency
    if ctx.quick:
        return {"quick": True, "latencies": [0.0, 0.05], "train_duration": 120.0, "val_duration": 40.0,
                "epochs": {"msmlp": _scale(ctx, 50), "seq2seq": _scale(ctx, 30)}, "horizon": 5, "seed": seed,
                "lr_schedule": f"compressed to the epochs, halving period >= {MIN_LR_STEP}"}
    return {"quick": False, "latencies": list(LATENCIES), "train_duration": 764.1, "val_duration": 180.0,
            "epochs": {"msmlp": _scale(ctx, 300), "seq2seq": _scale(ctx, 150)}, "horizon": 20, "seed": seed,
            "lr_schedule": f"compressed to the epochs, halving period >= {MIN_LR_STEP}"}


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
        lines += ["", figure_md(_rel(ctx, 'latency', result['figure']))]
    return "\n".join(lines) + "\n"


def _summary_neural(result: dict) -> str:
    t = result.get("training", {})
    return f"{len(t)} networks, {sum(v['fit_seconds'] for v in t.values()):.0f} s of training in total"


def _summary_identification(result: dict) -> str:
    H = max(result["identification_mse"], key=int)
    mse = result["identification_mse"][H]
    ours = ", ".join(f"{label(n)} {mse[n]:.2e}" for n in MODEL_ORDER if n in mse)
    ref = THESIS_ID_MSE.get(H)
    return f"MSE(H={H}) {ours}" + (f" (thesis: {', '.join(f'{label(n)} {ref[n]:.2e}' for n in MODEL_ORDER)})" if ref else "")


def _summary_sweep(result: dict) -> str:
    parts = []
    for m in result["models"]:
        for H in map(str, result["horizons"]):
            g = np.asarray(result["mse"][m][H], float)
            if np.isfinite(g).any():
                i, j = np.unravel_index(np.nanargmin(g), g.shape)
                parts.append(f"{label(m)} H={H} best {result['layers'][i]}x{result['widths'][j]}")
    return "; ".join(parts)


def _summary_latency(result: dict) -> str:
    return "; ".join(f"{label(n)} " + " / ".join(f"{v:.1e}" for v in vals) for n, vals in result["mse"].items()) + \
        f" at {' / '.join(f'{L:g}' for L in result['latencies_ms'])} ms"


def stages() -> list:
    """The identification stages, in order (after the lead's "data" and "fossen")."""
    from .pipeline import Stage

    return [
        Stage("neural", "Train the selected MS-MLP and Seq2Seq models (clean and noise-trained)", _run_neural,
              settings=neural_settings, requires=("data",), summary=_summary_neural, weight=300.0),
        Stage("identification", "Evaluate the models (Table 4.5, Figs. 4.8-4.13)", _run_identification,
              settings=identification_settings, requires=("data", "fossen", "neural"),
              publish=_publish_identification, report=_report_identification, summary=_summary_identification,
              weight=10.0),
        Stage("sweep", "Architecture sweeps (Figs. 4.5-4.7)", _run_sweep, settings=sweep_settings,
              requires=("data",), publish=_publish_sweep, report=_report_sweep, summary=_summary_sweep, weight=350.0),
        Stage("latency", "Prediction error against actuation latency", _run_latency, settings=latency_settings,
              publish=_publish_latency, report=_report_latency, summary=_summary_latency, weight=200.0),
    ]


__all__ = ["HorizonEvaluation", "common_windows", "model_inputs", "predict_windows", "evaluate_horizon",
           "evaluate_models", "plot_rmse_growth", "plot_example_segment", "horizon_figures", "train_model",
           "run_jobs", "run_sweep", "plot_sweep_heatmap", "latency_study", "plot_latency", "format_mse_table",
           "stages", "SELECTED", "NOISE_STD", "SMALL_GRID", "FULL_GRID", "LATENCIES"]


# --------------------------------------------------------------------------------------------
# evaluation of saved model folders (the `evaluate` command)


def group_by_horizon(models: Sequence[tuple[str, Predictor]], horizons: Sequence[int]
                     ) -> tuple[dict[int, dict[str, Predictor]], list[str]]:
    """{H: {name: model}} from (folder, model) pairs: a model trained for one horizon only at
    that H (`model_horizon`), a one-step model at every requested H. A model is named by its
    model name, or "name (folder)" where the name repeats within a horizon. Also returns the
    models whose training horizon was not requested."""
    wanted = [int(H) for H in horizons]
    items: dict[int, list] = {H: [] for H in wanted}
    skipped = []
    for folder, m in models:
        h = model_horizon(m)
        targets = wanted if h is None else [h] if h in items else []
        if not targets:
            skipped.append(f"{m.name} from {folder} (trained for H = {h})")
        for H in targets:
            items[H].append((str(folder), m))
    groups = {}
    for H, pairs in items.items():
        names = [m.name for _, m in pairs]
        group: dict[str, Predictor] = {}
        for folder, m in pairs:
            name = m.name if names.count(m.name) == 1 else f"{m.name} ({Path(folder).name})"
            if name in group:
                name = f"{m.name} ({folder})"
            group[name] = m
        if group:
            groups[H] = group
    return groups, skipped


def evaluate_folders(val, model_dirs: Sequence, horizons: Sequence[int] = HORIZONS, out_dir=None,
                     seed: int = 0) -> dict:
    """Evaluate saved models on a validation Dataset; with out_dir, write figures and evaluation.json."""
    from ..utils.io import atomic_write_json

    import_models()
    loaded = [(Path(d), load_predictor(d)) for d in model_dirs]
    groups, skipped = group_by_horizon(loaded, horizons)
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
            "val": str(getattr(val, "path", "")), "models": [str(d) for d in model_dirs],
            "mse": res["mse"], "details": {str(H): ev.to_dict() for H, ev in evs.items()}, "skipped": skipped,
            "figures": [Path(f).name for f in res["figures"]]})
    return res
