"""What crosses a process boundary in a job: datasets as plain arrays, model folders as bytes,
and the reference training job built from them."""
from __future__ import annotations

import io
import os
import tarfile
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..utils.io import atomic_directory


def pack_folder(path: str | os.PathLike) -> bytes:
    """The folder's files as an uncompressed tar in memory, byte-identical for identical files
    (sorted names, zero times and owners)."""
    path = Path(path)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for f in sorted(p for p in path.rglob("*") if p.is_file()):
            data = f.read_bytes()
            info = tarfile.TarInfo(f.relative_to(path).as_posix())
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def unpack_folder(data: bytes, dest: str | os.PathLike) -> Path:
    """Write a `pack_folder` tar to `dest`, replacing it in one rename (atomic_directory)."""
    dest = Path(dest)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar, atomic_directory(dest) as stage:
        tar.extractall(stage, filter="data")  # refuses absolute paths, "..", links out of the folder
    return dest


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
    from dataclasses import asdict, is_dataclass

    from ..models import predictor_class
    from .engine import report_progress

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
            "config": asdict(cfg) if is_dataclass(cfg) else config,
            "training": dict(getattr(model, "training", {}) or {}),
            "history": [list(row) for row in getattr(model, "history", [])],
            "artifact_hash": model.artifact_hash(), "artifact": artifact, "fit_seconds": fit_s}


__all__ = ["dataset_payload", "pack_folder", "payload_dataset", "train_predictor_job", "unpack_folder"]
