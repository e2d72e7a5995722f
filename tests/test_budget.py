"""What a run costs in solver builds and trainings: the compiled solvers do not grow with the seeds,
and a network is trained once however many jobs ask for it.

The session's quick study (seed 0, conftest.py) starts from an empty solver cache and compiles each
solver it needs once; a tiny study (40 s / 20 s of data, a fifth of the quick epochs, one velocity task
and one map) with two seeds in a new folder then finds every solver it needs compiled already: it
builds none, so `--seeds 2` builds no more than `--seeds 1`."""
from __future__ import annotations

import json

import numpy as np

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
def test_a_second_seed_builds_no_solver_and_the_summary_counts_them(quick_study, tmp_path, monkeypatch, capsys):
    one = quick_study.timing  # seed 0, from an empty solver cache (conftest.py)
    assert one["builds"] > 0 and one["builds"] == one["distinct"], one  # each solver compiled once
    assert f"solver builds: {one['builds']} (" in quick_study.stdout
    monkeypatch.setenv("USV_NMPC_CACHE", str(quick_study.cache))
    (tmp_path / "tiny.toml").write_text(TINY_STUDY)
    two = _study(tmp_path, "two", 2)["timing"]
    assert two["builds"] == 0, two  # seed 1 flies every architecture on seed 0's solvers
    assert "solver builds: 0 (every solver from the cache)" in capsys.readouterr().out
    # every network of both seeds trained (a new folder: nothing in its network store), none twice
    assert two["training"]["trained"] == 2 * one["training"]["trained"] > 0
    assert two["training"]["from_store"] == 0


def _fly(peer, n: int = 25) -> np.ndarray:
    """n updates of a peer on a fixed velocity sequence and a turning reference: its thrusts (n, 2)."""
    rng = np.random.default_rng(3)
    ref = np.tile([0.8, 0.0, 0.2], (peer.horizon + 1, 1))
    out = []
    for k in range(n):
        nu = np.array([0.5 + 0.01 * k, 0.0, 0.05]) + 0.01 * rng.normal(size=3)
        out.append(peer(nu, ref))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("make", ["seq2seq", "msmlp"])
def test_plain_acados_peers_share_one_solver_per_architecture_and_fly_their_own_numbers(make, tmp_path, monkeypatch):
    """Two networks of one architecture: the second loads the first's plain-acados solver (their numbers
    are parameters) and flies what the same peer with its numbers compiled in flies."""
    import torch

    from usv_nmpc.config import THRUST_MAX, THRUST_MIN, TS
    from usv_nmpc.control.options import VelocityOcpOptions
    from usv_nmpc.experiments.peers import plain_acados
    from usv_nmpc.experiments.peers.timing import _velocity_options
    from usv_nmpc.models.registry import predictor_class

    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "cache"))
    H = 3

    def net(seed):
        torch.manual_seed(seed)
        kw = {"width": 8, "head_hidden": 6} if make == "seq2seq" else {"width": 8, "layers": 1, "horizon": H}
        m = predictor_class(make)(epochs=1, **kw)
        m._set_net(m.build_net(m.architecture()))
        return m

    opts = _velocity_options(VelocityOcpOptions(horizon=H, thrust_min=THRUST_MIN, thrust_max=THRUST_MAX))
    a, b = net(0), net(1)
    pa = plain_acados.PlainAcados(a, H, opts, TS)
    pb = plain_acados.PlainAcados(b, H, opts, TS)
    assert pa.built and not pb.built  # b flies a's compiled solver
    ta, tb = _fly(pa), _fly(pb)
    monkeypatch.setattr(plain_acados, "model_weights", lambda tr: None)  # the numbers compiled in
    compiled = plain_acados.PlainAcados(b, H, opts, TS)
    assert compiled.built
    assert np.max(np.abs(tb - _fly(compiled))) <= 1e-9
    assert np.max(np.abs(ta - tb)) > 1e-6  # b's numbers, not a's


@pytest.mark.slow
def test_the_plain_acados_peers_uncalled_cost_functions_compile_unoptimized_and_fly_the_same(tmp_path, monkeypatch):
    """The MS-MLP's one-stage peer compiles its Gauss-Newton-unused cost Hessians (and, with N = 1, the
    intermediate stages' cost) at -O0, the rest at acados_template's -O2; it flies bit for bit what the
    peer compiled all at -O2 flies."""
    import torch

    from usv_nmpc.config import THRUST_MAX, THRUST_MIN, TS
    from usv_nmpc.control.options import VelocityOcpOptions
    from usv_nmpc.experiments.peers import plain_acados
    from usv_nmpc.experiments.peers.timing import _velocity_options
    from usv_nmpc.models.registry import predictor_class

    H = 3
    torch.manual_seed(0)
    m = predictor_class("msmlp")(epochs=1, width=8, layers=1, horizon=H)
    m._set_net(m.build_net(m.architecture()))
    opts = _velocity_options(VelocityOcpOptions(horizon=H, thrust_min=THRUST_MIN, thrust_max=THRUST_MAX))
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "rule"))
    peer = plain_acados.PlainAcados(m, H, opts, TS)
    assert peer.built
    (folder,) = (tmp_path / "rule" / "bench-peers").glob("*/Makefile")
    log = (folder.parent / "build.log").read_text()
    name = folder.parent.resolve().name.split("-")[0][:12]
    for f in ("cost_y_hess", "cost_y_0_hess", "cost_y_fun", "cost_y_fun_jac_ut_xt"):
        assert f"plain_{name}_cost/plain_{name}_{f}.o: CFLAGS += -O0" in folder.read_text()
        assert any(f"-O2 -O0" in line and f"_{f}.c" in line for line in log.splitlines()), f
    used = [line for line in log.splitlines() if "_cost_y_0_fun_jac_ut_xt.c" in line or "_dyn_disc_phi_fun_jac.c" in line]
    assert used and all("-O0" not in line and "-O2" in line for line in used)  # what the solver calls: -O2
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "all-O2"))
    monkeypatch.setattr(plain_acados, "unoptimized_uncalled", lambda folder, ocp: [])
    reference = plain_acados.PlainAcados(m, H, opts, TS)
    assert reference.built
    assert np.array_equal(_fly(peer), _fly(reference))
