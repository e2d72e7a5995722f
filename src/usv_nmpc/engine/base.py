"""The job engines' common ground: a `Job`, the `Engine` interface with its progress bar, and
what a worker process runs (call_job, report_progress, one torch thread). The local pool is in
local.py, the Ray engine in ray_engine.py; import any of them from the package."""
from __future__ import annotations

import importlib
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, Sequence

from ..utils.progress import progress_bar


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


def set_progress_sink(sink: Callable[[str, float], object] | None) -> Callable[[str, float], object] | None:
    """Where report_progress sends (key, fraction) in this process; returns the previous sink."""
    global _SINK
    before, _SINK = _SINK, sink
    return before


def drain_progress(get_batch: Callable[[], list], on_progress) -> None:
    """Read every waiting progress report, handing each to on_progress (None: dropped). Reports are
    read even when nobody watches: a worker whose queue nobody reads fills its pipe and then
    cannot exit."""
    try:
        items = get_batch()
    except Exception:  # an empty or closed queue
        return
    if on_progress is not None:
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
        self.shown = bool(enabled) and self.n > 0  # a bar on a terminal, a line a minute in a log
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
        jobs = ordered(jobs)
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


def ordered(jobs: Sequence[Job]) -> list[Job]:
    jobs = list(jobs)
    seen: set[str] = set()
    for j in jobs:
        if not isinstance(j, Job):
            raise TypeError(f"expected Job, got {type(j).__name__}")
        if j.key in seen:
            raise ValueError(f"two jobs share the key '{j.key}'")
        seen.add(j.key)
    return sorted(jobs, key=lambda j: -float(j.cost))  # longest first: the workers finish together

