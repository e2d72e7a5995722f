"""Training jobs of the study: one network per job, seeded, evaluated where it was trained.

A job is a dict {"key", "model", "horizon", "config", "train", "val", "eval", "save_to"}; the
datasets may be Dataset objects or CSV paths. `run_jobs` hands them to an engine (the
local process pool or Ray, usv_nmpc.engine; one torch thread per job, so the numbers do not depend on the engine or
the worker count), longest first by the model's `estimate_train_seconds`. Each distinct dataset
is one top-level payload value shared by every job (Ray puts it in the object store once); a job
with "save_to" gets its trained model back as bytes and the driver writes the folder (no shared
file system). With a JobCache, every result is stored the moment it returns and a rerun runs only
the jobs that had not.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..engine import Engine, Job, LocalEngine, report_progress
from ..engine.cache import JobCache, run_cached
from ..engine.payloads import pack_folder, unpack_folder
from ..models.base import Predictor
from ..models.registry import model_info, predictor_class
from .evaluation import evaluate_horizon

JOB_FUNCTION = "usv_nmpc.experiments.jobs:train_job"


# ------------------------------------------------------------------ what crosses the process boundary


def dataset_payload(ds) -> dict:
    """A Dataset as plain arrays plus its content hash (checked again in the worker)."""
    return {"t": np.asarray(ds.t), "tau": np.asarray(ds.tau), "nu": np.asarray(ds.nu), "eta": np.asarray(ds.eta),
            "meta": dict(ds.meta), "hash": ds.content_hash()}


def payload_dataset(d: Mapping[str, Any]):
    """The Dataset of a `dataset_payload`, refused if its content no longer matches the hash."""
    from ..data.dataset import Dataset

    ds = Dataset(t=np.array(d["t"], float), tau=np.array(d["tau"], float), nu=np.array(d["nu"], float),
                 eta=np.array(d["eta"], float), meta=dict(d.get("meta") or {}))
    if d.get("hash") is not None and ds.content_hash() != d["hash"]:
        raise ValueError(f"dataset content hash {ds.content_hash()[:12]} differs from the job's {d['hash'][:12]}")
    return ds


def train_predictor_job(payload: Mapping[str, Any]) -> dict:
    """A job function: fit one predictor and return its artifact and training record.

    payload: model (registry name), horizon, config (overrides of the model's config, e.g.
    layers, width, epochs, seed), train and optional val (`dataset_payload`). Returns model,
    horizon, config (the full config used), training, history, artifact_hash, artifact
    (`pack_folder` of the saved model folder) and fit_seconds.
    """
    import tempfile

    train = payload_dataset(payload["train"])
    val = payload_dataset(payload["val"]) if payload.get("val") is not None else None
    config = {"torch_threads": 1, **dict(payload.get("config") or {})}
    t0 = time.perf_counter()
    model = predictor_class(payload["model"])(horizon=int(payload["horizon"]), **config)
    epochs = max(1, int(getattr(getattr(model, "config", None), "epochs", 0) or 1))
    model.fit(train, val, progress=False, callback=lambda epoch, *_: report_progress(epoch / epochs))
    fit_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="usv-nmpc-job-") as tmp:
        artifact = pack_folder(model.save(Path(tmp) / "model"))
    cfg = getattr(model, "config", None)
    return {"model": payload["model"], "horizon": int(payload["horizon"]),
            "config": dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else config,
            "training": dict(getattr(model, "training", {}) or {}),
            "history": [list(row) for row in getattr(model, "history", [])],
            "artifact_hash": model.artifact_hash(), "artifact": artifact, "fit_seconds": fit_s}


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
    return the model folder as bytes ("artifact") if job["save"]. Datasets are named by the job
    and held in the payload's top-level keys. Reports each epoch to the progress bar."""
    job = payload["job"]
    data = {}

    def get(name):
        if name is None:
            return None
        if name not in data:
            data[name] = _unpack(payload[name])
        return data[name]

    t0 = time.perf_counter()
    train, val = get(job["train"]), get(job.get("val"))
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
        ev = evaluate_horizon({job["model"]: model}, get(ds), job["horizon"])
        out["mse"][tag] = ev.mse[job["model"]]
        out.setdefault("rmse_per_step", {})[tag] = ev.rmse_per_step[job["model"]].tolist()
    if job.get("save"):
        import tempfile

        with tempfile.TemporaryDirectory(prefix="usv-nmpc-job-") as tmp:
            out["artifact"] = pack_folder(model.save(Path(tmp) / "model"))
    return out


def engine_jobs(jobs: Sequence[dict], prefix: str = "", shared: dict | None = None) -> list[Job]:
    """The engine's Jobs of training-job dicts (keys prefixed by `prefix`; "save": True or a "save_to"
    folder: the model comes back as bytes; the folder itself is not in the payload). Each distinct
    dataset (by content) becomes one top-level payload value ("data0", "data1", ...), the same object
    in every job that uses it; pass one `shared` dict to several calls to share across them too."""
    shared = {} if shared is None else shared  # dataset content hash or path -> (payload key, packed value)

    def name(ds):
        if ds is None:
            return None
        ident = ds.content_hash() if hasattr(ds, "content_hash") else str(ds)
        if ident not in shared:
            shared[ident] = (f"data{len(shared)}", _pack(ds))
        return shared[ident][0]

    tasks = []
    for i, job in enumerate(jobs):
        key = prefix + str(job.get("key", i))
        small = {k: v for k, v in job.items() if k not in ("train", "val", "eval", "save_to")}
        small.update(train=name(job["train"]), val=name(job.get("val")),
                     save=bool(job.get("save_to") or job.get("save")),
                     eval={tag: name(ds) for tag, ds in (job.get("eval") or {}).items()})
        used = {small["train"], small["val"], *small["eval"].values()} - {None}
        data = {n: v for n, v in shared.values() if n in used}
        tasks.append(Job(key=key, fn=JOB_FUNCTION, payload={"job": small, **data}, cost=max(job_cost(job), 1e-9)))
    return tasks


def run_jobs(jobs: Sequence[dict], *, workers: int | None = None, progress: bool = True,
             desc: str = "training", engine: Engine | None = None, cache: JobCache | None = None) -> list[dict]:
    """Run training jobs; results in job order.

    engine: where they run (default: a LocalEngine of `workers` processes, the usable cores, made
    and closed here). cache: a JobCache that keeps each finished job (a rerun runs only the
    others). A job with "save_to" has its model folder written there by this process; its result
    says so in "saved" (the bytes are not kept in the returned result).
    A failing job raises engine.JobError (a RuntimeError) naming its key.
    """
    jobs = list(jobs)
    if not jobs:
        return []
    tasks = engine_jobs(jobs)
    own = engine is None
    engine = LocalEngine(workers) if own else engine
    try:
        if cache is not None:
            results = run_cached(engine, tasks, cache, progress=progress, desc=desc)
        else:
            results = engine.run(tasks, progress=progress, desc=desc)
    finally:
        if own:
            engine.close()
    out = []
    for job, task in zip(jobs, tasks):
        r = dict(results[task.key])
        artifact = r.pop("artifact", None)
        if job.get("save_to"):
            unpack_folder(artifact, job["save_to"])
            r["saved"] = str(job["save_to"])
        out.append(r)
    return out
