"""Training jobs of the study: one network per job, seeded, evaluated where it was trained.

A job is a dict {"key", "model", "horizon", "config", "train", "val", "eval", "save_to"}; the
datasets may be Dataset objects or CSV paths. `run_jobs` hands them to an engine (the
local process pool or Ray, usv_nmpc.engine; one torch thread per job, so the numbers do not depend on the engine or
the worker count), longest first by the model's `estimate_train_seconds`. Each distinct dataset
is one top-level payload value shared by every job (Ray puts it in the object store once); a job
with "save_to" gets its trained model back as bytes and the driver writes the folder (no shared
file system). With a JobCache, every result is stored the moment it returns and a rerun runs only
the jobs that had not.

No network is trained twice: a job's `train_key` is what determines its network (model, horizon,
the config as trained, the training and validation data by content, the package version). Jobs of
one key are one training (`plan`): inside one call, across the stages of one submission and, with
a network store (a JobCache of trained networks, RunContext.network_cache()), across stages and
runs; a network found there is only evaluated. `TRAINING` counts trainings run and served.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..engine import Engine, Job, JobError, LocalEngine, report_progress
from ..engine.cache import JobCache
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
    and held in the payload's top-level keys. Reports each epoch to the progress bar.

    job["trained"] names the payload value of a network trained earlier (a `network_record`): it is
    evaluated, not trained again. job["keep"]: the result carries the network's record ("trained")
    for the driver's network store."""
    job = payload["job"]
    if job.get("trained"):
        return _evaluate_trained(payload)
    data = {}

    def get(name):
        if name is None:
            return None
        if name not in data:
            data[name] = _unpack(payload[name])
        return data[name]

    t0, c0 = time.perf_counter(), time.process_time()
    train, val = get(job["train"]), get(job.get("val"))
    cfg = dict(job.get("config", {}))
    cfg.setdefault("torch_threads", 1)
    epochs = max(1, job_epochs(job))
    model = train_model(job["model"], train, val, job["horizon"], progress=False,
                        callback=lambda epoch, *_: report_progress(epoch / epochs), **cfg)
    fit_s, fit_cpu = time.perf_counter() - t0, time.process_time() - c0
    mcfg = getattr(model, "config", None)
    used = dataclasses.asdict(mcfg) if dataclasses.is_dataclass(mcfg) else cfg
    out = {"key": job.get("key"), "model": job["model"], "horizon": int(job["horizon"]), "config": used,
           "fit_seconds": fit_s, "fit_cpu_seconds": fit_cpu, "mse": {},
           "training": dict(getattr(model, "training", {}) or {})}
    ran = int(out["training"].get("epochs_run") or used.get("epochs") or 0)
    if ran:
        out["seconds_per_epoch"] = fit_s / ran
    for tag, ds in (job.get("eval") or {}).items():
        ev = evaluate_horizon({job["model"]: model}, get(ds), job["horizon"])
        out["mse"][tag] = ev.mse[job["model"]]
        out.setdefault("rmse_per_step", {})[tag] = ev.rmse_per_step[job["model"]].tolist()
    if job.get("save") or job.get("keep"):
        import tempfile

        with tempfile.TemporaryDirectory(prefix="usv-nmpc-job-") as tmp:
            artifact = pack_folder(model.save(Path(tmp) / "model"))
        if job.get("save"):
            out["artifact"] = artifact
        if job.get("keep"):
            out["trained"] = network_record(out, artifact, getattr(model, "history", []))
    return out


def network_record(result: Mapping, artifact: bytes, history=()) -> dict:
    """What the network store keeps of a training: the model folder and how it was trained."""
    return {"artifact": artifact, "model": result["model"], "horizon": int(result["horizon"]),
            "config": result["config"], "training": result.get("training", {}), "fit_seconds": result["fit_seconds"],
            "fit_cpu_seconds": result.get("fit_cpu_seconds", result["fit_seconds"]),
            **({"seconds_per_epoch": result["seconds_per_epoch"]} if "seconds_per_epoch" in result else {}),
            "history": [list(row) for row in history]}


def _evaluate_trained(payload: Mapping) -> dict:
    """train_job for a network trained earlier: its folder from the payload, evaluated like a new one."""
    import tempfile

    from ..models.base import load_predictor

    job = payload["job"]
    rec = payload[job["trained"]]
    with tempfile.TemporaryDirectory(prefix="usv-nmpc-job-") as tmp:
        model = load_predictor(unpack_folder(rec["artifact"], Path(tmp) / "model"))
    out = {"key": job.get("key"), "model": job["model"], "horizon": int(job["horizon"]), "config": rec["config"],
           "fit_seconds": rec["fit_seconds"], "mse": {}, "training": dict(rec.get("training") or {}),
           "from_store": True}
    if "seconds_per_epoch" in rec:
        out["seconds_per_epoch"] = rec["seconds_per_epoch"]
    data = {}
    for tag, name in (job.get("eval") or {}).items():
        if name not in data:
            data[name] = _unpack(payload[name])
        ev = evaluate_horizon({job["model"]: model}, data[name], job["horizon"])
        out["mse"][tag] = ev.mse[job["model"]]
        out.setdefault("rmse_per_step", {})[tag] = ev.rmse_per_step[job["model"]].tolist()
    if job.get("save"):
        out["artifact"] = rec["artifact"]
    return out


def _ident(ds) -> str | None:
    if ds is None:
        return None
    return ds.content_hash() if hasattr(ds, "content_hash") else str(ds)


def trained_config(job: Mapping) -> dict:
    """The full config the network is trained with: train_model's overrides (the schedule compressed
    to the epochs) over the model's defaults, so two ways of writing one config are one key."""
    cls = predictor_class(job["model"])
    cfg = dict(job.get("config", {}))
    cfg.setdefault("torch_threads", 1)
    if cfg.get("epochs") is not None and "lr_step_epochs" not in cfg:
        cfg = {**cfg, **cls.schedule_for(cfg["epochs"])}
    config_cls = getattr(cls, "config_cls", None)
    if dataclasses.is_dataclass(config_cls):
        try:
            return dataclasses.asdict(config_cls(**cfg))
        except TypeError:  # an override the config does not take: the model's own error when it trains
            pass
    return cfg


def train_key(job: Mapping, idents: dict | None = None) -> str:
    """What determines a job's network: one key, one training. idents: dataset -> content hash memo (by id)."""
    from .. import __version__
    from ..utils.io import sha256_json

    memo = {} if idents is None else idents

    def ident(ds):
        if id(ds) not in memo:
            memo[id(ds)] = (ds, _ident(ds))  # the object kept: its id stays its own
        return memo[id(ds)][1]

    return sha256_json({"model": job["model"], "horizon": int(job["horizon"]), "config": trained_config(job),
                        "train": ident(job["train"]), "val": ident(job.get("val")), "version": __version__})[:24]


# What the trainings of this process came to: "trained" networks fitted, "from_store" found in a network
# store, "merged" jobs that shared another job's training in one submission.
TRAINING = {"trained": 0, "from_store": 0, "merged": 0}


def training_mark() -> dict:
    return dict(TRAINING)


def training_since(mark: Mapping) -> dict:
    return {k: TRAINING[k] - int(mark.get(k, 0)) for k in TRAINING}


@dataclass
class Plan:
    """Engine Jobs for training-job dicts, one per distinct network (`plan`); `store` files each result."""

    tasks: list
    members: dict  # task key -> [(job key, job dict, JobCache or None)]
    tkeys: dict  # task key -> train key
    networks: JobCache | None
    results: dict = dataclasses.field(default_factory=dict)  # (id(cache), key) -> result, for jobs without a cache

    def store(self, task: Job, result: dict) -> None:
        result = dict(result)
        rec = result.pop("trained", None)
        if rec is not None and self.networks is not None:
            self.networks.put(self.tkeys[task.key], rec)
        TRAINING["from_store" if result.pop("from_store", False) else "trained"] += 1
        TRAINING["merged"] += len(self.members[task.key]) - 1
        for key, job, cache in self.members[task.key]:
            r = dict(result, key=job.get("key"), mse={t: result["mse"][t] for t in (job.get("eval") or {})})
            r["rmse_per_step"] = {t: result["rmse_per_step"][t] for t in (job.get("eval") or {})
                                  if t in result.get("rmse_per_step", {})}
            if not (job.get("save") or job.get("save_to")):
                r.pop("artifact", None)
            if cache is not None:
                cache.put(key, r)
            else:
                self.results[(id(cache), key)] = r

    def result(self, key: str, cache: JobCache | None) -> dict:
        return cache.get(key) if cache is not None else self.results[(id(cache), key)]


def plan(entries: Sequence[tuple[str, dict, JobCache | None]], networks: JobCache | None = None,
         shared: dict | None = None) -> Plan:
    """The engine Jobs of (key, training-job dict, its stage's JobCache or None) entries: the jobs their
    cache holds are left out; jobs of one train key are one Job (the union of their evaluations); a
    network the store holds is evaluated, not trained. Each distinct dataset is one top-level payload
    value ("data0", ...), the same object in every Job (pass one `shared` dict to share across calls)."""
    shared = {} if shared is None else shared  # dataset ident -> (payload key, packed value)
    idents: dict = {}

    def name(ds):
        if ds is None:
            return None
        ident = _ident(ds)
        if ident not in shared:
            shared[ident] = (f"data{len(shared)}", _pack(ds))
        return shared[ident][0]

    groups: dict[str, list] = {}
    for key, job, cache in entries:
        if cache is not None and cache.done(key):
            continue
        try:
            tkey = train_key(job, idents)
        except (ValueError, TypeError) as exc:  # a setting the model refuses: the job fails, named, as in a worker
            raise JobError(f"job {key!r} failed: {exc}") from exc
        groups.setdefault(tkey, []).append((key, job, cache))
    tasks, members, tkeys = [], {}, {}
    for tkey, group in groups.items():
        key, first, _ = group[0]
        small = {k: v for k, v in first.items() if k not in ("train", "val", "eval", "save_to")}
        evals = {}
        for _, job, _ in group:
            evals.update({tag: name(ds) for tag, ds in (job.get("eval") or {}).items()})
        small.update(train=name(first["train"]), val=name(first.get("val")), eval=evals,
                     save=any(bool(j.get("save_to") or j.get("save")) for _, j, _ in group),
                     keep=networks is not None)
        extra, cost = {}, max(job_cost(first), 1e-9)
        if networks is not None and networks.done(tkey):
            small.update(trained="trained", keep=False)
            extra["trained"] = networks.get(tkey)
            cost = 1e-3 * cost  # an evaluation
        used = {small["train"], small["val"], *evals.values()} - {None}
        data = {n: v for n, v in shared.values() if n in used}
        tasks.append(Job(key=key, fn=JOB_FUNCTION, payload={"job": small, **data, **extra}, cost=cost))
        members[key], tkeys[key] = group, tkey
    return Plan(tasks, members, tkeys, networks)


def engine_jobs(jobs: Sequence[dict], prefix: str = "", shared: dict | None = None) -> list[Job]:
    """The engine's Jobs of training-job dicts (keys prefixed by `prefix`), one per distinct network
    (see `plan`; no network store)."""
    return plan([(prefix + str(job.get("key", i)), job, None) for i, job in enumerate(jobs)], shared=shared).tasks


def run_jobs(jobs: Sequence[dict], *, workers: int | None = None, progress: bool = True,
             desc: str = "training", engine: Engine | None = None, cache: JobCache | None = None,
             networks: JobCache | None = None) -> list[dict]:
    """Run training jobs; results in job order.

    engine: where they run (default: a LocalEngine of `workers` processes, the usable cores, made
    and closed here). cache: a JobCache that keeps each finished job (a rerun runs only the
    others). networks: the network store (a network trained by an earlier job of the same train key
    is evaluated, not trained). A job with "save_to" has its model folder written there by this
    process; its result says so in "saved" (the bytes are not kept in the returned result).
    A failing job raises engine.JobError (a RuntimeError) naming its key.
    """
    jobs = list(jobs)
    if not jobs:
        return []
    entries = [(str(job.get("key", i)), job, cache) for i, job in enumerate(jobs)]
    if len({k for k, _, _ in entries}) != len(entries):
        raise ValueError("two training jobs share a key")
    p = plan(entries, networks)
    if p.tasks:
        own = engine is None
        engine = LocalEngine(workers) if own else engine
        try:
            engine.run(p.tasks, on_result=p.store, progress=progress, desc=desc)
        finally:
            if own:
                engine.close()
    out = []
    for key, job, _ in entries:
        r = dict(p.result(key, cache))
        artifact = r.pop("artifact", None)
        if job.get("save_to"):
            unpack_folder(artifact, job["save_to"])
            r["saved"] = str(job["save_to"])
        out.append(r)
    return out
