"""Engine job functions for tests that must catch a job while it runs: the job waits at a gate
(a folder; the test opens it by creating the file "open") instead of the test racing a sleep
against the job's end. Importable in pool and Ray workers (tests/ on their path); imports
nothing heavy.

Payload of `wait_at_gate`: "gate" (the folder), "name"; optional "inner" {"fn", "payload"}: the
job run once the gate is open (its result is returned); "guard_s": a test that never opens the
gate gets {"opened": False} after this long instead of hanging (default 300 s).
"""
from __future__ import annotations

import os
import time
from pathlib import Path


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
