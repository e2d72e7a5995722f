"""A crash in native code (acados, the C compiler, a job's worker) is one line naming what crashed
and exit 1, never a bare "Segmentation fault" (exit 139) with nothing printed."""
from __future__ import annotations

import os
import signal
import sys

import pytest

from usv_nmpc.cli import main
from usv_nmpc.control import acados_env


def test_a_native_call_that_segfaults_is_caught_in_a_child():
    with pytest.raises(acados_env.NativeCrash, match=r"acados crashed \(SIGSEGV\) creating the solver"):
        acados_env.crash_guard(lambda: os.kill(os.getpid(), signal.SIGSEGV), "creating the solver")
    acados_env.crash_guard(lambda: None, "a call that works")  # nothing to report
    acados_env.crash_guard(lambda: 1 / 0, "a Python error")  # left for the real call to raise


def test_a_build_step_that_dies_of_a_signal_names_it(tmp_path):
    cmd = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"]
    with pytest.raises(acados_env.NativeCrash) as info:
        acados_env._run(cmd, tmp_path, dict(os.environ), tmp_path / "build.log")
    assert str(info.value).startswith("building the acados solver crashed: `") and "died of SIGSEGV" in str(info.value)


def test_a_compiler_that_crashes_under_make_is_named(tmp_path):
    cmd = [sys.executable, "-c", "import sys; print('gcc: internal compiler error: Segmentation fault signal "
                                 "terminated program cc1'); sys.exit(2)"]
    with pytest.raises(acados_env.NativeCrash, match=r"crashed: the C compiler died \(gcc: internal compiler error"):
        acados_env._run(cmd, tmp_path, dict(os.environ), tmp_path / "build.log")


def test_control_whose_solver_build_crashes_is_one_line_and_exit_1(tmp_path, monkeypatch, capsys):
    """`make` (acados's build) dies of SIGSEGV: one line naming it, exit 1, nothing half-built kept."""
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "make").write_text("#!/bin/sh\nkill -SEGV $$\n")
    (fake / "make").chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "cache"))
    rc = main(["control", "velocity", "--task", "yaw", "--model", "fossen", "--horizon", "5", "--duration", "1",
               "--out", str(tmp_path / "run"), "--no-progress"])
    lines = capsys.readouterr().err.splitlines()
    assert rc == 1 and len(lines) == 1, lines
    assert lines[0].startswith("usv-nmpc: failed: NativeCrash: building the acados solver crashed: `make ")
    assert "died of SIGSEGV" in lines[0]
    assert not list((tmp_path / "cache" / "solvers" / "builds").iterdir())  # the failed build is removed
    assert not (tmp_path / "run").exists()


def test_a_pool_worker_that_segfaults_is_named_by_its_signal(tmp_path):
    """A study's stage shows this as `usv-nmpc: failed: stage '...' failed: <this line>`, exit 1."""
    from usv_nmpc.engine import Job, JobError, LocalEngine

    jobs = [Job("crashes", "engine_jobs:segfault", {}, cost=2.0),
            Job("waits", "engine_jobs:wait_at_gate", {"gate": str(tmp_path), "name": "w", "guard_s": 60.0})]
    with pytest.raises(JobError) as info, LocalEngine(2) as engine:
        engine.run(jobs, progress=False)
    text = str(info.value)
    assert text.startswith("a worker process died of SIGSEGV while the jobs ran") and "\n" not in text
    assert "unfinished: " in text and "'crashes'" in text


ORDER = """
import sys
if sys.argv[1] == "acados first":
    from usv_nmpc.control import acados_env
    acados_env.setup()
import torch
torch.manual_seed(0)
a, b = torch.randn(40, 30), torch.randn(30, 20)
gru = torch.nn.GRU(5, 32, batch_first=True)
with torch.no_grad():
    print([float((a @ b).sum()), float((a.double() @ b.double()).sum()),
           float(torch.linalg.cholesky(a.T @ a + torch.eye(30)).sum()), float(gru(torch.randn(64, 7, 5))[0].sum())])
"""


def test_torch_after_the_acados_libraries_runs_its_own_blas():
    """A process that loads a solver before it first imports torch (a flight, then a network
    evaluated or trained): torch's matrix products and Cholesky give the numbers they give with torch
    imported first, instead of running qpOASES's replacement BLAS (which acados's libraries put first
    in the process's global scope; the first float product segfaulted)."""
    import subprocess

    runs = [subprocess.run([sys.executable, "-c", ORDER, order], capture_output=True, text=True, timeout=300,
                           env={**os.environ, "OMP_NUM_THREADS": "1"}) for order in ("torch first", "acados first")]
    for r in runs:
        assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert runs[1].stdout == runs[0].stdout and runs[0].stdout.startswith("[")
