"""Job functions for the engine tests ("engine_jobs:NAME"; tests/ is on the workers' path: pool
workers inherit sys.path, the test Ray gets it in PYTHONPATH, conftest.py).

Tests that must catch a job while it runs use `wait_at_gate`: the job waits at a gate (a folder;
the test opens it by creating the file "open") instead of the test racing a sleep against the
job's end. Its payload: "gate" (the folder), "name"; optional "inner" {"fn", "payload"}: the job
run once the gate is open (its result is returned); "guard_s": a test that never opens the gate
gets {"opened": False} after this long instead of hanging (default 300 s).
"""
from __future__ import annotations

import os
import time
from pathlib import Path


def pid_job(payload) -> dict:
    """Where the job ran."""
    return {"pid": os.getpid()}


def chatty_job(payload) -> dict:
    """A job that reports its progress at every percent, as a long training does."""
    try:
        from usv_nmpc.engine import report_progress
    except ImportError:  # (for checking older code)
        from usv_nmpc.experiments.engine import report_progress

    for i in range(1, 101):
        report_progress(i / 100)
    return {"reports": 100}


def open_gate(gate: str | os.PathLike) -> None:
    (Path(gate) / "open").touch()


def started(gate: str | os.PathLike, name: str | None = None) -> list[int]:
    """PIDs of the processes that reached the gate (of job `name`, or any), oldest first."""
    files = sorted(Path(gate).glob(f"started-{name or '*'}-*"), key=lambda p: p.stat().st_mtime_ns)
    return [int(p.name.rsplit("-", 1)[1]) for p in files]


def wait_at_gate(payload: dict) -> dict:
    gate = Path(payload["gate"])
    (gate / f"started-{payload['name']}-{os.getpid()}").touch()
    deadline = time.monotonic() + float(payload.get("guard_s", 300.0))
    while not (gate / "open").exists():
        if time.monotonic() > deadline:
            return {"opened": False, "name": payload["name"]}
        time.sleep(0.01)
    inner = payload.get("inner")
    if inner:
        from usv_nmpc.engine import resolve

        return resolve(inner["fn"])(inner["payload"])
    return {"opened": True, "name": payload["name"], "pid": os.getpid()}


def ran(payload: dict) -> dict:
    """A job that returns at once and leaves a file saying it ran (folder "gate", name "name")."""
    (Path(payload["gate"]) / f"ran-{payload['name']}-{os.getpid()}").touch()
    return {"name": payload["name"]}


def segfault(payload: dict) -> dict:
    """A job whose process dies of a segmentation fault, as a crash in native code does."""
    import signal

    os.kill(os.getpid(), signal.SIGSEGV)
    return {}
