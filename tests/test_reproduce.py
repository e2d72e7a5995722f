"""`usv-nmpc reproduce --quick` end to end: every table present, every number finite, reruns cached."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from usv_nmpc.cli import main


def _numbers(obj, path=""):
    if isinstance(obj, bool) or obj is None:
        return
    if isinstance(obj, (int, float)):
        yield path, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    assert main(["reproduce", "--out", str(out), "--quick", "--no-progress"]) == 0
    return out


def test_quick_study_writes_every_table_with_finite_numbers(quick_run):
    doc = json.loads((quick_run / "results.json").read_text())
    assert doc["quick"] is True
    fossen = doc["fossen"]
    assert set(fossen["params"]) == {f"alpha{i}" for i in range(1, 6)} | {f"beta{i}" for i in range(1, 4)} | {
        f"gamma{i}" for i in range(1, 6)}
    assert set(fossen["fit_train"]) == {"u", "v", "r"}
    for key in ("identification_mse", "velocity", "position"):
        assert key in doc, f"results.json lacks '{key}'"
    assert set(doc["identification_mse"]["5"]) == {"fossen", "msmlp", "seq2seq"}
    bad = [(p, v) for p, v in _numbers({k: doc[k] for k in ("fossen", "identification_mse", "velocity", "position")})
           if not math.isfinite(v)]
    assert not bad, f"non-finite numbers in results.json: {bad[:5]}"

    md = (quick_run / "report.md").read_text()
    assert "Quick run" in md
    for table in ("Table 4.2", "Table 4.3", "Table 4.5", "Table 4.6", "Table 4.7", "Table 4.8", "Table 4.9",
                  "Table 4.10", "Table 4.11"):
        assert table in md, f"report.md lacks {table}"
    html = (quick_run / "report.html").read_text()
    assert html.startswith("<!DOCTYPE html>") and "data:image/png;base64," in html
    assert "stages/" not in html.split("<body>")[1].split("src=")[1][:20]  # images are embedded, not linked


def test_rerun_is_cached_and_report_rebuilds(quick_run, capsys):
    before = {p: p.stat().st_mtime_ns for p in (quick_run / "stages").rglob("result.json")}
    assert main(["reproduce", "--out", str(quick_run), "--quick", "--no-progress"]) == 0
    after = {p: p.stat().st_mtime_ns for p in (quick_run / "stages").rglob("result.json")}
    assert before == after  # no stage ran again
    (quick_run / "report.md").unlink()
    assert main(["report", str(quick_run)]) == 0
    assert "Table 4.5" in (quick_run / "report.md").read_text()


def test_unreadable_dataset_stage_error_says_what_and_what_to_do(tmp_path, capsys):
    bad = tmp_path / "train.csv"
    bad.write_text("t,F_left,F_right,u,v,r,x,y\n0,0,0,0,0,0,0,0\n")
    assert main(["identify", "fossen", "--train", str(bad), "--val", str(bad), "--out", str(tmp_path / "m"),
                 "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert str(bad) in err and "psi" in err


def test_missing_compiler_is_reported_with_what_to_install(tmp_path):
    env = dict(os.environ, PATH=str(tmp_path), USV_NMPC_CACHE=str(tmp_path / "cache"))
    code = ("import sys\nfrom usv_nmpc.cli import main\n"
            f"sys.exit(main(['control', 'velocity', '--task', 'surge', '--model', 'fossen', '--horizon', '5',"
            f" '--duration', '1', '--out', {str(tmp_path / 'run')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "gcc" in proc.stderr.lower() and "install" in proc.stderr.lower(), proc.stderr[-2000:]
