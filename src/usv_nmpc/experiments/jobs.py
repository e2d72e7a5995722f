"""Training jobs of the study: one network per job, seeded, evaluated where it was trained.

A job is a dict {"key", "model", "horizon", "config", "train", "val", "eval", "save_to"}; the
datasets may be Dataset objects or CSV paths. `run_jobs` hands them to the engine
(`engine.LocalEngine`: spawned processes with one torch thread each, so the numbers do not depend
on the worker count), longest first by the model's `estimate_train_seconds`, with one progress bar
in percent of the estimated work (jobs done, rate, time left).
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any, Mapping, Sequence

from ..models.base import Predictor
from ..models.registry import model_info, predictor_class
from .engine import Job, LocalEngine, dataset_payload, payload_dataset, report_progress
from .evaluation import evaluate_horizon

JOB_FUNCTION = "usv_nmpc.experiments.jobs:train_job"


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


def job_epochs(job: Mapping) -> int:
    e = job.get("config", {}).get("epochs")
    return int(e) if e is not None else int(predictor_class(job["model"]).config_cls().epochs)


def job_cost(job: Mapping) -> float:
    """Estimated single-thread seconds of a job (orders the jobs, weighs the progress bar)."""
    if job.get("cost") is not None:
        return float(job["cost"])
    cfg = job.get("config", {})
    defaults = {"layers": 1, "width": 32, **model_info(job["model"]).architecture}
    return float(predictor_class(job["model"]).estimate_train_seconds(
        int(job["horizon"]), int(cfg.get("layers", defaults["layers"])), int(cfg.get("width", defaults["width"])),
        job_epochs(job)))


def _pack(ds) -> Any:
    return dataset_payload(ds) if hasattr(ds, "nu") else (None if ds is None else str(ds))


def _unpack(obj):
    if obj is None or isinstance(obj, str):
        if obj is None:
            return None
        from ..data.dataset import read_dataset

        return read_dataset(obj)
    return payload_dataset(obj)


def train_job(payload: Mapping) -> dict:
    """The engine's job function: fit one network, evaluate MSE(H) on each dataset in "eval",
    save it to "save_to" if given. Reports each epoch to the progress bar."""
    job = payload["job"]
    t0 = time.perf_counter()
    train, val = _unpack(job["train"]), _unpack(job.get("val"))
    cfg = dict(job.get("config", {}))
    cfg.setdefault("torch_threads", 1)
    epochs = max(1, job_epochs(job))
    model = train_model(job["model"], train, val, job["horizon"], progress=False,
                        callback=lambda epoch, *_: report_progress(epoch / epochs), **cfg)
    fit_s = time.perf_counter() - t0
    mcfg = getattr(model, "config", None)
    used = dataclasses.asdict(mcfg) if dataclasses.is_dataclass(mcfg) else cfg
    out = {"key": job.get("key"), "model": job["model"], "horizon": int(job["horizon"]), "config": used,
           "fit_seconds": fit_s, "mse": {}, "training": dict(getattr(model, "training", {}) or {})}
    ran = int(out["training"].get("epochs_run") or used.get("epochs") or 0)
    if ran:
        out["seconds_per_epoch"] = fit_s / ran
    for tag, ds in (job.get("eval") or {}).items():
        ev = evaluate_horizon({job["model"]: model}, _unpack(ds), job["horizon"])
        out["mse"][tag] = ev.mse[job["model"]]
        out.setdefault("rmse_per_step", {})[tag] = ev.rmse_per_step[job["model"]].tolist()
    if job.get("save_to"):
        model.save(job["save_to"])
        out["saved"] = str(job["save_to"])
    return out


def run_jobs(jobs: Sequence[dict], *, workers: int | None = None, progress: bool = True,
             desc: str = "training") -> list[dict]:
    """Run training jobs on the local engine; results in job order.

    workers: processes (default: the usable cores, at most one per job); 1 runs in this process.
    A failing job raises engine.JobError (a RuntimeError) naming its key.
    """
    jobs = list(jobs)
    if not jobs:
        return []
    keys = [str(j.get("key", i)) for i, j in enumerate(jobs)]
    tasks = []
    for key, job in zip(keys, jobs):
        packed = {**job, "train": _pack(job["train"]), "val": _pack(job.get("val")),
                  "eval": {tag: _pack(ds) for tag, ds in (job.get("eval") or {}).items()}}
        tasks.append(Job(key=key, fn=JOB_FUNCTION, payload={"job": packed}, cost=max(job_cost(job), 1e-9)))
    results = LocalEngine(workers).run(tasks, progress=progress, desc=desc)
    return [results[k] for k in keys]
