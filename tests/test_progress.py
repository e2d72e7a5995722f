"""Progress in a log (stderr not a terminal): every long stage prints a line at least once a
minute -- jobs done out of total, rate, time left -- also while its work does not advance.
A fake clock stands in for the minutes; nothing here sleeps or times anything."""
from __future__ import annotations

import io

import pytest

from usv_nmpc.utils import progress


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


TINY_STUDY = """
[models]
compare = ["msmlp"]
[data]
quick_train_duration = 30.0
quick_val_duration = 12.0
"""


@pytest.mark.parametrize("workers", [1, 2], ids=["in-process", "pool"])
def test_the_neural_stage_in_a_log_prints_jobs_done_rate_and_time_left(tmp_path, monkeypatch, capsys, workers):
    """`reproduce > log 2>&1` printed nothing while the networks trained: progress was switched off
    whenever stderr was not a terminal. Here each look at the clock is a minute later."""
    from usv_nmpc.cli import main

    monkeypatch.setattr(progress, "_now", FakeClock(step=61.0))
    (tmp_path / "tiny.toml").write_text(TINY_STUDY)
    rc = main(["reproduce", "--quick", "--only", "neural", "--epochs-scale", "0.04", "--workers", str(workers),
               "--config", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "study")])
    err = capsys.readouterr().err
    assert rc == 0, err
    lines = err.splitlines()
    start = next(i for i, s in enumerate(lines) if "train the networks" in s.lower() or "neural" in s.lower())
    jobs = [s for s in lines[start:] if s.startswith("neural models: ")]
    assert jobs, err
    assert any("jobs 0/2" in s or "jobs 1/2" in s for s in jobs), jobs  # while the jobs run
    assert any("left" in s and "elapsed" in s for s in jobs), jobs
    assert any("jobs/min" in s for s in jobs), jobs  # the rate, once a job has finished
