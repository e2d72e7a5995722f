"""Fixtures shared by several test modules."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def ray_cluster():
    """A Ray of this machine on loopback only, with 2 CPUs, for the module's tests (skipped without Ray)."""
    pytest.importorskip("ray")
    from usv_nmpc.engine import init_local_ray

    ray = init_local_ray(2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
