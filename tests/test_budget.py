"""What a run costs in solver builds and trainings: the compiled solvers do not grow with the seeds,
and a network is trained once however many jobs ask for it.

The study runs tiny (40 s / 20 s of data, a fifth of the quick epochs, one velocity task and one
map) from an empty solver cache; a second run with two seeds in a new folder then finds every
solver it needs compiled already: it builds none, so `--seeds 2` builds no more than `--seeds 1`."""
from __future__ import annotations

import json

import pytest

from usv_nmpc.cli import main

TINY_STUDY = """
[data]
quick_train_duration = 40.0
quick_val_duration = 20.0

[tasks]
velocity = ["yaw"]
missions = ["star"]

[robustness]
enabled = false
"""


def _study(tmp_path, out: str, seeds: int) -> dict:
    args = ["reproduce", "--quick", "--seeds", str(seeds), "--workers", "2", "--epochs-scale", "0.2",
            "--no-progress", "--config", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / out)]
    assert main(args) == 0
    return json.loads((tmp_path / out / "results.json").read_text())


@pytest.mark.slow
def test_a_second_seed_builds_no_solver_and_the_summary_counts_them(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "solver-cache"))
    (tmp_path / "tiny.toml").write_text(TINY_STUDY)
    one = _study(tmp_path, "one", 1)["timing"]
    assert one["builds"] > 0 and one["builds"] == one["distinct"]  # each solver compiled once
    assert f"solver builds: {one['builds']} (" in capsys.readouterr().out
    two = _study(tmp_path, "two", 2)["timing"]
    assert two["builds"] == 0, two  # seed 1 flies every architecture on seed 0's solvers
    assert "solver builds: 0 (every solver from the cache)" in capsys.readouterr().out
    # every network of both seeds trained (a new folder: nothing in its network store), none twice
    assert two["training"]["trained"] == 2 * one["training"]["trained"] > 0
    assert two["training"]["from_store"] == 0
