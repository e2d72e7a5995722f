"""The Ray engine: core tasks, one CPU each, on a cluster or on a Ray of this machine that stays on loopback."""
from __future__ import annotations

import os
import pickle
import re
from typing import Any

import numpy as np

from .base import (THREAD_ENV, Engine, EngineError, JobError, call_job, drain_progress, set_progress_sink,
                          single_thread_torch, usable_cores)

RAY_HINT = "pip install 'usv-nmpc[cluster]'"
SHARE_BYTES = 64 * 1024  # payload values above this go to Ray's object store once per run


def _ray_call(fn: str, key: str, sink, payload: dict, shared: tuple[str, ...], *values) -> dict:
    """The Ray task: top-level ObjectRef arguments arrive resolved, in `shared` order; progress
    goes to the driver's queue actor `sink` (fire and forget)."""
    single_thread_torch()
    set_progress_sink(None if sink is None else (lambda k, frac: sink.put_nowait((k, frac))))
    return call_job(fn, {**payload, **dict(zip(shared, values))}, key)


LOOPBACK = "127.0.0.1"
# On Linux, Ray replaces a loopback node address by the machine's interface address ("a remotely
# reachable IP") unless this is 0 when Ray is imported; then every process it starts (GCS, raylet,
# workers, agents) binds and connects on loopback only.
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


def _import_ray():
    try:
        import ray
    except ImportError:
        raise EngineError(f"engine 'ray' needs Ray, which is not installed: {RAY_HINT}") from None
    return ray


def init_local_ray(num_cpus: int, **kw):
    """Start a Ray of this machine on 127.0.0.1 only (nothing listens on another interface) and
    return the ray module. For tests and for runs that start their own Ray; a user's cluster is
    reached through `RayEngine(address)` instead, which leaves Ray's addressing alone."""
    os.environ.update(LOOPBACK_ENV)
    ray = _import_ray()
    from ray._private import ray_constants

    # Ray read the variable when it was first imported; an earlier import (a user's, a test's) read the default.
    ray_constants.ENABLE_RAY_CLUSTER = False
    ray.init(address="local", num_cpus=num_cpus, _node_ip_address=LOOPBACK, **kw)
    return ray


class RayEngine(Engine):
    """Ray core tasks, one CPU each, on the cluster at `address`.

    address "auto": $RAY_ADDRESS if set, else a Ray started for this engine on loopback only
    (`init_local_ray`: all usable cores, no dashboard) and shut down by close(). If this process is already connected
    to Ray, that connection is used. A task whose worker process dies is re-run up to
    `max_retries` times; an exception raised by the job itself is not retried. Payload values
    above 64 kB (datasets) are put in the object store once and shared by every job that holds
    the same object. runtime_env goes to ray.init (e.g. {"pip": [...]} on a cluster without the
    package installed).
    """

    name = "ray"

    def __init__(self, address: str | None = "auto", *, max_retries: int = 3, runtime_env: dict | None = None,
                 num_cpus: int | None = None):
        ray = _import_ray()
        self.max_retries = int(max_retries)
        self._owned = False
        if not ray.is_initialized():
            address = address or "auto"
            env = {"env_vars": dict(THREAD_ENV), **(runtime_env or {})}
            kw = dict(include_dashboard=False, log_to_driver=True, runtime_env=env)
            if address == "auto" and os.environ.get("RAY_ADDRESS"):
                address = os.environ["RAY_ADDRESS"]
            if address not in ("auto", "local"):
                _check_reachable(address)
            try:
                if address in ("auto", "local"):
                    init_local_ray(num_cpus or usable_cores(), **kw)
                else:
                    kw.pop("include_dashboard")
                    ray.init(address=address, **kw)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise EngineError(f"cannot connect to Ray at '{address}': {exc}") from None
            self._owned = True
        self._ray = ray
        self._task = ray.remote(_ray_call)
        self._sink = None  # queue actor for the jobs' progress reports, made on first use

    def _progress_sink(self):
        if self._sink is None:
            from ray.util.queue import Queue

            self._sink = Queue(actor_options={"num_cpus": 0})
        return self._sink

    @property
    def workers(self) -> int:
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def _iterate(self, jobs, on_progress):
        ray = self._ray
        sink = self._progress_sink() if on_progress is not None else None
        if sink is not None:
            sink.get_nowait_batch(sink.qsize())  # reports left over from an earlier run
        shared: dict[int, tuple[Any, Any]] = {}  # id(value) -> (value kept alive, ObjectRef)
        refs = {}
        for job in jobs:
            small, names, values = {}, [], []
            for k, v in job.payload.items():
                if id(v) in shared or _is_large(v):
                    if id(v) not in shared:
                        shared[id(v)] = (v, ray.put(v))
                    names.append(k)
                    values.append(shared[id(v)][1])
                else:
                    small[k] = v
            task = self._task.options(num_cpus=1, max_retries=self.max_retries, retry_exceptions=False,
                                      name=task_name(job.key))
            refs[task.remote(job.fn, job.key, sink, small, tuple(names), *values)] = job
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                if sink is not None:
                    drain_progress(lambda: sink.get_nowait_batch(sink.qsize()), on_progress)
                for ref in done:
                    job = refs[ref]
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                        raise JobError(f"job '{job.key}' failed: {type(cause).__name__}: {cause}") from exc
                    except ray.exceptions.RayError as exc:
                        raise JobError(f"job '{job.key}' failed after {self.max_retries} retries: "
                                       f"{type(exc).__name__}: {exc}") from exc
                    yield job, result
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise

    def close(self) -> None:
        if self._sink is not None and self._ray.is_initialized():
            self._sink.shutdown()
        self._sink = None
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned = False


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail in seconds, not minutes of Ray's reconnect loop, when nothing listens at host:port."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        raise EngineError(f"Ray address '{address}' must be host:port (or 'auto')")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise EngineError(f"no Ray cluster at {address} ({exc.strerror or exc}); start one with "
                          f"'ray start --head' or pass the head's address") from None


def task_name(key: str) -> str:
    # The worker's process title while the task runs is "ray::<name>"; keep it printable.
    return "job:" + re.sub(r"[^A-Za-z0-9_.=+-]+", "_", key)[:100]


def _is_large(v: Any) -> bool:
    if isinstance(v, (bytes, bytearray)):
        return len(v) > SHARE_BYTES
    if isinstance(v, np.ndarray):
        return v.nbytes > SHARE_BYTES
    if isinstance(v, (dict, list, tuple)):
        return len(pickle.dumps(v, protocol=pickle.HIGHEST_PROTOCOL)) > SHARE_BYTES
    return False
