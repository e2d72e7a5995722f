"""The local process pool (`LocalEngine`) and `make_engine`, which picks an engine by name."""
from __future__ import annotations

import os
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Iterator, Mapping

from .base import THREAD_ENV, Engine, JobError, call_job, drain_progress, set_progress_sink, single_thread_torch, usable_cores
from .ray_engine import RayEngine

ENGINES = ("local", "ray")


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


def _init_pool_worker(queue) -> None:
    single_thread_torch()
    set_progress_sink(lambda key, frac: queue.put_nowait((key, frac)))


def _read_all(queue) -> list:
    """Every report waiting on the queue, without blocking."""
    import queue as q

    out = []
    try:
        while True:
            out.append(queue.get_nowait())
    except (q.Empty, OSError, ValueError, EOFError):
        return out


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
            return _read_all(queue)

        batch()  # reports left over from an earlier run
        try:
            with _child_env(THREAD_ENV):  # the pool spawns its workers inside submit()
                futures = {pool.submit(call_job, j.fn, dict(j.payload), j.key): j for j in jobs}
            workers = list((getattr(pool, "_processes", None) or {}).values())  # to name a crash's signal

            def crashed() -> JobError:  # which of the unfinished jobs crashed is unknown
                left = [futures[f].key for f in futures if not f.done() or f.exception() is not None]
                names = ", ".join(f"'{k}'" for k in left[:3]) + (f" and {len(left) - 3} more" if len(left) > 3
                                                                 else "")
                return JobError(f"{_died(workers)}; unfinished: {names}")

            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                drain_progress(batch, on_progress)
                if not done and any(p.exitcode is not None for p in workers):
                    # A worker died and the pool has not said so: CPython's pool watches the workers it
                    # knew at its last wake-up, and can miss one spawned after it until another job returns.
                    raise crashed()
                for fut in done:
                    job = futures[fut]
                    try:
                        result = fut.result()
                    except BrokenProcessPool as exc:
                        raise crashed() from exc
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
            pool.shutdown(wait=False, cancel_futures=True)
        else:
            # Read the workers' progress reports while they exit: a worker whose reports fill the pipe
            # cannot flush them, and so cannot exit, unless someone reads.
            import threading

            done = threading.Event()

            def drain():
                while not done.is_set():
                    _read_all(queue)
                    done.wait(0.05)

            reader = threading.Thread(target=drain, name="usv-nmpc-progress-drain", daemon=True)
            reader.start()
            try:
                pool.shutdown(wait=True)
            finally:
                done.set()
                reader.join()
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
        import torch

        before = torch.get_num_threads()
        torch.set_num_threads(1)
        sink = set_progress_sink(on_progress)
        try:
            for job in jobs:
                try:
                    result = call_job(job.fn, dict(job.payload), job.key)
                except Exception as exc:
                    raise JobError(f"job '{job.key}' failed: {type(exc).__name__}: {exc}") from exc
                yield job, result
        finally:
            torch.set_num_threads(before)
            set_progress_sink(sink)


def _died(workers) -> str:
    """What ended a broken pool: the signal of the worker that died first (the pool then stops the
    others with SIGTERM), e.g. a segmentation fault in native code or the out-of-memory killer."""
    import signal
    import time
    from multiprocessing.connection import wait as ended

    try:  # the pool's own thread may be reaping the dead ones right now: give it a moment
        dead = set(ended([p.sentinel for p in workers], timeout=5.0))
        deadline = time.monotonic() + 2.0
        while any(p.exitcode is None for p in workers if p.sentinel in dead) and time.monotonic() < deadline:
            time.sleep(0.01)
    except (ValueError, OSError):  # a process object already closed
        pass
    codes = [p.exitcode for p in workers if p.exitcode is not None and p.exitcode < 0]
    codes = [c for c in codes if c != -signal.SIGTERM] or codes
    if not codes:
        return "a worker process ended abruptly while the jobs ran"
    try:
        name = signal.Signals(-codes[0]).name
    except ValueError:
        name = f"signal {-codes[0]}"
    return (f"a worker process died of {name} while the jobs ran (a crash in native code such as acados or "
            f"torch, or the out-of-memory killer)")


@contextmanager
def local_pool(engine: Engine | None, workers: int | None = None) -> Iterator["LocalEngine"]:
    """A pool on this machine, for work that must run here (solver builds, flights that read this
    machine's solver cache): the run's engine itself when it is a LocalEngine (its workers are up
    already: no start-up of a second pool), else a LocalEngine of `workers`, closed at the end."""
    if isinstance(engine, LocalEngine):
        yield engine
        return
    own = LocalEngine(workers)
    try:
        yield own
    finally:
        own.close()


def make_engine(name: str = "local", address: str | None = None, workers: int | None = None) -> Engine:
    """The engine named `name`: "local" (workers processes) or "ray" (cluster at address, default auto)."""
    if name == "local":
        return LocalEngine(workers)
    if name == "ray":
        return RayEngine(address or "auto", num_cpus=workers)
    raise ValueError(f"unknown engine '{name}', expected one of {', '.join(ENGINES)}")
