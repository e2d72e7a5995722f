"""The command line against a new user's bad input: every bad argument gets exit 2 and one
`usv-nmpc: error:` line, no traceback, nothing written; nothing the user owns is replaced; degraded
runs exit 3; an interrupted study exits 130/143 and cleans up. No solver is built and nothing is
trained here: validation comes first, and the few runs that pass it use stand-ins."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from usv_nmpc.cli import main
from usv_nmpc.utils.io import OUTPUT_MARKER

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, p.stat().st_size) if p.is_file() else "dir"
            for p in sorted(root.rglob("*"))}


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    """cwd, HOME, the solver cache and the models folder all inside tmp_path, with some user files."""
    monkeypatch.chdir(tmp_path)
    for var, sub in (("HOME", "home"), ("USV_NMPC_CACHE", "cache"), ("USV_NMPC_MODELS", "models")):
        (tmp_path / sub).mkdir()
        monkeypatch.setenv(var, str(tmp_path / sub))
    user = tmp_path / "project"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    (user / "fossen.json").write_text("{}")  # a file of the user's where identify would write its report
    (tmp_path / "plain.csv").write_text("t,u\n0,1\n")  # a CSV that is not our dataset (no sidecar)
    (tmp_path / "broken.json").write_text('{"type": ')
    (tmp_path / "afile").write_text("x")
    (tmp_path / "emptydir").mkdir()
    (tmp_path / "dir.csv").mkdir()
    return tmp_path


@pytest.fixture
def no_heavy_work(monkeypatch):
    """Any solver build or training run fails the test: bad arguments must be refused before."""
    import usv_nmpc.control.acados_env as env
    import usv_nmpc.experiments.jobs as jobs
    import usv_nmpc.models.fossen as fossen

    def forbidden(*a, **k):
        raise AssertionError("heavy work started before the arguments were validated")

    monkeypatch.setattr(env, "get_solver", forbidden)
    monkeypatch.setattr(jobs, "train_model", forbidden)
    monkeypatch.setattr(fossen, "identify_fossen", forbidden)


VEL = ["control", "velocity", "--task", "yaw", "--model", "fossen", "--out", "run"]
POS = ["control", "position", "--out", "run"]
TRAIN = ["train", "msmlp", "--train", "plain.csv", "--horizon", "5", "--out", "m"]
BAD = [
    # collect / dataset
    ["collect", "--out", "d.csv", "--duration", "0"],
    ["collect", "--out", "d.csv", "--duration", "nan"],
    ["collect", "--out", "d.csv", "--duration", "ten"],
    ["collect", "--out", "d.csv", "--seed", "-1"],
    ["collect", "--out", "d.csv", "--noise-std", "-0.1"],
    ["collect", "--out", "d.csv", "--latency", "inf"],
    ["collect", "--out", "d.txt"],
    ["collect", "--out", "dir.csv"],
    ["collect", "--out", "afile/d.csv"],
    ["collect", "--out", "plain.csv"],  # a CSV we did not write
    ["collect", "--out", "d.csv", "--from-bag", "plain.csv"],  # not a bag
    ["collect", "--out", "d.csv", "--from-bag", "missing.bag"],
    ["collect", "--out", "d.csv", "--from-bag", "emptydir"],
    ["dataset", "check", "missing.csv"],
    ["dataset", "check", "emptydir"],
    ["dataset", "check", "broken.json"],
    ["dataset", "check", "plain.csv"],
    # identify / train / evaluate
    ["identify", "fossen", "--train", "missing.csv", "--out", "f"],
    ["identify", "fossen", "--train", "emptydir", "--out", "f"],
    ["identify", "fossen", "--train", "plain.csv", "--out", "afile"],
    ["identify", "fossen", "--train", "plain.csv", "--out", "project"],
    ["identify", "fossen", "--train", "plain.csv", "--out", "f", "--weighting", "l1"],
    ["identify", "nosuchmodel", "--train", "plain.csv", "--out", "f"],
    ["train", "fossen", "--train", "plain.csv", "--horizon", "5", "--out", "m"],  # not a network
    [*TRAIN, "--epochs", "0"],
    [*TRAIN, "--epochs", "-5"],
    [*TRAIN, "--epochs", "1.5"],
    [*TRAIN, "--horizon", "0"],
    [*TRAIN, "--width", "0"],
    [*TRAIN, "--layers", "-1"],
    [*TRAIN, "--noise-std", "nan"],
    [*TRAIN, "--seed", "-3"],
    [*TRAIN, "--threads", "0"],
    [*TRAIN[:-1], "afile"],
    [*TRAIN[:-1], "project"],
    ["train", "msmlp", "--train", "missing.csv", "--horizon", "5", "--out", "m"],
    ["train", "msmlp", "--train", "plain.csv", "--val", "emptydir", "--horizon", "5", "--out", "m"],
    ["evaluate", "--val", "missing.csv", "--models", "emptydir"],
    ["evaluate", "--val", "plain.csv", "--models", "nosuchdir"],
    ["evaluate", "--val", "plain.csv", "--models", "afile"],
    ["evaluate", "--val", "plain.csv", "--models", "emptydir", "--horizons", "0"],
    ["evaluate", "--val", "plain.csv", "--models", "emptydir", "--out", "afile"],
    ["evaluate", "--val", "plain.csv", "--models", "emptydir", "--out", "project"],
    # control
    [*VEL, "--duration", "0"],
    [*VEL, "--duration", "-1"],
    [*VEL, "--duration", "nan"],
    [*VEL, "--duration", "0.01"],  # shorter than one step
    [*VEL, "--horizon", "0"],
    [*VEL, "--horizon", "abc"],
    [*VEL, "--Q", "nan", "1", "1"],
    [*VEL, "--R", "-1", "1"],
    [*VEL, "--seed", "-1"],
    [*VEL, "--plant", "http://localhost:9090"],
    [*VEL, "--plant", "ws://localhost:99999"],
    [*VEL, "--max-stale", "2"],
    [*VEL, "--plant", "nosuchplant"],
    [*VEL, "--plant-arg", "mass"],  # not KEY=VALUE
    [*VEL, "--plant-arg", "no_such_setting=1"],
    [*VEL, "--model-dir", "nosuchdir"],
    [*VEL, "--model-dir", "afile"],
    [*VEL, "--model-dir", "emptydir"],  # no model.json in it
    [*VEL[:-1], "afile"],
    [*VEL[:-1], "project"],
    ["control", "velocity", "--task", "sideways", "--model", "fossen", "--out", "run"],
    ["control", "velocity", "--task", "yaw", "--model", "nosuchmodel", "--out", "run"],
    ["control", "velocity", "--task", "yaw", "--model", "msmlp", "--out", "run"],  # no trained model folder
    ["control", "nosuchkind"],
    [*POS, "--map", "missing.json"],
    [*POS, "--map", "broken.json"],
    [*POS, "--horizon", "0"],
    [*POS, "--noise-std", "inf"],
    [*POS, "--model", "nosuchmodel"],
    [*POS, "--max-fallbacks", "-0.1"],
    [*POS[:-1], "afile"],
    [*POS[:-1], "project"],
    # reproduce / report
    ["reproduce", "--out", "study", "--epochs-scale", "-1"],
    ["reproduce", "--out", "study", "--epochs-scale", "0"],
    ["reproduce", "--out", "study", "--epochs-scale", "nan"],
    ["reproduce", "--out", "study", "--seeds", "0"],
    ["reproduce", "--out", "study", "--workers", "0"],
    ["reproduce", "--out", "study", "--seed", "x"],
    ["reproduce", "--out", "afile"],
    ["reproduce", "--out", "project"],  # a folder of the user's, not a study
    ["report", "nosuchdir"],
    ["report", "afile"],
    ["report", "emptydir"],  # no results.json
    # serve-sim
    ["serve-sim", "--port", "70000"],
    ["serve-sim", "--port", "-1"],
    ["serve-sim", "--port", "http"],
    ["serve-sim", "--rate", "0"],
    ["serve-sim", "--rate", "nan"],
    ["serve-sim", "--latency", "-1"],
    ["serve-sim", "--max-duration", "0"],
    # top level
    ["nosuchcommand"],
]


@pytest.mark.parametrize("argv", BAD, ids=[" ".join(a) for a in BAD])
def test_bad_arguments_exit_2_with_one_clear_line_and_write_nothing(scratch, no_heavy_work, capsys, argv):
    before = _snapshot(scratch)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 2, (code, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert [line for line in lines if line.startswith("usv-nmpc: error:")] == lines[:1] and len(lines) == 1, err
    assert "Traceback" not in err + out
    assert _snapshot(scratch) == before  # nothing created, changed or deleted


# ---- sizes: past a limit (utils/limits.py), refused before anything is built ----------------------------

SIZES = [  # (argv, the option named, the limit)
    ([*VEL, "--horizon", "100000"], "--horizon 100000", "1000"),
    ([*VEL, "--duration", "100000"], "--duration 100000", "3600"),
    ([*POS, "--horizon", "5000"], "--horizon 5000", "1000"),
    (["collect", "--out", "d.csv", "--duration", "1e6"], "--duration 1e+06", "86400"),
    ([*TRAIN, "--horizon", "5000"], "--horizon 5000", "1000"),
    ([*TRAIN, "--width", "100000"], "--width 100000", "512"),
    ([*TRAIN, "--layers", "100"], "--layers 100", "16"),
    ([*TRAIN, "--epochs", "1000000"], "--epochs 1e+06", "20000"),
    ([*TRAIN, "--threads", "100000"], "--threads 100000", "256"),
    (["evaluate", "--val", "plain.csv", "--models", "emptydir", "--horizons", "5", "5000"], "--horizons 5000", "1000"),
    (["reproduce", "--out", "study", "--seeds", "50"], "--seeds 50", "20"),
    (["reproduce", "--out", "study", "--epochs-scale", "1000"], "--epochs-scale 1000", "100"),
    (["reproduce", "--out", "study", "--workers", "1000"], "--workers 1000", "64"),
    (["study", "robustness", "--out", "study", "--seeds", "50"], "--seeds 50", "20"),
]


@pytest.mark.parametrize("argv, what, limit", SIZES, ids=[" ".join(a) for a, _, _ in SIZES])
def test_a_size_past_its_limit_is_one_line_naming_it_and_the_limit(scratch, no_heavy_work, capsys, argv, what, limit):
    before = _snapshot(scratch)
    assert main(argv) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"usv-nmpc: error: {what} is above its limit of {limit} ("), err
    assert err[0].endswith("); pass --allow-large to run it anyway")
    assert _snapshot(scratch) == before


@pytest.mark.parametrize("argv", [a for a, _, _ in SIZES if a[0] in ("train", "evaluate")],
                         ids=lambda a: " ".join(a))
def test_allow_large_lets_a_size_past_its_limit(scratch, no_heavy_work, capsys, argv):
    assert main([*argv, "--allow-large"]) == 2  # on to the next check: plain.csv is no dataset
    err = capsys.readouterr().err
    assert "plain.csv" in err and "limit" not in err


def test_a_horizon_whose_solver_cannot_fit_in_memory_is_refused_even_when_allowed(scratch, no_heavy_work, capsys):
    """acados 0.2 does not check its allocations: at H = 100 000 its condensed QP would need about a
    terabyte, malloc fails and acados crashed (a segmentation fault, exit 139, nothing printed)."""
    assert main([*VEL, "--horizon", "100000", "--allow-large"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("usv-nmpc: error: --horizon 100000: an acados solver of 100000 stages")
    assert "TB of memory, more than this machine's" in line and "choose a shorter horizon" in line


def test_a_seed_out_of_range_is_refused_at_parse_time(scratch, capsys):
    """One seed range for every command: torch.manual_seed takes nothing from 2**64 on (an error once
    training has begun), and derived seeds (2s + 1, s + k) must stay below it."""
    assert main(["collect", "--out", "d.csv", "--seed", str(2**64)]) == 2
    assert "argument --seed: expected a seed in 0..4294967295" in capsys.readouterr().err


@pytest.mark.parametrize("toml, key", [
    ("[models]\nhorizons = [5, 5000]\n", "'models.horizons' 5000"),
    ("[data]\ntrain_duration = 1e6\n", "'data.train_duration' 1e+06"),
    ("[study]\npeer_updates = 100000\n", "'study.peer_updates' 100000"),
    ("[robustness]\nfull_grid = true\nnoise_stds = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]\n"
     "latencies_ms = [0.0, 50.0, 100.0, 150.0, 200.0]\ncurrents = [0.0, 0.1, 0.2, 0.3, 0.4]\n",
     "'robustness grid (points x seeds)' 450"),
])
def test_a_study_file_size_past_its_limit_names_the_key(tmp_path, no_heavy_work, capsys, toml, key):
    (tmp_path / "big.toml").write_text(toml if "robustness" not in toml else toml + "seeds = 5\n")
    assert main(["reproduce", "--out", str(tmp_path / "s"), "--config", str(tmp_path / "big.toml")]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"usv-nmpc: error: {tmp_path / 'big.toml'}: {key.split(' ')[0]}") and "above its limit" in line
    assert not (tmp_path / "s").exists()


def test_messages_name_the_argument_and_say_what_is_wrong(scratch, no_heavy_work, capsys):
    cases = {
        ("dataset", "check", "emptydir"): "emptydir is a folder, expected a file",
        (*VEL, "--duration", "0"): "argument --duration: expected a number > 0, got 0",
        (*VEL, "--duration", "nan"): "argument --duration: expected a finite number",
        (*TRAIN, "--epochs", "-5"): "argument --epochs: expected an integer > 0, got -5",
        ("reproduce", "--out", "s", "--epochs-scale", "-1"): "argument --epochs-scale: expected a number > 0",
        (*TRAIN[:-1], "project"): "project holds files usv-nmpc did not write (fossen.json, notes.txt)",
        ("identify", "fossen", "--train", "plain.csv", "--out", "project"): "fossen.json exists and is not a report",
        (*TRAIN[:-1], "afile"): "afile is an existing file, not a folder",
        ("collect", "--out", "d.csv", "--from-bag", "plain.csv"): "plain.csv is not a ROS bag",
        ("serve-sim", "--port", "70000"): "argument --port: expected a TCP port in 0..65535",
    }
    for argv, text in cases.items():
        try:
            main(list(argv))
        except SystemExit:
            pass
        err = capsys.readouterr().err
        assert text in err, (argv, err)


def _cli(*argv, cwd, timeout=120, env=None):
    e = dict(os.environ, PYTHONPATH=SRC, **(env or {}))
    return subprocess.run([sys.executable, "-m", "usv_nmpc.cli", *argv], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=e)


def test_real_process_exit_code_and_stderr(tmp_path):
    (tmp_path / "project").mkdir()
    (tmp_path / "project" / "notes.txt").write_text("mine")
    for argv in (["train", "msmlp", "--train", "nope.csv", "--horizon", "5", "--out", "m"],
                 ["control", "velocity", "--task", "yaw", "--model", "fossen", "--duration", "0", "--out", "r"],
                 ["reproduce", "--out", "project"]):
        proc = _cli(*argv, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("usv-nmpc: error:") == 1 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert "Traceback" not in proc.stderr
    assert (tmp_path / "project" / "notes.txt").read_text() == "mine"


def test_debug_shows_the_traceback(tmp_path):
    for argv in (["--debug", "report", str(tmp_path)], ["report", str(tmp_path), "--debug"]):
        proc = _cli(*argv, cwd=tmp_path)
        assert proc.returncode == 2
        assert "Traceback" in proc.stderr and "usv-nmpc: error:" in proc.stderr


def test_serve_sim_on_a_busy_port_is_one_clear_line(tmp_path):
    pytest.importorskip("twisted")
    pytest.importorskip("autobahn")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = _cli("serve-sim", "--port", str(port), "--max-duration", "1", cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == (f"usv-nmpc: error: serve-sim: port {port} is already in use (another rosbridge "
                                   f"or serve-sim?); pass --port with a free one, or --port 0 for any")


# ---- train --out never deletes the user's folder (16.1, 16.11) --------------------------------

class _FakeNetwork:
    """Stands in for a trained network: the CLI's output handling is what is tested, not training."""

    name = "msmlp"
    training = {"n_train_windows": 1, "best_epoch": 1, "epochs_run": 1, "best_val_loss": 0.5}

    def save(self, path):
        from usv_nmpc.utils.io import atomic_directory

        with atomic_directory(path) as stage:
            (stage / "model.json").write_text('{"model": "msmlp"}')
        return Path(path)


@pytest.fixture
def dataset_csv(tmp_path):
    from usv_nmpc.data.collect import collect_dataset
    from usv_nmpc.data.dataset import write_dataset

    return write_dataset(tmp_path / "train.csv", collect_dataset(30.0, 0, progress=False))


def test_train_out_a_folder_with_a_user_file_survives(tmp_path, dataset_csv, monkeypatch, capsys):
    import usv_nmpc.experiments.jobs as jobs

    calls = []
    monkeypatch.setattr(jobs, "train_model", lambda *a, **k: calls.append(1) or _FakeNetwork())
    work = tmp_path / "work"
    work.mkdir()
    (work / "analysis.ipynb").write_text("{}")
    argv = ["train", "msmlp", "--train", str(dataset_csv), "--horizon", "5", "--epochs", "1", "--out", str(work)]
    assert main(argv) == 2
    assert "work holds files usv-nmpc did not write (analysis.ipynb)" in capsys.readouterr().err
    assert calls == []  # refused before training, not after
    assert sorted(p.name for p in work.iterdir()) == ["analysis.ipynb"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train.csv", "train.json", "work"]  # nothing set aside

    new = tmp_path / "model"
    assert main([*argv[:-1], str(new)]) == 0 and (new / "model.json").is_file()
    assert main([*argv[:-1], str(new)]) == 0  # our own earlier output: replaced without --force
    assert main([*argv, "--force"]) == 0  # deliberate
    assert (work / "model.json").is_file() and not (work / "analysis.ipynb").exists()


def test_collect_replaces_its_own_dataset_but_not_a_user_csv(tmp_path, capsys):
    out = tmp_path / "d.csv"
    assert main(["collect", "--duration", "2", "--out", str(out), "--no-progress"]) == 0
    first = out.read_bytes()
    assert main(["collect", "--duration", "3", "--out", str(out), "--no-progress"]) == 0  # ours: replaced
    assert out.read_bytes() != first
    user = tmp_path / "mine.csv"
    user.write_text("t,u\n")
    assert main(["collect", "--duration", "2", "--out", str(user), "--no-progress"]) == 2
    assert "mine.csv: exists and has no usv-nmpc sidecar" in capsys.readouterr().err
    assert user.read_text() == "t,u\n"


def test_identify_writes_beside_the_networks_in_a_shared_models_folder(tmp_path, dataset_csv, monkeypatch):
    import usv_nmpc.models.fossen as fossen

    summary = {"params": {}, "method": {"criterion": "stub"}}
    monkeypatch.setattr(fossen, "identify_fossen", lambda *a, **k: (fossen.FossenModel.thesis(), summary))
    monkeypatch.setattr(fossen, "format_fossen_tables", lambda s: "")
    models = tmp_path / "models"
    (models / "msmlp-20").mkdir(parents=True)
    (models / "msmlp-20" / "model.json").write_text("{}")  # trained earlier, README's layout
    argv = ["identify", "fossen", "--train", str(dataset_csv), "--out", str(models)]
    assert main(argv) == 0 and main(argv) == 0  # the second run replaces its own fossen/ and fossen.json
    assert (models / "msmlp-20" / "model.json").read_text() == "{}"
    assert (models / "fossen" / "model.json").is_file() and json.loads((models / "fossen.json").read_text())


# ---- degraded runs (16.4) and the real-time warning (16.6) ------------------------------------

def _fake_velocity_run(stale: int, fallbacks: int, median_ms: float, n: int = 100):
    from usv_nmpc.control.loop import ClosedLoopLog

    z = np.zeros((n, 3))
    log = ClosedLoopLog(t=np.arange(n) * 0.1, nu=z, true_nu=z, eta=z, tau=np.zeros((n, 2)), ref=z,
                        prep_s=np.zeros(n), solve_s=np.zeros(n), status=np.zeros(n), failures={"qp_status": fallbacks},
                        timing_ms={}, stale_steps=stale)
    timing = {"mean": median_ms, "median": median_ms, "max": median_ms, "prep_mean": 0.0, "solve_mean": median_ms}

    def run(model, task, horizon, **kw):
        return log, {"task": task.name, "noise_std": 0.0, "fit": float("nan"), "timing_ms": timing,
                     "qp_failures": fallbacks, "failures": log.failures, "build_s": 0.0, "solver_built": False}

    return run


@pytest.mark.parametrize("stale,fallbacks,argv_extra,code", [
    (44, 0, [], 3),  # the bridge died for 44 % of the steps
    (4, 0, [], 0),  # 4 % stale: under the 5 % default
    (4, 0, ["--max-stale", "0.01"], 3),
    (0, 2, [], 3),  # solver fallbacks
    (0, 2, ["--max-fallbacks", "0.05"], 0),
])
def test_a_degraded_run_says_so_is_marked_and_exits_3(tmp_path, monkeypatch, capsys, stale, fallbacks,
                                                      argv_extra, code):
    import usv_nmpc.experiments.stages.velocity as velocity

    monkeypatch.setattr(velocity, "run_velocity_task", _fake_velocity_run(stale, fallbacks, 20.0))
    monkeypatch.setattr(velocity, "plot_velocity", lambda *a, **k: b"")
    out = tmp_path / "run"
    rc = main(["control", "velocity", "--task", "yaw", "--model", "fossen", "--out", str(out), "--no-progress",
               *argv_extra])
    err = capsys.readouterr().err
    assert rc == code, err
    text = (out / "metrics.json").read_text()
    metrics = json.loads(text)  # strict JSON: the NaN fit is null
    assert metrics["fit"] is None and "NaN" not in text and metrics["fit_note"].startswith("undefined")
    assert metrics["degraded"]["degraded"] is (code == 3)
    if code == 3:
        assert "usv-nmpc: degraded run:" in err
        assert ("44.0% of 100 steps had stale observations" in err) if stale == 44 else True
    assert metrics["stale_steps"] == stale
    assert (out / OUTPUT_MARKER).is_file()


def test_a_horizon_slower_than_ts_gets_a_warning_with_the_measured_time(tmp_path, monkeypatch, capsys):
    import usv_nmpc.experiments.stages.velocity as velocity

    monkeypatch.setattr(velocity, "run_velocity_task", _fake_velocity_run(0, 0, 1100.0))
    monkeypatch.setattr(velocity, "plot_velocity", lambda *a, **k: b"")
    assert main(["control", "velocity", "--task", "yaw", "--model", "fossen", "--out", str(tmp_path / "r"),
                 "--horizon", "1000"]) == 0
    err = capsys.readouterr().err
    assert "usv-nmpc: warning: H = 1000: time per update 1100.0 ms (median) exceeds Ts = 100 ms" in err


# ---- interrupted work (16.8) ------------------------------------------------------------------

_SLOW_STUDY = textwrap.dedent("""
    import sys, time
    import usv_nmpc.experiments.reproduce as rep
    from usv_nmpc.experiments.pipeline import Stage

    def slow(ctx, folder):
        (folder / "half.bin").write_bytes(b"x" * 1000)
        if sys.argv[2] == "slow":
            time.sleep(60)
        return {"ok": 1}

    rep.stages = lambda: [Stage("slow", "a slow stage", run=slow)]
    rep.build_report = lambda ctx, stages, results: "# report\\n"
    from usv_nmpc.cli import main
    sys.exit(main(["reproduce", "--out", sys.argv[1], "--no-progress"]))
""")


def _start_study(tmp_path, mode):
    script = tmp_path / "study.py"
    script.write_text(_SLOW_STUDY)
    # SIGINT at its default in the child: a shell starting pytest in the background ignores it, and
    # Python then keeps it ignored (no KeyboardInterrupt), which is not what a user's Ctrl-C meets
    return subprocess.Popen([sys.executable, str(script), str(tmp_path / "study"), mode], cwd=tmp_path,
                            env=dict(os.environ, PYTHONPATH=SRC), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_partial(tmp_path, proc):
    stages = tmp_path / "study" / "stages"
    for _ in range(600):
        found = list(stages.glob(".slow-*.partial/half.bin")) if stages.is_dir() else []
        if found:
            return found[0].parent
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the stage never started")


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_an_interrupted_study_exits_128_plus_signal_and_leaves_no_partial(tmp_path, sig, code):
    proc = _start_study(tmp_path, "slow")
    partial = _wait_partial(tmp_path, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "interrupted; rerun to resume" in err and "Traceback" not in err
    assert not partial.exists()


def test_a_killed_studys_partial_is_removed_by_the_next_run(tmp_path):
    proc = _start_study(tmp_path, "slow")
    partial = _wait_partial(tmp_path, proc)
    proc.kill()  # SIGKILL: no clean-up possible
    proc.communicate(timeout=60)
    assert partial.exists()
    rerun = _start_study(tmp_path, "fast")
    _, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    assert not partial.exists()
    assert f"removed {partial.name}" in err
    assert [p.name.startswith("slow-") for p in (tmp_path / "study" / "stages").iterdir()] == [True]


_GRID_STUDY = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[3])
    import usv_nmpc.experiments.reproduce as rep
    from usv_nmpc.engine import Job
    from usv_nmpc.engine.cache import run_cached
    from usv_nmpc.experiments.pipeline import Stage

    def grid(ctx, folder):  # six jobs in this order; from the fourth on each waits at the gate until it opens
        jobs = [Job(f"point {i}", "engine_jobs:ran" if i < 3 else "engine_jobs:wait_at_gate",
                    {"gate": sys.argv[2], "name": str(i)}, cost=10.0 - i) for i in range(6)]
        res = run_cached(ctx.engine, jobs, ctx.job_cache("grid"), progress=ctx.progress, desc="grid")
        return {"points": sorted(r["name"] for r in res.values())}

    rep.stages = lambda: [Stage("grid", "a grid of jobs", run=grid)]
    rep.build_report = lambda ctx, stages, results: "# report\\n"
    from usv_nmpc.cli import main
    sys.exit(main(["reproduce", "--out", sys.argv[1], "--no-progress", "--workers", "1"]))
""")


def test_an_interrupted_study_reruns_only_its_unfinished_jobs(tmp_path):
    """Ctrl-C while the fourth of six jobs runs (held at a gate, so it surely runs), then the same
    command: the three finished jobs are not run again, the other three are."""
    import engine_jobs

    gate = tmp_path / "gate"
    gate.mkdir()
    script = tmp_path / "grid_study.py"
    script.write_text(_GRID_STUDY)
    argv = [sys.executable, str(script), str(tmp_path / "study"), str(gate), str(Path(__file__).resolve().parent)]
    env = dict(os.environ, PYTHONPATH=SRC)
    proc = subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    for _ in range(6000):  # a guard against a hang, not a timing: the job signals when it runs
        if engine_jobs.started(gate, "3"):
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted; rerun to resume" in err
    assert len(list((tmp_path / "study" / "jobs").glob("grid-*/*.json"))) == 3  # the finished jobs are kept
    engine_jobs.open_gate(gate)
    rerun = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    ran = sorted(f.name.split("-")[1] for f in gate.glob("ran-*"))
    started = sorted(f.name.split("-")[1] for f in gate.glob("started-*"))
    assert ran == ["0", "1", "2"]  # once each: not again in the rerun
    assert started == ["3", "3", "4", "5"]  # the interrupted job again, the others once
    (result,) = (tmp_path / "study" / "stages").glob("grid-*/result.json")
    assert json.loads(result.read_text())["points"] == ["0", "1", "2", "3", "4", "5"]


def test_serve_sim_on_a_host_it_cannot_bind_is_one_clear_line(tmp_path):
    pytest.importorskip("twisted")
    pytest.importorskip("autobahn")
    from loopback import not_on_this_machine

    host = not_on_this_machine()  # a documentation address no interface here holds: the bind must fail
    proc = _cli("serve-sim", "--host", host, "--port", "0", "--max-duration", "1", cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"usv-nmpc: error: serve-sim: cannot listen on host '{host}'")


# ---- a failed study stage (reproduce, study robustness): one line, exit 1, what is kept --------

def _stub_reproduce(monkeypatch, fail: bool):
    import usv_nmpc.experiments.reproduce as rep
    from usv_nmpc.experiments.pipeline import StageError

    calls = []

    def reproduce(out, **kw):
        calls.append(kw)
        if fail:
            raise StageError("stage 'velocity' failed: boom\nsecond line")
        return {"summary": ["one", "two"], "wall_time_s": 1.5}

    monkeypatch.setattr(rep, "reproduce", reproduce)
    return calls


STUDIES = {"reproduce": (["reproduce"], "finished stages are kept under {out}/stages: fix the cause and rerun the "
                                        "same command to resume (--debug shows the traceback)"),
           "robustness": (["study", "robustness"], "finished grid points are kept under {out}/cache: rerun the same "
                                                   "command to resume")}


@pytest.mark.parametrize("which", sorted(STUDIES))
def test_a_failed_study_stage_is_one_line_saying_what_is_kept(tmp_path, monkeypatch, capsys, which):
    command, kept = STUDIES[which]
    _stub_reproduce(monkeypatch, fail=True)
    out = tmp_path / "s"
    assert main([*command, "--out", str(out), "--no-progress"]) == 1
    captured = capsys.readouterr()
    assert captured.err == f"usv-nmpc: failed: stage 'velocity' failed: boom; {kept.format(out=out)}\n"
    assert captured.out == "" and (out / "study.resolved.json").is_file()
    out = tmp_path / "d"
    assert main(["--debug", *command, "--out", str(out), "--no-progress"]) == 1  # --debug: the traceback too
    err = capsys.readouterr().err
    assert err.startswith(f"usv-nmpc: failed: stage 'velocity' failed: boom; {kept.format(out=out)}\n")
    assert "Traceback" in err


@pytest.mark.parametrize("which", sorted(STUDIES))
def test_a_finished_study_prints_its_summary_and_runs_the_stages_asked_for(tmp_path, monkeypatch, capsys, which):
    command, _ = STUDIES[which]
    calls = _stub_reproduce(monkeypatch, fail=False)
    out = tmp_path / "s"
    assert main([*command, "--out", str(out), "--no-progress", "--quick", "--seeds", "2"]) == 0
    assert capsys.readouterr().out == (f"  one\n  two\nresults: {out / 'results.json'}\n"
                                       f"report:  {out / 'report.html'} (and report.md)\nwall time: 1.5 s\n")
    want = {"only": ["robustness"]} if which == "robustness" else {"only": None, "seeds": 2}
    assert [{k: v for k, v in kw.items() if k != "options"} for kw in calls] == [{"quick": True, **want}]
    assert calls[0]["options"]["progress"] is False
