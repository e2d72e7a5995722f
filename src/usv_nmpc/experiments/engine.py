"""Where the study's training jobs run: one interface, a local process pool or a Ray cluster.

A `Job` is a plain description (a key, a "package.module:function" to call, a payload of plain
data, a cost estimate). No Predictor, solver or open file crosses a process boundary: the worker
imports the function, calls it on the payload and sends back a dict (a trained model comes back
as bytes, job_payloads.pack_folder). The driver receives each result the moment its job returns
(`on_result`), so job_cache.run_cached writes it to the stage's JobCache at once and a run killed
even with SIGKILL redoes only the jobs that had not returned.

Both engines run each job in a process with one torch thread, so CPU training is bit-for-bit the
same on either (same seed, same metrics, same weights).
"""
from __future__ import annotations

import importlib
import os
import pickle
import re
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from ..utils.progress import progress_bar, show_progress

ENGINES = ("local", "ray")
RAY_HINT = "pip install 'usv-nmpc[cluster]'"
SHARE_BYTES = 64 * 1024  # payload values above this go to Ray's object store once per run


class EngineError(RuntimeError):
    """An engine that cannot start (Ray missing, no cluster at the address)."""


class JobError(RuntimeError):
    """A job that raised or whose worker kept dying; the message names the job."""


@dataclass(frozen=True, eq=False)
class Job:
    key: str  # unique within a stage; the cache entry's name
    fn: str  # "package.module:function", called as function(payload) -> dict in the worker
    payload: Mapping[str, Any] = field(default_factory=dict)  # plain data: numbers, str, lists, dicts, arrays, bytes
    cost: float = 1.0  # estimated seconds: weights the progress bar; the longest jobs start first


# ------------------------------------------------------------------------------------------ workers


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


@contextmanager
def _child_env(env: Mapping[str, str]) -> Iterator[None]:
    """os.environ with `env` while worker processes are spawned: the thread pools of OpenMP and
    BLAS read it once, when the worker first imports numpy or torch, before any initializer runs."""
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def single_thread_torch() -> None:
    """One torch / OpenMP thread in this process: parallel jobs do not oversubscribe, and CPU
    training is deterministic."""
    os.environ.update(THREAD_ENV)
    import torch

    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set (or parallel work already ran) in this process
        pass


def resolve(fn: str) -> Callable[[Mapping[str, Any]], dict]:
    module, sep, name = fn.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"job function '{fn}' must be 'package.module:function'")
    obj = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


_SINK: Callable[[str, float], object] | None = None  # where report_progress sends (key, fraction)
_RUNNING: list = [None, -1.0]  # key of the job running in this process, last fraction sent


def report_progress(fraction: float) -> None:
    """For job functions: `fraction` (0..1) of the running job is done (e.g. after each epoch).

    Moves the driver's progress bar between job completions; a no-op outside an engine's job.
    Sent at most once per percent.
    """
    key, last = _RUNNING
    if _SINK is None or key is None:
        return
    fraction = min(1.0, max(0.0, float(fraction)))
    if fraction - last >= 0.01:
        _RUNNING[1] = fraction
        try:
            _SINK(key, fraction)
        except Exception:  # progress is informative only; never fail a job over it
            pass


def call_job(fn: str, payload: Mapping[str, Any], key: str | None = None) -> dict:
    _RUNNING[:] = [key, -1.0]
    try:
        out = resolve(fn)(payload)
    finally:
        _RUNNING[:] = [None, -1.0]
    if not isinstance(out, dict):
        raise TypeError(f"job function {fn} returned {type(out).__name__}, expected a dict")
    return out


def _init_pool_worker(queue) -> None:
    global _SINK
    single_thread_torch()
    _SINK = lambda key, frac: queue.put_nowait((key, frac))  # noqa: E731


def _ray_call(fn: str, key: str, sink, payload: dict, shared: tuple[str, ...], *values) -> dict:
    """The Ray task: top-level ObjectRef arguments arrive resolved, in `shared` order; progress
    goes to the driver's queue actor `sink` (fire and forget)."""
    global _SINK
    single_thread_torch()
    _SINK = None if sink is None else (lambda k, frac: sink.put_nowait((k, frac)))
    return call_job(fn, {**payload, **dict(zip(shared, values))}, key)


def _drain(get_batch: Callable[[], list], on_progress) -> None:
    if on_progress is None:
        return
    try:
        items = get_batch()
    except Exception:  # an empty or closed queue
        return
    for key, frac in items:
        on_progress(key, frac)


# ------------------------------------------------------------------------------------------ progress


class JobBar:
    """Progress in estimated work (each job weighted by its cost): jobs done, rate and time left."""

    def __init__(self, jobs: Sequence[Job], desc: str, enabled: bool):
        self.cost = {j.key: max(float(j.cost), 1e-9) for j in jobs}
        self.frac = dict.fromkeys(self.cost, 0.0)
        self.total = sum(self.cost.values()) or 1.0
        self.n, self.done, self.t0 = len(jobs), 0, time.monotonic()
        self.shown = show_progress(enabled) and self.n > 0
        self.bar = progress_bar(total=100.0, desc=desc, unit="%", enabled=self.shown, smoothing=0.1,
                                bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]{postfix}")
        self._show()

    def advance(self, key: str, fraction: float) -> None:
        if key in self.frac and fraction > self.frac[key]:
            self.bar.update(100.0 * self.cost[key] * (fraction - self.frac[key]) / self.total)
            self.frac[key] = fraction

    def finish(self, job: Job) -> None:
        self.advance(job.key, 1.0)
        self.done += 1
        self._show()

    def _show(self) -> None:
        minutes = (time.monotonic() - self.t0) / 60.0
        rate = f", {self.done / minutes:.1f} jobs/min" if self.done and minutes > 0 else ""
        self.bar.set_postfix_str(f"jobs {self.done}/{self.n}{rate}")

    def close(self) -> None:
        self.bar.close()


# ------------------------------------------------------------------------------------------ engines


class Engine:
    """Runs jobs; `run` returns {key: result} and hands each result to on_result(job, result) the
    moment its job returns. A job that raises stops the run with JobError naming it."""

    name = "engine"

    @property
    def workers(self) -> int:
        raise NotImplementedError

    def run(self, jobs: Sequence[Job], *, on_result: Callable[[Job, dict], object] | None = None,
            on_progress: Callable[[str, float], object] | None = None, progress: bool = True,
            desc: str = "jobs") -> dict[str, dict]:
        """{key: result} of every job. on_result(job, result) runs in this process as each job
        returns; on_progress(key, fraction) as running jobs call report_progress."""
        jobs = _ordered(jobs)
        results: dict[str, dict] = {}
        bar = JobBar(jobs, desc, progress)
        watchers = [f for f in (bar.advance if bar.shown else None, on_progress) if f is not None]

        def advance(key: str, fraction: float) -> None:
            for f in watchers:
                f(key, fraction)

        try:
            for job, result in self._iterate(jobs, advance if watchers else None):
                results[job.key] = result
                if on_result is not None:
                    on_result(job, result)
                bar.finish(job)
        finally:
            bar.close()
        return results

    def _iterate(self, jobs: list[Job], on_progress: Callable[[str, float], object] | None
                 ) -> Iterator[tuple[Job, dict]]:
        """(job, result) as each job returns; on_progress(key, fraction) as running jobs report
        (None: nobody watches)."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ordered(jobs: Sequence[Job]) -> list[Job]:
    jobs = list(jobs)
    seen: set[str] = set()
    for j in jobs:
        if not isinstance(j, Job):
            raise TypeError(f"expected Job, got {type(j).__name__}")
        if j.key in seen:
            raise ValueError(f"two jobs share the key '{j.key}'")
        seen.add(j.key)
    return sorted(jobs, key=lambda j: -float(j.cost))  # longest first: the workers finish together


class LocalEngine(Engine):
    """concurrent.futures process pool on this machine (spawned workers, one torch thread each).

    workers=None: the usable cores. One worker (or one job) runs in this process (no start-up
    cost), with torch set to one thread for the call. The pool is started on the first run that
    needs it and kept for the next runs until close() (use the engine as a context manager):
    workers start and import torch once per study, not once per stage.
    """

    name = "local"

    def __init__(self, workers: int | None = None):
        if workers is not None and int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self._workers = None if workers is None else int(workers)
        self._pool = self._queue = None

    @property
    def workers(self) -> int:
        return self._workers or usable_cores()

    def _start(self):
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            ctx = multiprocessing.get_context("spawn")
            self._queue = ctx.Queue()
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                             initializer=_init_pool_worker, initargs=(self._queue,))
        return self._pool, self._queue

    def _iterate(self, jobs, on_progress):
        if not jobs:
            return
        if min(self.workers, len(jobs)) == 1:
            yield from self._in_process(jobs, on_progress)
            return
        from concurrent.futures import FIRST_COMPLETED, wait

        pool, queue = self._start()

        def batch():
            import queue as q

            out = []
            try:
                while True:
                    out.append(queue.get_nowait())
            except (q.Empty, OSError, ValueError):
                return out

        batch()  # reports left over from an earlier run
        try:
            with _child_env(THREAD_ENV):  # the pool spawns its workers inside submit()
                futures = {pool.submit(call_job, j.fn, dict(j.payload), j.key): j for j in jobs}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                _drain(batch, on_progress)
                for fut in done:
                    job = futures[fut]
                    try:
                        result = fut.result()
                    except Exception as exc:
                        raise JobError(f"job '{job.key}' failed: {type(exc).__name__}: {exc}") from exc
                    yield job, result
        except BaseException:
            # A failed job, Ctrl-C or a consumer that stopped: end the workers now instead of
            # waiting for their running jobs.
            self._stop(kill=True)
            raise

    def _stop(self, kill: bool = False) -> None:
        pool, queue, self._pool, self._queue = self._pool, self._queue, None, None
        if pool is None:
            return
        if kill:
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                proc.terminate()
        pool.shutdown(wait=not kill, cancel_futures=kill)
        queue.close()

    def close(self) -> None:
        self._stop()

    def __del__(self):  # an engine dropped without close(): its workers are idle, let them exit
        try:
            self._stop()
        except Exception:  # interpreter shutting down
            pass

    @staticmethod
    def _in_process(jobs, on_progress):
        global _SINK
        import torch

        before, sink = torch.get_num_threads(), _SINK
        torch.set_num_threads(1)
        _SINK = on_progress
        try:
            for job in jobs:
                try:
                    result = call_job(job.fn, dict(job.payload), job.key)
                except Exception as exc:
                    raise JobError(f"job '{job.key}' failed: {type(exc).__name__}: {exc}") from exc
                yield job, result
        finally:
            torch.set_num_threads(before)
            _SINK = sink


def _import_ray():
    try:
        import ray
    except ImportError:
        raise EngineError(f"engine 'ray' needs Ray, which is not installed: {RAY_HINT}") from None
    return ray


class RayEngine(Engine):
    """Ray core tasks, one CPU each, on the cluster at `address`.

    address "auto": $RAY_ADDRESS if set, else a Ray started on 127.0.0.1 for this engine (all
    usable cores, no dashboard) and shut down by close(). If this process is already connected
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
                    ray.init(address="local", num_cpus=num_cpus or usable_cores(), _node_ip_address="127.0.0.1",
                             **kw)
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
                    _drain(lambda: sink.get_nowait_batch(sink.qsize()), on_progress)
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


def make_engine(name: str = "local", address: str | None = None, workers: int | None = None) -> Engine:
    """The engine named `name`: "local" (workers processes) or "ray" (cluster at address, default auto)."""
    if name == "local":
        return LocalEngine(workers)
    if name == "ray":
        return RayEngine(address or "auto", num_cpus=workers)
    raise ValueError(f"unknown engine '{name}', expected one of {', '.join(ENGINES)}")


# The cache (job_cache.py) and the payload helpers (job_payloads.py) live in their own modules,
# which import this one: import them from there.
__all__ = ["ENGINES", "Engine", "EngineError", "Job", "JobError", "LocalEngine", "RayEngine", "make_engine",
           "report_progress", "single_thread_torch", "usable_cores"]
