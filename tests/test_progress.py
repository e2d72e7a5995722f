"""Progress in a log (stderr not a terminal): every long stage prints a line at least once a
minute -- jobs done out of total, rate, time left -- also while its work does not advance.
A fake clock stands in for the minutes; nothing here sleeps or times anything."""
from __future__ import annotations

import io
import sys
import threading
from pathlib import Path

import pytest

from usv_nmpc.engine import Job, LocalEngine
from usv_nmpc.utils import progress

import engine_jobs


class FakeClock:
    def __init__(self, step: float = 0.0):
        self.t, self.step = 1000.0, step

    def __call__(self) -> float:
        self.t += self.step  # step > 0: every look at the clock is `step` seconds later
        return self.t


def test_a_bar_in_a_log_prints_its_line_on_time_even_when_nothing_advances():
    clock, out = FakeClock(), io.StringIO()
    bar = progress.LogLines(total=10, desc="fit", unit="epoch", every=60.0, stream=out, clock=clock)
    clock.t += 59.0
    bar.update(2)
    bar.tick()
    assert out.getvalue() == ""  # work shorter than a minute prints nothing
    clock.t += 2.0
    bar.tick()  # the ticker's look: no update since, the line comes anyway
    (line,) = out.getvalue().splitlines()
    assert line.startswith("fit: 2/10 epoch (20%)") and "epoch/min" in line and "1:01 elapsed" in line
    assert "~4:04 left" in line
    clock.t += 30.0
    bar.tick()
    assert len(out.getvalue().splitlines()) == 1  # at most one line a minute
    clock.t += 31.0
    bar.tick()
    assert len(out.getvalue().splitlines()) == 2
    bar.close()
    assert out.getvalue().splitlines()[-1].startswith("fit: 2/10 epoch (20%), done in 2:02")
    bar.tick()
    assert len(out.getvalue().splitlines()) == 3  # a closed bar is silent


def test_every_open_bar_in_a_log_is_watched_by_the_ticker(monkeypatch):
    monkeypatch.setenv("USV_NMPC_LOG_EVERY", "60")
    bar = progress.progress_bar(total=3, desc="runs")  # stderr is no terminal under pytest
    assert isinstance(bar, progress.LogLines)
    assert bar in progress._Ticker._bars and progress._Ticker._thread.is_alive()
    bar.close()
    monkeypatch.setenv("USV_NMPC_LOG_EVERY", "0")  # never: no line, nothing to watch
    quiet = progress.progress_bar(total=3, desc="runs")
    assert quiet not in progress._Ticker._bars
    quiet.close()


class _Gatekeeper(io.StringIO):
    """stderr that opens the jobs' gate when the progress ticker (not the work) prints a line."""

    def __init__(self, gate: Path):
        super().__init__()
        self.gate = gate

    def write(self, s: str) -> int:
        if threading.current_thread().name == progress.TICKER_NAME and "jobs 0/2" in s:
            engine_jobs.open_gate(self.gate)
        return super().write(s)


@pytest.mark.parametrize("workers", [1, 2], ids=["in-process", "pool"])
def test_jobs_that_report_nothing_still_get_their_line_a_minute(tmp_path, monkeypatch, workers):
    """The jobs wait at a gate that only a line printed by the ticker opens: they end only if the
    bar spoke while they were silent (in this process, or in pool workers)."""
    monkeypatch.setattr(progress, "_now", FakeClock(step=61.0), raising=False)
    err = _Gatekeeper(tmp_path)
    monkeypatch.setattr(sys, "stderr", err)
    jobs = [Job(f"silent {i}", "engine_jobs:wait_at_gate", {"gate": str(tmp_path), "name": str(i), "guard_s": 120.0})
            for i in range(2)]
    with LocalEngine(workers) as engine:
        results = engine.run(jobs, desc="silent jobs")
    assert all(r["opened"] for r in results.values()), err.getvalue()
    lines = err.getvalue().splitlines()
    assert any(s.startswith("silent jobs: 0%") and "jobs 0/2" in s and "elapsed" in s for s in lines), lines
    assert any("jobs 2/2" in s and "jobs/min" in s for s in lines), lines  # the rate once jobs are done


GRID_STUDY = """
from usv_nmpc.engine import Job
from usv_nmpc.engine.cache import run_cached
from usv_nmpc.experiments.pipeline import Stage


def grid(ctx, folder):
    jobs = [Job(f"point {i}", "engine_jobs:ran", {"gate": str(folder), "name": str(i)}) for i in range(3)]
    res = run_cached(ctx.engine, jobs, ctx.job_cache("grid"), progress=ctx.progress, desc="grid points")
    return {"points": len(res)}
"""


@pytest.mark.parametrize("flag", [[], ["--no-progress"]], ids=["default", "no-progress"])
def test_reproduce_in_a_log_prints_its_stages_progress(tmp_path, monkeypatch, capsys, flag):
    """`reproduce > log 2>&1` printed nothing while the neural stage trained: the command switched
    progress off whenever stderr was not a terminal. A stage's jobs through the run's engine, each
    look at the clock a minute later."""
    import usv_nmpc.experiments.reproduce as rep
    from usv_nmpc.cli import main

    space: dict = {}
    exec(GRID_STUDY, space)
    monkeypatch.setattr(rep, "stages", lambda: [space["Stage"]("grid", "a grid of jobs", run=space["grid"])])
    monkeypatch.setattr(rep, "build_report", lambda ctx, stages, results: "# report\n")
    monkeypatch.setattr(progress, "_now", FakeClock(step=61.0), raising=False)
    assert main(["reproduce", "--out", str(tmp_path / "study"), "--workers", "1", *flag]) == 0
    lines = [s for s in capsys.readouterr().err.splitlines() if s.startswith("grid points: ")]
    if flag:
        assert lines == []
    else:
        assert any("jobs 1/3" in s and "jobs/min" in s and "left" in s for s in lines), lines
