"""Files a user hands us that are not JSON: each reader names the file, and nothing is half-loaded."""
import numpy as np
import pytest

from usv_nmpc.data.dataset import Dataset, DatasetError, read_dataset, sidecar_path, write_dataset
from usv_nmpc.models import load_predictor
from usv_nmpc.models.fossen import FossenModel
from usv_nmpc.utils.io import read_json

BROKEN = '{"model": "fossen", '  # cut off mid-write


def test_read_json_names_the_file_and_what_it_should_hold(tmp_path):
    f = tmp_path / "thing.json"
    f.write_text(BROKEN)
    with pytest.raises(KeyError, match=r"thing\.json: not valid JSON, expected a widget"):
        read_json(f, "a widget", KeyError)
    f.write_bytes(b"\xff\xfe\x00")  # not text at all
    with pytest.raises(ValueError, match=r"thing\.json: not valid JSON"):
        read_json(f)
    f.write_text('{"a": [1, 2]}')
    assert read_json(f) == {"a": [1, 2]}


def test_model_mission_dataset_and_results_readers_refuse_broken_json(tmp_path):
    from usv_nmpc.control.missions import load_mission
    from usv_nmpc.experiments.reproduce import rebuild_report

    folder = FossenModel.thesis().save(tmp_path / "m")
    (folder / "model.json").write_text(BROKEN)
    with pytest.raises(ValueError, match=r"model\.json: not valid JSON, expected model metadata"):
        load_predictor(folder)
    with pytest.raises(ValueError, match=r"model\.json: not valid JSON"):
        FossenModel.load(folder)

    mission = tmp_path / "mine.json"
    mission.write_text("waypoints: [[0, 0]]")  # YAML, not JSON
    with pytest.raises(ValueError, match=r"mine\.json: not valid JSON, expected a mission"):
        load_mission(mission)

    t = np.arange(50) * 0.1
    ds = Dataset(t=t, tau=np.zeros((50, 2)), nu=np.zeros((50, 3)), eta=np.zeros((50, 3)))
    csv = write_dataset(tmp_path / "d.csv", ds)
    sidecar_path(csv).write_text(BROKEN)
    with pytest.raises(DatasetError, match=r"not valid JSON, expected the dataset's sidecar"):
        read_dataset(csv)

    out = tmp_path / "results"
    out.mkdir()
    (out / "results.json").write_text(BROKEN)
    with pytest.raises(ValueError, match=r"results\.json: not valid JSON"):
        rebuild_report(out)


# ---- output safety ---------------------------------------------------------------------------
import json
import os
import subprocess
import sys

from usv_nmpc.utils.errors import OutputError
from usv_nmpc.utils.io import (OUTPUT_MARKER, atomic_directory, atomic_write_json, check_output_dir,
                               clean_stale_partials, dumps_json)


def _write_run(folder, text="new"):
    with atomic_directory(folder) as stage:
        (stage / "result.txt").write_text(text)
        (stage / "sub").mkdir()
        (stage / "sub" / "x.csv").write_text("1\n")


def test_a_folder_with_a_user_file_is_never_replaced(tmp_path):
    project = tmp_path / "project"
    project.mkdir()
    (project / "thesis.tex").write_text("years of work")
    with pytest.raises(OutputError, match=r"project holds files usv-nmpc did not write \(thesis\.tex\).*--force"):
        _write_run(project)
    assert (project / "thesis.tex").read_text() == "years of work"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["project"]  # no staging folder left behind


def test_our_own_earlier_output_is_replaced_and_an_added_file_protects_it(tmp_path):
    out = tmp_path / "run"
    _write_run(out, "first")
    assert json.loads((out / OUTPUT_MARKER).read_text())["entries"] == ["result.txt", "sub", "sub/x.csv"]
    _write_run(out, "second")  # our own output: replaced
    assert (out / "result.txt").read_text() == "second"
    (out / "sub" / "my_notes.txt").write_text("mine")  # the user adds a file to our folder
    with pytest.raises(OutputError, match=r"sub/my_notes\.txt"):
        _write_run(out, "third")
    assert (out / "sub" / "my_notes.txt").read_text() == "mine"
    assert (out / "result.txt").read_text() == "second"


def test_force_replaces_deliberately_and_an_empty_folder_needs_no_force(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    _write_run(out)  # empty: nothing to lose
    (out / "keep.txt").write_text("x")
    with atomic_directory(out, force=True) as stage:
        (stage / "result.txt").write_text("forced")
    assert sorted(p.name for p in out.iterdir()) == sorted([OUTPUT_MARKER, "result.txt"])


def test_an_existing_file_is_never_turned_into_a_folder(tmp_path):
    f = tmp_path / "data.csv"
    f.write_text("t,u\n")
    for force in (False, True):
        with pytest.raises(OutputError, match=r"data\.csv is an existing file, not a folder"):
            _write_run(f) if not force else atomic_directory(f, force=True).__enter__()
    assert f.read_text() == "t,u\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]


def test_unusable_output_paths_are_refused_before_any_work(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match=r"is not a folder"):
        check_output_dir(tmp_path / "file" / "out")
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            with pytest.raises(OutputError, match=r"permission denied"):
                check_output_dir(ro / "new")
        finally:
            ro.chmod(0o755)
    assert check_output_dir(tmp_path / "a" / "b" / "c") == tmp_path / "a" / "b" / "c"  # creatable


def test_every_json_we_write_is_strict(tmp_path):
    doc = {"fit": float("nan"), "t": np.array([1.0, np.inf]), "n": np.float64(-np.inf), "ok": np.int64(3)}
    text = dumps_json(doc)
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict constant {c}")) == {
        "fit": None, "t": [1.0, None], "n": None, "ok": 3}
    atomic_write_json(tmp_path / "m.json", doc)
    assert "NaN" not in (tmp_path / "m.json").read_text() and "Infinity" not in (tmp_path / "m.json").read_text()


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_partial_whose_process_is_gone_is_removed_a_live_one_kept(tmp_path):
    dead = tmp_path / f".fossen-abc.pid{_dead_pid()}.x1y2.partial"
    live = tmp_path / f".neural-def.pid{os.getpid()}.q9.partial"
    for d in (dead, live):
        d.mkdir()
        (d / "half.pt").write_text("")
    finished = tmp_path / "fossen-abc"
    finished.mkdir()
    assert clean_stale_partials(tmp_path) == [dead]
    assert not dead.exists() and live.exists() and finished.exists()


def test_a_kill_between_the_two_renames_puts_the_old_version_back(tmp_path):
    old = tmp_path / f".run.old-{_dead_pid()}"
    old.mkdir()
    (old / "result.txt").write_text("previous")
    clean_stale_partials(tmp_path)
    assert (tmp_path / "run" / "result.txt").read_text() == "previous"


def test_the_stage_runner_cleans_partials_of_a_killed_run(tmp_path):
    from usv_nmpc.experiments.pipeline import RunContext, Stage, run_stages

    stages = tmp_path / "stages"
    stages.mkdir()
    left = stages / f".data-123456789abc.pid{_dead_pid()}.zz.partial"
    left.mkdir()
    res = run_stages(RunContext(out=tmp_path), [Stage("data", "data", run=lambda ctx, folder: {"rows": 1})])
    assert res["data"] == {"rows": 1}
    assert not left.exists()
    assert not [p for p in stages.iterdir() if p.name.endswith(".partial")]


def test_a_killed_solver_build_is_removed_and_never_loaded(tmp_path):
    from usv_nmpc.control.acados_env import BUILDING, clean_stale_builds

    builds = tmp_path / "solvers" / "builds"
    killed, running, complete = (builds / f"abc-{n}" for n in ("killed", "running", "complete"))
    for d in (killed, running, complete):
        d.mkdir(parents=True)
        (d / "libacados_ocp_solver_x.so").write_bytes(b"half")
    (killed / BUILDING).write_text(str(_dead_pid()))
    (running / BUILDING).write_text(str(os.getpid()))
    assert clean_stale_builds(builds) == [killed]
    assert running.exists() and complete.exists()


# ------------------------------------------------------------------ progress in a log (not a terminal)
def test_progress_in_a_log_is_plain_lines_with_rate_and_time_left(monkeypatch, capsys):
    import io

    from usv_nmpc.utils.progress import LogLines, progress_bar

    out = io.StringIO()
    bar = LogLines(total=4, desc="training", unit="epoch", every=1e-9, stream=out)
    for _ in range(2):
        bar.update(1)
    bar.set_postfix(val="1.2e-03")
    bar.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue() and len(lines) == 4  # 2 updates, 1 postfix, 1 closing line
    assert lines[1].startswith("training: 2/4 epoch (50%)")
    assert "epoch/s" in lines[1] or "epoch/min" in lines[1]
    assert "left" in lines[1] and "elapsed" in lines[1]
    assert "val=1.2e-03" in lines[2] and lines[3].endswith(tuple("0123456789")) and "done in" in lines[3]

    # under pytest stderr is no terminal: a log bar, silent for work shorter than the interval
    monkeypatch.setenv("USV_NMPC_LOG_EVERY", "60")
    bar = progress_bar(range(3), desc="quick", unit="step")
    assert isinstance(bar, LogLines) and list(bar) == [0, 1, 2]
    assert capsys.readouterr().err == ""
    assert not isinstance(progress_bar(total=3, enabled=False), LogLines)  # asked for none: none
