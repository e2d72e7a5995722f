"""Where a study's jobs run: one interface, a local process pool or a Ray cluster. It knows no study.

A `Job` is a plain description (a key, a "package.module:function" to call, a payload of plain
data, a cost estimate). No Predictor, solver or open file crosses a process boundary: the worker
imports the function, calls it on the payload and sends back a dict (a trained model comes back
as bytes, `payloads.pack_folder`). The driver receives each result the moment its job returns
(`on_result`), so `cache.run_cached` writes it to the stage's `JobCache` at once and a run killed
even with SIGKILL redoes only the jobs that had not returned.

Both engines run each job in a process with one torch thread, so CPU training is bit-for-bit the
same on either (same seed, same metrics, same weights).

Modules: `base` (Job, the Engine interface, the worker side, the progress bar), `local` (the
process pool, `make_engine`), `ray_engine` (Ray), `cache` (JobCache, run_cached), `payloads`
(folders as bytes).
"""
from .base import (THREAD_ENV, Engine, EngineError, Job, JobBar, JobError, call_job, drain_progress, report_progress,
                   resolve, set_progress_sink, single_thread_torch, usable_cores)
from .local import ENGINES, LocalEngine, local_pool, make_engine
from .ray_engine import LOOPBACK, RAY_HINT, SHARE_BYTES, RayEngine, init_local_ray, task_name

__all__ = ["ENGINES", "LOOPBACK", "RAY_HINT", "SHARE_BYTES", "THREAD_ENV", "Engine", "EngineError", "Job", "JobBar", "JobError",
           "LocalEngine", "RayEngine", "call_job", "drain_progress", "init_local_ray", "make_engine", "report_progress", "resolve",
           "local_pool", "set_progress_sink", "single_thread_torch", "task_name", "usable_cores"]
