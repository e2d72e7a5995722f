"""A stage's finished jobs on disk: a run killed at any instant (even SIGKILL) resumes with the
jobs that had not returned (`run_cached`)."""
from __future__ import annotations

import hashlib
import math
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from ..utils.io import atomic_write_bytes, atomic_write_json, read_json

if TYPE_CHECKING:  # pragma: no cover
    from .local import Engine, Job


class JobCache:
    """A stage's finished jobs in `folder`, one JSON per job (bytes values in side files).

    Each entry is written atomically (side files first, the JSON last), so a run killed at any
    instant leaves complete entries or none. Results come back as JSON types (tuples and arrays ->
    lists); floats round-trip exactly, NaN and inf included.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)

    def _stem(self, key: str) -> str:
        safe = re.sub(r"[^A-Za-z0-9_.=+-]+", "_", key).strip("._")[:80]
        return f"{safe}-{hashlib.sha256(key.encode()).hexdigest()[:12]}"

    def _file(self, key: str) -> Path:
        return self.folder / f"{self._stem(key)}.json"

    def put(self, key: str, result: Mapping[str, Any]) -> Path:
        stem, blobs = self._stem(key), []

        def encode(obj):
            if isinstance(obj, (bytes, bytearray)):
                name = f"{stem}.{len(blobs)}.bin"
                blobs.append((name, bytes(obj)))
                return {"__bytes__": name, "sha256": hashlib.sha256(obj).hexdigest()}
            if isinstance(obj, Mapping):
                return {str(k): encode(v) for k, v in obj.items()}
            if isinstance(obj, (list, tuple)):
                return [encode(v) for v in obj]
            if isinstance(obj, (np.ndarray, np.generic)):
                return encode(obj.tolist())
            if isinstance(obj, float) and not math.isfinite(obj):  # strict JSON has no NaN / inf
                return {"__float__": repr(obj)}
            return obj

        body = encode(dict(result))
        for name, data in blobs:
            atomic_write_bytes(self.folder / name, data)
        return atomic_write_json(self._file(key), {"key": key, "result": body})

    def get(self, key: str) -> dict:
        path = self._file(key)
        entry = read_json(path, "a finished job's result")
        if not isinstance(entry, dict) or entry.get("key") != key:
            raise ValueError(f"{path}: holds job '{entry.get('key') if isinstance(entry, dict) else None}', "
                             f"expected '{key}'")

        def decode(obj):
            if isinstance(obj, dict) and set(obj) == {"__bytes__", "sha256"}:
                f = self.folder / obj["__bytes__"]
                data = f.read_bytes()
                if hashlib.sha256(data).hexdigest() != obj["sha256"]:
                    raise ValueError(f"{f}: content does not match its checksum in {path}")
                return data
            if isinstance(obj, dict) and set(obj) == {"__float__"}:
                return float(obj["__float__"])
            if isinstance(obj, dict):
                return {k: decode(v) for k, v in obj.items()}
            if isinstance(obj, list):
                return [decode(v) for v in obj]
            return obj

        return decode(entry["result"])

    def done(self, key: str) -> bool:
        """True when `key` has a complete, readable entry."""
        try:
            self.get(key)
        except (OSError, ValueError):
            return False
        return True

    def keys(self) -> list[str]:
        out = []
        for f in sorted(self.folder.glob("*.json")):
            try:
                key = read_json(f).get("key")
            except (OSError, ValueError, AttributeError):
                continue
            if isinstance(key, str) and f == self._file(key):
                out.append(key)
        return out


def run_cached(engine: Engine, jobs: Sequence[Job], cache: JobCache, *, progress: bool = True, desc: str = "jobs",
               on_result: Callable[[Job, dict], object] | None = None) -> dict[str, dict]:
    """Run the jobs `cache` does not hold yet, storing each as it returns; {key: result} for all
    jobs in their order, every result as read back from the cache (the same types whether it ran
    now or earlier). on_result(job, result) is called for the jobs run now, after they are stored."""
    jobs = list(jobs)
    todo = [j for j in jobs if not cache.done(j.key)]

    def store(job, result):
        cache.put(job.key, result)
        if on_result is not None:
            on_result(job, result)

    engine.run(todo, on_result=store, progress=progress, desc=desc)
    return {j.key: cache.get(j.key) for j in jobs}


__all__ = ["JobCache", "run_cached"]
