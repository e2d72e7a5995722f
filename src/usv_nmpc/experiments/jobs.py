"""Training jobs run in worker processes: one network per job, seeded, evaluated where it ran.

A job is a dict {"key", "model", "horizon", "config", "train", "val", "eval", "save_to"}; datasets
may be Dataset objects or CSV paths. `run_jobs` runs them over spawned processes (one torch
thread each, so results do not depend on the worker count), longest first, with one progress bar
in percent of the estimated work (rate and time left).
"""
from __future__ import annotations

import dataclasses
import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Sequence

from ..models.base import Predictor
from ..models.registry import model_info, predictor_class
from ..utils.progress import progress_bar
from .evaluation import evaluate_horizon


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


def train_model(name: str, train, val, horizon: int, *, progress: bool = False, scale_schedule: bool = True,
                callback=None, **config) -> Predictor:
    """A fresh `name` network for `horizon` with the given config overrides, fitted on train (val
    selects the checkpoint). With `scale_schedule`, an `epochs` override without `lr_step_epochs`
    compresses the learning-rate schedule to it (the model's `schedule_for`). callback(epoch,
    train_loss, val_loss) runs after every epoch."""
    cls = predictor_class(name)
    if scale_schedule and config.get("epochs") is not None and "lr_step_epochs" not in config:
        config = {**config, **cls.schedule_for(config["epochs"])}
    model = cls(horizon=int(horizon), **config)
    model.fit(train, val, progress=progress, callback=callback)
    return model


def job_epochs(job: dict) -> int:
    e = job.get("config", {}).get("epochs")
    return int(e) if e is not None else int(predictor_class(job["model"]).config_cls().epochs)


def _job_cost(job: dict) -> float:
    if job.get("cost") is not None:
        return float(job["cost"])
    cfg = job.get("config", {})
    defaults = {"layers": 1, "width": 32, **model_info(job["model"]).architecture}
    return float(predictor_class(job["model"]).estimate_train_seconds(
        int(job["horizon"]), int(cfg.get("layers", defaults["layers"])), int(cfg.get("width", defaults["width"])),
        job_epochs(job)))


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


class WorkBar:
    """tqdm in percent of the estimated work (epochs weighted by each job's estimated cost)."""

    def __init__(self, jobs: Sequence[dict], desc: str, progress: bool):
        self.cost = [max(_job_cost(j), 1e-9) for j in jobs]
        self.epochs = [max(1, job_epochs(j)) for j in jobs]
        self.total = sum(self.cost)
        self.frac = [0.0] * len(jobs)
        self.done = 0
        self.n_jobs = len(jobs)
        self.bar = progress_bar(total=100.0, desc=desc, unit="%", enabled=progress, leave=True, smoothing=0.1,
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
    jobs = list(jobs)
    if not jobs:
        return []
    workers = default_workers(len(jobs)) if workers is None else max(1, min(int(workers), len(jobs)))
    order = sorted(range(len(jobs)), key=lambda i: -_job_cost(jobs[i]))
    results: list[dict | None] = [None] * len(jobs)
    bar = WorkBar(jobs, desc, progress)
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


def _drain(queue, bar: WorkBar, results) -> None:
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
