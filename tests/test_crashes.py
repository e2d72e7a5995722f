"""A crash in native code (acados, the C compiler, a job's worker) is one line naming what crashed
and exit 1, never a bare "Segmentation fault" (exit 139) with nothing printed."""
from __future__ import annotations

import os
import signal
import sys
import textwrap
from pathlib import Path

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


CRASH_STUDY = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[2])
    import usv_nmpc.experiments.reproduce as rep
    from usv_nmpc.engine import Job
    from usv_nmpc.engine.cache import run_cached
    from usv_nmpc.experiments.pipeline import Stage

    def grid(ctx, folder):
        jobs = [Job("crashes", "engine_jobs:segfault", {}, cost=2.0),
                Job("waits", "engine_jobs:wait_at_gate", {"gate": str(folder), "name": "w", "guard_s": 60})]
        return {"n": len(run_cached(ctx.engine, jobs, ctx.job_cache("grid"), progress=False))}

    if __name__ == "__main__":  # not in the pool's workers, which import this file too
        rep.stages = lambda: [Stage("grid", "a grid of jobs", run=grid)]
        from usv_nmpc.cli import main
        sys.exit(main(["reproduce", "--out", sys.argv[1], "--no-progress", "--workers", "2"]))
""")


def test_a_study_whose_worker_segfaults_says_so_in_one_line_and_exits_1(tmp_path):
    import subprocess

    script = tmp_path / "study.py"
    script.write_text(CRASH_STUDY)
    src = str(Path(__file__).resolve().parents[1] / "src")
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "s"), str(Path(__file__).resolve().parent)],
                          env=dict(os.environ, PYTHONPATH=src), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    (line,) = [s for s in proc.stderr.splitlines() if s.startswith("usv-nmpc:")]
    assert line.startswith("usv-nmpc: failed: stage 'grid' failed: a worker process died of SIGSEGV while the jobs "
                           "ran")
    assert "unfinished: " in line and "'crashes'" in line and "Traceback" not in proc.stderr
