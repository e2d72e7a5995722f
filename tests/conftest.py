"""Fixtures shared by several test modules."""
from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def ray_cluster():
    """A Ray of this machine on loopback only, with 2 CPUs, for the module's tests (skipped without Ray)."""
    pytest.importorskip("ray")
    from usv_nmpc.engine import init_local_ray

    # The Ray workers import test job functions (tests/engine_jobs.py) too: tests/ on their path.
    tests = str(Path(__file__).resolve().parent)
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([tests, *([old] if old else [])])
    try:
        ray = init_local_ray(2, include_dashboard=False, log_to_driver=False)
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old
    yield ray
    ray.shutdown()
