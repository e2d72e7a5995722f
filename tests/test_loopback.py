"""Every server and cluster the project starts for itself stays on loopback (127.0.0.0/8): the local
Ray (the tests' and the one a run starts with no address), serve-sim. Nothing else is a target."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from loopback import descendants, is_loopback, off_loopback

TESTS = Path(__file__).resolve().parent


def test_the_checker_tells_loopback_from_other_addresses():
    assert all(is_loopback(a) for a in ["127.0.0.1", "127.3.4.5:80", "[::1]:9090", "[::ffff:127.0.0.1]:41765"])
    assert not any(is_loopback(a) for a in ["0.0.0.0:6379", "[::]:46071", "192.0.2.2", "10.0.0.1:80"])


@pytest.mark.slow
def test_the_tests_ray_runs_on_loopback_only(ray_cluster):
    @ray_cluster.remote
    def pid():
        return os.getpid()

    worker = ray_cluster.get(pid.remote())
    assert [n["NodeManagerAddress"] for n in ray_cluster.nodes()] == ["127.0.0.1"]
    tree = [os.getpid(), *descendants(os.getpid())]
    assert worker in tree  # the check sees Ray's processes: GCS, raylet, agents, workers
    assert not off_loopback(tree), "\n".join(off_loopback(tree))


@pytest.mark.slow
@pytest.mark.parametrize("ray_first", [False, True], ids=["fresh", "ray-imported-before"])
def test_a_run_without_an_address_starts_its_ray_on_loopback_only(tmp_path, ray_first):
    """RayEngine() with no address, as `reproduce --engine ray` on a machine with no cluster; also
    when Ray was imported before the engine (Ray reads its addressing rule at import)."""
    pytest.importorskip("ray")
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent(f"""
        import json, os, sys
        os.environ.pop("RAY_ADDRESS", None)
        os.environ.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
        sys.path.insert(0, {str(TESTS)!r})
        if {ray_first}:
            import ray  # noqa: F401
        from loopback import descendants, off_loopback
        from usv_nmpc.engine import Job, RayEngine
        with RayEngine(num_cpus=1) as engine:
            out = engine.run([Job("pid", "engine_jobs:pid_job")], progress=False)
            import ray
            nodes = [n["NodeManagerAddress"] for n in ray.nodes()]
            tree = [os.getpid(), *descendants(os.getpid())]
            print(json.dumps({{"nodes": nodes, "bad": off_loopback(tree), "n": len(tree)}}))
    """))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH")) if p))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["nodes"] == ["127.0.0.1"] and got["n"] >= 4  # the driver, GCS, raylet, a worker at least
    assert not got["bad"], "\n".join(got["bad"])
