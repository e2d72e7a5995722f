"""`reproduce --engine ray` gives the local engine's numbers; `--seeds N` submits every seed's jobs at
once and reports mean ± std in the single-seed format. Ray on the loopback only."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from usv_nmpc.cli import main
from usv_nmpc import engine as eng
from usv_nmpc.experiments.seeds import MeanStd, merge_results

QUICK_SWEEP = ["reproduce", "--quick", "--only", "sweep", "--no-progress", "--workers", "2"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory, ray_cluster):
    """The --quick sweep through the CLI on each engine; every engine.run call's job keys recorded."""
    calls: list[tuple[str, list[str]]] = []
    real = eng.Engine.run

    def run(self, jobs, **kw):
        calls.append((self.name, [j.key for j in jobs]))
        return real(self, jobs, **kw)

    mp = pytest.MonkeyPatch()
    mp.setattr(eng.Engine, "run", run)
    out = {name: tmp_path_factory.mktemp(name) for name in ("local", "ray")}
    try:
        for name, folder in out.items():
            assert main([*QUICK_SWEEP, "--out", str(folder), "--engine", name]) == 0
        single = {name: json.loads((folder / "results.json").read_text()) for name, folder in out.items()}
        n_single = len(calls)
        # Two seeds in the Ray run's folder: seed 0's stages are cached, seed 1's jobs go in one submission.
        assert main([*QUICK_SWEEP, "--out", str(out["ray"]), "--engine", "ray", "--seeds", "2"]) == 0
    finally:
        mp.undo()
    return out, single, calls[:n_single], calls[n_single:]


@pytest.mark.slow
def test_quick_sweep_on_ray_gives_the_local_engines_results(runs):
    out, single, calls, _ = runs
    local, ray = single["local"]["sweep_mse"], single["ray"]["sweep_mse"]
    assert ray == local  # every cell to the last digit
    cells = [v for m in local["mse"].values() for grid in m.values() for row in grid for v in row]
    assert cells and all(math.isfinite(v) and v > 0 for v in cells)
    assert [name for name, _ in calls] == ["local", "ray"]  # one job list per engine, each ran there
    assert calls[0][1] and sorted(calls[0][1]) == sorted(calls[1][1])
    for folder in out.values():  # the stage's job cache is gone once the stage is finished
        assert not any((folder / "jobs").iterdir())


@pytest.mark.slow
def test_two_seeds_submit_once_and_report_mean_and_std(runs):
    out, single, _, calls = runs
    # Seed 0 was cached; seed 1's sweep jobs were one submission to Ray, and nothing else ran (the
    # stage itself then found them all in its job cache).
    calls = [(name, keys) for name, keys in calls if keys]
    assert [name for name, _ in calls] == ["ray"]
    sweep = single["ray"]["sweep_mse"]
    cells = {f"sweep_mse.mse.{m}.{H}": np.ravel(g) for m, hs in sweep["mse"].items() for H, g in hs.items()}
    assert len(calls[0][1]) == sum(len(v) for v in cells.values())
    assert all(k.startswith("seed 1 sweep: ") for k in calls[0][1])

    doc = json.loads((out["ray"] / "results.json").read_text())
    assert doc["sweep_mse"] == sweep  # results.json keeps seed 0's numbers, unchanged by the second seed
    stats = doc["seeds"]
    assert stats["n"] == 2
    # results.json "seeds" holds both seeds' values of every sweep cell, seed 0's first.
    swept = {p: v for p, v in stats["values"].items() if p.startswith("sweep_mse.mse.")}
    assert swept and all(len(v) == 2 for v in swept.values())
    for path, grid in cells.items():
        assert [stats["values"][f"{path}[{i}][{j}]"][0] for i in range(len(sweep["layers"]))
                for j in range(len(sweep["widths"]))] == grid.tolist()
    md = (out["ray"] / "report.md").read_text()
    assert "**2 seeds**" in md and "seeds/sweep_H5_seeds.png" in md
    assert (out["ray"] / "seeds" / "sweep_H5_seeds.png").stat().st_size > 10_000
    # The data table in its single-seed format, each differing value as mean ± std.
    row = next(line for line in md.splitlines() if line.startswith("| train |"))
    ranges = row.split("|")[6:9]
    assert all(" ± " in r for r in ranges), row
    seed_rows = [json.loads(p.read_text())["summary"]["train"]
                 for p in sorted((out["ray"] / "stages").glob("data-*/result.json"))]
    u_max = [s["nu_max"][0] for s in seed_rows]
    assert len(u_max) == 2 and f"{np.mean(u_max):.2f} ± {np.std(u_max, ddof=1):.2f}" in ranges[0]


def test_mean_std_keeps_the_single_seed_format():
    v = MeanStd([0.001, 0.003])
    assert float(v) == pytest.approx(0.002) and v.std == pytest.approx(math.sqrt(2e-6))
    assert f"{v:.6f}" == "0.002000 ± 0.001414"
    assert f"{v:.2e}" == "2.00e-03 ± 1.41e-03"
    assert f"{MeanStd([3, 4]):d}" == "4 ± 1" and f"{MeanStd([1, 2])}" == "1, 2"  # counts and seeds
    merged = merge_results([{"mse": [1.0, 2.0], "name": "a", "n": 5, "only0": 1},
                            {"mse": [3.0, 2.0], "name": "b", "n": 5}])
    assert isinstance(merged["mse"][0], MeanStd)
    assert merged["mse"][1] == 2.0 and not isinstance(merged["mse"][1], MeanStd)
    assert merged["name"] == "a" and merged["n"] == 5 and merged["only0"] == 1


def test_a_stage_table_over_seeds_is_the_single_seed_table_with_spread():
    from usv_nmpc.experiments.stages import identification as ident
    from usv_nmpc.experiments.pipeline import RunContext

    report = {s.name: s for s in ident.stages()}["latency"].report
    seeds = [{"latencies_ms": [0.0, 50.0], "horizon": 5, "train_duration": 120.0, "val_duration": 40.0,
              "epochs": {}, "mse": {"msmlp": [0.01 * (k + 1), 0.02]}} for k in range(2)]
    ctx = RunContext(out=Path("."))
    one = report(ctx, seeds[0]).splitlines()
    both = report(ctx, merge_results(seeds)).splitlines()
    assert len(one) == len(both)
    assert "| 0 | 0.010000 |" in one and "| 0 | 0.015000 ± 0.007071 |" in both
    assert "| 50 | 0.020000 |" in one and "| 50 | 0.020000 |" in both  # the same in every seed: no ±


# `reproduce` with every job after the first three (in the order they run) held at a gate that
# stays shut (tests/engine_jobs.py): the kill always finds three stored jobs and the rest unfinished.
HELD_STUDY = """
import sys
sys.path.insert(0, {tests!r})
from usv_nmpc import engine as eng
from usv_nmpc.engine.base import ordered

real = eng.Engine.run


def run(self, jobs, **kw):
    jobs = ordered(jobs)
    held = [eng.Job(j.key, "engine_jobs:wait_at_gate", {{"gate": {gate!r}, "name": str(i),
                                                   "inner": {{"fn": j.fn, "payload": dict(j.payload)}}}}, j.cost)
            for i, j in enumerate(jobs[3:])]
    return real(self, jobs[:3] + held, **kw)


if __name__ == "__main__":  # the pool's spawned workers import this file too: they must not run the study
    eng.Engine.run = run
    from usv_nmpc.cli import main
    sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_sigkilled_study_resumes_its_stage_with_only_the_missing_jobs(runs, tmp_path):
    """SIGKILL of `reproduce` mid-sweep, then the same command: only the jobs that had not returned
    run again (the job cache under OUT/jobs survives the kill) and the numbers are unchanged."""
    import os
    import shutil
    import signal
    import subprocess
    import sys
    import time

    import engine_jobs

    out, single, _, _ = runs
    study, gate = tmp_path / "study", tmp_path / "gate"
    gate.mkdir()
    shutil.copytree(out["local"], study)  # the data stage is cached; the sweep must run again
    for folder in (study / "stages").glob("sweep-*"):
        shutil.rmtree(folder)
    script = tmp_path / "held_study.py"
    script.write_text(HELD_STUDY.format(tests=str(Path(__file__).resolve().parent), gate=str(gate)))
    cmd = [sys.executable, str(script), *QUICK_SWEEP, "--out", str(study), "--engine", "local"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 600  # a guard against a hang, not a timing
        while not (len(list((study / "jobs").glob("sweep-*/*.json"))) == 3 and engine_jobs.started(gate)):
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "three stored jobs and a held one never showed"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its pool workers (their own process group)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    kept = len(list((study / "jobs").glob("sweep-*/*.json")))
    assert kept == 3 and not list((study / "stages").glob("sweep-*/result.json"))

    calls = []
    real = eng.Engine.run

    def run(self, jobs, **kw):
        calls.extend(j.key for j in jobs)
        return real(self, jobs, **kw)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(eng.Engine, "run", run)
        assert main([*QUICK_SWEEP, "--out", str(study), "--engine", "local"]) == 0
    sweep = single["local"]["sweep_mse"]
    total = sum(len(g) * len(g[0]) for m in sweep["mse"].values() for g in m.values())
    assert len(calls) == total - kept  # only the missing jobs ran
    assert json.loads((study / "results.json").read_text())["sweep_mse"] == sweep


def test_rmse_growth_over_seeds_is_redrawn_with_its_band(tmp_path):
    from usv_nmpc.experiments.seeds import spread_figures

    def detail(scale):
        steps = [scale * 0.01 * (j + 1) for j in range(5)]
        return {"horizon": 5, "windows": 40, "mse": {"msmlp": scale * 1e-3},
                "rmse_per_step": {"msmlp": {"u": steps, "v": steps, "r": steps}}}

    seeds = [{"figures": ["rmse_growth_H5.png", "segment_H5.png"], "details": {"5": detail(s)}} for s in (1.0, 2.0)]
    merged = spread_figures({"identification": merge_results(seeds)}, tmp_path, 2)
    figs = merged["identification"]["figures"]
    assert figs[1] == "segment_H5.png"  # seed 0's example segment stays
    assert Path(figs[0]) == (tmp_path / "rmse_growth_H5_seeds.png").resolve() and Path(figs[0]).stat().st_size > 10_000


# ------------------------------------------------------------------------------------------ exit

TINY_STUDY = """
[data]
quick_train_duration = 40.0
quick_val_duration = 20.0
"""


def _session_members(sid: int) -> list[str]:
    """The processes still in session `sid` (a study started with start_new_session=True)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                out.append(f"{d.name}: {cmd[:100]}")
    return out


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["local", "ray"])
def test_a_two_seed_study_exits_and_leaves_no_process_behind(tmp_path, engine):
    """`reproduce --seeds 2` on tiny data, in its own session: exit 0 well inside the timeout, and
    nothing it started (pool workers, a local Ray) is left running."""
    import os
    import subprocess
    import sys
    import time

    (tmp_path / "tiny.toml").write_text(TINY_STUDY)
    cmd = [sys.executable, "-m", "usv_nmpc.cli", "reproduce", "--quick", "--only", "sweep", "--seeds", "2",
           "--workers", "2", "--epochs-scale", "0.2", "--no-progress", "--config", str(tmp_path / "tiny.toml"),
           "--engine", engine, "--out", str(tmp_path / "R")]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=600)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        out, err = proc.communicate()
        pytest.fail(f"the study did not exit within 600 s; last output: {(out + err)[-1500:]}")
    assert proc.returncode == 0, err[-2000:]
    assert (tmp_path / "R" / "results.json").is_file()
    deadline = time.monotonic() + 20  # a process that is exiting gets a moment
    while _session_members(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = _session_members(proc.pid)
    if left:
        os.killpg(proc.pid, 9)
    assert not left, "left running:\n" + "\n".join(left)
