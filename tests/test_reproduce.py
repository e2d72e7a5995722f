"""`usv-nmpc reproduce --quick` end to end: every table present, every number finite, reruns cached."""
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from golden_study import STUDY_ARGS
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


def test_report_html_embeds_figures_and_renders_tables(tmp_path):
    from usv_nmpc.experiments.report.html import markdown_to_html

    (tmp_path / "stages").mkdir()
    png = b"\x89PNG\r\n\x1a\n" + b"\0" * 16
    (tmp_path / "stages" / "fig.png").write_bytes(png)
    md = ("# Report\n\n> **Quick run** (`--quick`)\n\n| model | MSE |\n|---|---:|\n| Fossen | 0.001331 |\n\n"
          "![fig.png](stages/fig.png)\n\n*What to look at.*\n\n![gone.png](stages/gone.png)\n")
    html = markdown_to_html(md, tmp_path)
    import base64

    assert f'src="data:image/png;base64,{base64.b64encode(png).decode()}"' in html  # embedded, not linked
    assert 'src="stages/gone.png"' in html  # a missing figure stays a (broken) link, not an error
    assert '<td style="text-align: right;">0.001331</td>' in html and "<th>model</th>" in html
    assert "<blockquote>" in html and "<strong>Quick run</strong>" in html and "<code>--quick</code>" in html
    assert "<em>What to look at.</em>" in html


def test_a_registered_identified_model_gets_its_own_stage_before_the_networks():
    from usv_nmpc.experiments import reproduce
    from usv_nmpc.models.fossen import FossenModel
    from usv_nmpc.models.registry import ModelInfo, register, unregister

    class DummyPhysics(FossenModel):
        name = "dummy_physics"
        info = ModelInfo(label="Dummy physics", color="tab:brown", order=40, horizon_free=True)

    register(DummyPhysics)
    try:
        stages = {s.name: s for s in reproduce.stages()}
        names = list(stages)
        assert names.index("fossen") < names.index("dummy_physics") < names.index("neural")
        for later in ("identification", "velocity", "position"):
            assert "dummy_physics" in stages[later].requires
        assert "dummy_physics" in reproduce.seeded_stages()
        assert "dummy_physics" in reproduce.seed_summary_keys()
    finally:
        unregister("dummy_physics")


def test_velocity_and_position_tables_show_any_registered_model_by_its_label():
    from usv_nmpc.experiments.stages.position import format_tables
    from usv_nmpc.experiments.stages.velocity_tables import format_velocity_tables
    from usv_nmpc.models.msmlp import MSMLP
    from usv_nmpc.models.registry import ModelInfo, register, unregister

    class Plugin(MSMLP):
        name = "plugin_net"
        info = ModelInfo(label="Plugin Net", color="tab:olive", is_network=True, default_epochs=10, order=5)

    register(Plugin)
    try:
        t = {"mean": 1.0, "median": 1.0, "max": 2.0, "prep_mean": 0.4, "solve_mean": 0.6}
        vel = {"timing_ms": {"20": {"plugin_net": t, "fossen": t}}, "fit": {"yaw": {"20": {"plugin_net": 88.0}}},
               "noisy_fit": {"surge": {"plugin_net": 81.5, "fossen": 77.0}}}
        md = format_velocity_tables(vel)
        assert "| Plugin Net | 20 | 1.000 |" in md and "| Plugin Net | 81.50 | – | – |" in md  # no saturation, thesis
        assert "| Fossen | 77.00 | – | 77.32 |" in md  # the thesis's beside ours
        assert md.index("| Plugin Net | 20") < md.index("| Fossen | 20")  # registry order
        pos = {"star": {"status": {"plugin_net": "completed"}, "completion_s": {"plugin_net": 60.0},
                        "timing_ms": {"plugin_net": {"mean": 3.0, "max": 5.0}}},
               "s": {"status": {"plugin_net": "completed"}, "mean_dist": {"plugin_net": 0.3},
                     "max_dist": {"plugin_net": 0.9}, "fit": {"plugin_net": None},
                     "timing_ms": {"plugin_net": {"mean": 3.0}}}}
        md = format_tables(pos)
        assert "| Plugin Net | 60.0 | completed | - | - |" in md
        assert "| Plugin Net | 0.3000 | 0.9000 | undefined | completed | - | - | - | - |" in md
    finally:
        unregister("plugin_net")


def test_plain_acados_timing_is_on_by_default_off_in_quick_unless_asked_and_keys_the_stage_caches(tmp_path):
    from usv_nmpc.experiments.pipeline import RunContext
    from usv_nmpc.experiments.stages.position import position_settings
    from usv_nmpc.experiments.study import resolve
    from usv_nmpc.experiments.stages.velocity import velocity_settings

    def peers(quick, **over):
        ctx = RunContext(out=tmp_path, quick=quick, options=resolve(None, over).options())
        v, p = velocity_settings(ctx)["peers"], position_settings(ctx)["peers"]
        assert v == p
        return v

    assert peers(False) == {"enabled": True, "updates": 150}
    assert peers(False, **{"study.peers": False})["enabled"] is False  # reproduce --no-peers
    assert peers(True)["enabled"] is False  # the quick run's timing is not a result
    assert peers(True, **{"study.peers": True, "study.quick_peers": True}) == {"enabled": True, "updates": 30}


def test_readme_figures_are_small_pngs_of_what_the_readme_links(tmp_path, capsys):
    import io

    import numpy as np
    from PIL import Image

    from usv_nmpc.experiments.report import readme_figures as rf
    from usv_nmpc.experiments.report.plotting import pyplot

    readme = tmp_path / "README.md"
    readme.write_text("![a](docs/results/segment_H20.png)\n![b](docs/results/s_trajectories.png)\n"
                      "![a again](docs/results/segment_H20.png)\n![other](img/x.png)\n")
    assert rf.readme_figure_names(readme) == ["segment_H20.png", "s_trajectories.png"]

    plt = pyplot()  # a busy full-size figure: noise lines defeat PNG compression
    fig, axes = plt.subplots(3, 1, figsize=(12, 9))
    rng = np.random.default_rng(0)
    for ax in axes:
        for k in range(6):
            ax.plot(np.cumsum(rng.normal(size=3000)), lw=0.6)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150)
    plt.close(fig)
    big = buf.getvalue()
    small = rf.small_png(big)
    assert len(big) > rf.MAX_BYTES >= len(small)
    im = Image.open(io.BytesIO(small))
    assert im.format == "PNG" and im.width <= rf.WIDTHS[0]
    assert rf.small_png(small) == small  # a figure already small enough is kept as drawn

    assert rf.main(str(tmp_path / "no-run"), str(readme), str(tmp_path / "out")) == 1
    assert "results.json not found" in capsys.readouterr().err and not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def quick_run(quick_study):
    """The session's quick study (conftest.py), shared with test_golden.py: one study run per suite."""
    return quick_study.out


@pytest.mark.slow
def test_quick_study_writes_every_table_with_finite_numbers(quick_run):
    doc = json.loads((quick_run / "results.json").read_text())
    assert doc["quick"] is True
    fossen = doc["fossen"]
    assert set(fossen["params"]) == {f"alpha{i}" for i in range(1, 6)} | {f"beta{i}" for i in range(1, 4)} | {
        f"gamma{i}" for i in range(1, 6)}
    assert set(fossen["fit_train"]) == {"u", "v", "r"}
    for key in ("identification_mse", "velocity", "position"):
        assert key in doc, f"results.json lacks '{key}'"
    from usv_nmpc.models.registry import available_models

    assert set(doc["identification_mse"]["5"]) == set(available_models())  # every registered model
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


def check_variants(doc: dict, md: str) -> None:
    """What the study promises of the tasks the boat can fly (control/feasible.py), beside the tasks as written."""
    from usv_nmpc.models.registry import reference_models

    v, truth = doc["velocity"], reference_models()[0]
    thesis = ("yaw", "surge", "noisy-surge", "noisy-yaw")
    variants = {f"{t}-feasible" for t in thesis} | {"noisy-surge-0.2rad", "noisy-yaw-0.2rad"}
    assert set(v["ceilings"]) == set(thesis) and set(v["variants"]["ceilings"]) == variants
    for block in (*v["ceilings"].values(), *v["variants"]["ceilings"].values()):
        assert "open_loop" in block and truth in block["truth_nmpc"]
    for task in thesis:
        assert set(v["saturation"][task][max(v["saturation"][task], key=int)]) >= {truth, *doc["identification_mse"]["5"]}
        share = v["variants"]["saturation"][f"{task}-feasible"]
        assert all(h[truth] < 0.10 for h in share.values()), (task, share)  # noiseless, the truth NMPC
    assert set(v["comparison"]) == set(thesis) and set(v["variants"]["comparison"]) == variants
    for tag in ("star", "s", "star-feasible", "s-feasible"):
        assert tag in doc["ceilings"]["maps"] and truth in doc["position"][tag]["saturation"]
    for tag in ("star-feasible", "s-feasible"):  # the maps the boat can fly: the truth NMPC rarely saturates
        assert doc["position"][tag]["saturation"][truth] < 0.10, (tag, doc["position"][tag]["saturation"])
    assert "### The tasks as written and the tasks the boat can fly" in md and "## Reading:" in md
    assert "| Model | fit [%] | saturated [%] | short of truth NMPC [%] | short of open-loop ceiling [%] | vs " in md
    assert "loss sigma 0 → noisy" in md


@pytest.mark.slow
def test_quick_study_flies_the_feasible_variants_beside_the_tasks_as_written(quick_run):
    check_variants(json.loads((quick_run / "results.json").read_text()), (quick_run / "report.md").read_text())


@pytest.mark.slow
def test_rerun_is_cached_and_report_rebuilds(quick_run, capsys):
    before = {p: p.stat().st_mtime_ns for p in (quick_run / "stages").rglob("result.json")}
    assert main([*STUDY_ARGS, "--out", str(quick_run)]) == 0  # the fixture's command, in this process
    after = {p: p.stat().st_mtime_ns for p in (quick_run / "stages").rglob("result.json")}
    assert before == after  # no stage ran again
    (quick_run / "report.md").unlink()
    assert main(["report", str(quick_run)]) == 0
    assert "Table 4.5" in (quick_run / "report.md").read_text()


def _copy_without(run: Path, dest: Path, stage: str) -> Path:
    shutil.copytree(run, dest)
    for folder in (dest / "stages").glob(f"{stage}-*"):
        shutil.rmtree(folder)
    return dest


@pytest.mark.slow
def test_unreadable_dataset_fails_its_stage_with_what_and_what_to_do(quick_run, tmp_path, capsys):
    out = _copy_without(quick_run, tmp_path / "study", "fossen")
    train = next((out / "stages").glob("data-*/train.csv"))
    lines = train.read_text().splitlines()
    lines[5] = lines[5].replace(lines[5].split(",")[3], "nan", 1)  # a non-finite surge velocity in row 6
    train.write_text("\n".join(lines) + "\n")
    assert main(["reproduce", "--out", str(out), "--quick", "--no-progress", "--no-robustness"]) == 1
    err = capsys.readouterr().err
    assert "stage 'fossen' failed" in err and str(train) in err and "row 6" in err and "'u'" in err
    assert "rerun the same command to resume" in err
    assert not list((out / "stages").glob("fossen-*"))  # no half-written stage folder


@pytest.mark.slow
def test_missing_compiler_fails_the_control_stage_with_what_to_install(quick_run, tmp_path):
    out = _copy_without(quick_run, tmp_path / "study", "velocity")
    bin_dir = tmp_path / "bin"  # a PATH with python but no compiler
    bin_dir.mkdir()
    os.symlink(sys.executable, bin_dir / "python")
    env = dict(os.environ, PATH=str(bin_dir), USV_NMPC_CACHE=str(tmp_path / "cold-cache"))
    proc = subprocess.run([sys.executable, "-m", "usv_nmpc.cli", "reproduce", "--out", str(out), "--quick",
                           "--no-progress", "--no-robustness"], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "stage 'velocity' failed" in proc.stderr
    assert "gcc" in proc.stderr and "install" in proc.stderr.lower(), proc.stderr[-2000:]
