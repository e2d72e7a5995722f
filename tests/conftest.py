"""Fixtures shared by several test modules."""
from __future__ import annotations

import os
from pathlib import Path

import pytest


# `make test` runs the suite on two processes (pytest-xdist). Each file's tests stay in one process,
# so a module's shared solvers and trainings are made once; the files that share the session's quick
# study run in one process (it is made once), and so do the files that start a Ray (one local Ray at
# a time on this machine). (xdist's own `loadgroup` marks do nothing under pytest 9: it renames node
# ids, which pytest 9 no longer reads.)
SHARED_PROCESS = {
    "test_budget.py": "quick-study", "test_golden.py": "quick-study", "test_reproduce.py": "quick-study",
    "test_engine.py": "ray", "test_engine_study.py": "ray", "test_loopback.py": "ray",
}


def shared_process(nodeid: str) -> str:
    """The unit of work a test goes in: its file, or the group its file shares a process with."""
    name = nodeid.split("::", 1)[0].rsplit("/", 1)[-1]
    return SHARED_PROCESS.get(name, name)


@pytest.hookimpl(optionalhook=True)  # an xdist hook: defined only when the suite runs on several processes
def pytest_xdist_make_scheduler(config, log):
    from xdist.scheduler import LoadScopeScheduling

    class ByFileAndGroup(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return shared_process(nodeid)

    return ByFileAndGroup(config, log)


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


# The robustness grid trains and flies every model again at each point: tested on its own in
# tests/test_robustness.py, left out here (--no-robustness) to keep this run's cost.
@pytest.fixture(scope="session")
def quick_study(tmp_path_factory):
    """`usv-nmpc reproduce --quick --no-robustness --seed 0` on the built-in Heron, once per session,
    in a process of its own under the golden kernels where the machine has them (golden_study.py).
    test_reproduce.py checks its tables and reruns, test_golden.py its numbers, test_budget.py its builds
    (from an empty solver cache of its own)."""
    from golden_study import run_study

    root = tmp_path_factory.mktemp("quick-study")
    return run_study(root / "study", cache=root / "solver-cache")  # test_budget.py counts its builds
