"""Job functions for the engine tests ("engine_jobs:NAME"; tests/ is on the workers' path)."""
from __future__ import annotations

import os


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
