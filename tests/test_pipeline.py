"""The stage cache behind `reproduce`: finished work is reused, failures keep what was done."""
import json

import pytest

from usv_nmpc.experiments.pipeline import RunContext, Stage, StageError, run_stages


def _counting_stages(calls, fail_second=False, param=1):
    def first(ctx, folder):
        calls.append("first")
        (folder / "a.txt").write_text(str(param))
        return {"file": "a.txt", "value": param}

    def second(ctx, folder):
        calls.append("second")
        if fail_second:
            raise RuntimeError("boom")
        return {"double": 2 * int(ctx.path("first", "file").read_text())}

    return [Stage("first", "first", first, settings=lambda ctx: {"param": param}),
            Stage("second", "second", second, requires=("first",))]


def test_rerun_skips_finished_stages(tmp_path):
    calls = []
    res = run_stages(RunContext(out=tmp_path), _counting_stages(calls))
    assert res["second"] == {"double": 2}
    assert calls == ["first", "second"]
    res2 = run_stages(RunContext(out=tmp_path), _counting_stages(calls))
    assert calls == ["first", "second"]  # nothing ran again
    assert res2 == res


def test_changed_settings_rerun_the_stage_and_its_dependants(tmp_path):
    calls = []
    run_stages(RunContext(out=tmp_path), _counting_stages(calls, param=1))
    res = run_stages(RunContext(out=tmp_path), _counting_stages(calls, param=3))
    assert calls == ["first", "second", "first", "second"]
    assert res["second"] == {"double": 6}


def test_failed_stage_leaves_no_partial_folder_and_resumes(tmp_path):
    calls = []
    with pytest.raises(StageError, match="stage 'second' failed: boom"):
        run_stages(RunContext(out=tmp_path), _counting_stages(calls, fail_second=True))
    folders = sorted(p.name for p in (tmp_path / "stages").iterdir())
    assert len(folders) == 1 and folders[0].startswith("first-")  # no half-written 'second'
    run_stages(RunContext(out=tmp_path), _counting_stages(calls))
    assert calls == ["first", "second", "second"]  # the finished stage was not redone
    result = json.loads(next((tmp_path / "stages").glob("second-*/result.json")).read_text())
    assert result == {"double": 2}


def test_time_left_counts_training_run_ahead_of_the_stages_once(tmp_path, capsys):
    """`reproduce` trains every stage's networks ahead of the stages (seeds.submit_seed_jobs): the
    estimate after the next stage is that training's rate times the work left, not ~0 (the trained
    stages then load in no time) and not the trained stages' work over again."""
    stages = [Stage("data", "data", lambda ctx, folder: {}, weight=1.0),
              Stage("train", "train", lambda ctx, folder: {}, weight=100.0),
              Stage("fly", "fly", lambda ctx, folder: {}, weight=100.0)]
    ctx = RunContext(out=tmp_path, prerun_seconds=600.0, prerun_stages=("train",))
    run_stages(ctx, stages)
    left = [line for line in capsys.readouterr().err.splitlines() if "min left" in line]
    # 600 s for 100 + (data's ~0 s for 1) -> ~5.9 s per unit; 100 units ("fly") left: ~9.9 min
    assert len(left) == 2 and all("about 9.9 min left" in line for line in left), left
    assert "overall 50 %" in left[0] and "overall 50 %" in left[1]


def test_collecting_a_stages_jobs_does_not_repeat_the_cached_stages_it_needs(tmp_path, capsys):
    """`reproduce` collects each seeded stage's training jobs before the stages run (seeds.submit_seed_jobs),
    loading the stages they need each time: those loads print nothing; the run's own pass says "cached"."""
    from usv_nmpc.experiments.pipeline import pending_jobs

    stages = [Stage("data", "data", lambda ctx, folder: {"rows": 1}),
              Stage("train", "train", lambda ctx, folder: {}, requires=("data",), jobs=lambda ctx: [{"key": "a"}]),
              Stage("sweep", "sweep", lambda ctx, folder: {}, requires=("data",), jobs=lambda ctx: [{"key": "b"}])]
    run_stages(RunContext(out=tmp_path), stages[:1])
    capsys.readouterr()
    ctx = RunContext(out=tmp_path)
    assert pending_jobs(ctx, stages, "train") == [{"key": "a"}] and pending_jobs(ctx, stages, "sweep") == [{"key": "b"}]
    assert capsys.readouterr().err == ""
    run_stages(ctx, stages)
    assert capsys.readouterr().err.count("data: cached") == 1
