"""Velocity NMPC (control/): acados set-up and cache, OCP builders, the RTI loop's safety, CLI.

Solver builds take seconds each, so the suite builds few: one Fossen H = 10 solver (shared), one
small condensed and one small recursive synthetic solver, and a deliberately failing build.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from usv_nmpc.control import acados_env
from usv_nmpc.control import references as refs
from usv_nmpc.control.controller import RtiController
from usv_nmpc.control.loop import run_closed_loop
from usv_nmpc.control.options import VelocityOcpOptions
from usv_nmpc.control.velocity_ocp import build_velocity_ocp
from usv_nmpc.codegen.sources import model_code, model_step_source
from doubles import random_msmlp, random_seq2seq, untrained_seq2seq
from usv_nmpc.models.fossen import FossenModel

H = 10


@pytest.fixture(scope="session", autouse=True)
def solver_cache(tmp_path_factory):
    root = tmp_path_factory.mktemp("usv-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("USV_NMPC_CACHE", str(root))
        yield root


@pytest.fixture(scope="session")
def fossen():
    return FossenModel.thesis()


@pytest.fixture(scope="session")
def fossen_controller(fossen):
    return RtiController(fossen, VelocityOcpOptions(horizon=H))


class FossenPlant:
    """The Fossen model itself as plant (reset/step like HeronPlant)."""

    ts = 0.1

    def __init__(self, model):
        self.model = model

    def _obs(self):
        from usv_nmpc.plant.base import Observation

        return Observation(t=self.k * self.ts, nu=self.nu.copy(), eta=np.zeros(3), true_nu=self.nu.copy(),
                           true_eta=np.zeros(3))

    def reset(self):
        self.k, self.nu, self.applied = 0, np.zeros(3), []
        return self._obs()

    def step(self, tau):
        tau = np.asarray(tau, float)
        assert tau.shape == (2,) and np.all(np.isfinite(tau)), f"non-finite thrust reached the plant: {tau}"
        self.applied.append(tau)
        self.nu = self.model.step(self.nu[None], tau[None])[0]
        self.k += 1
        return self._obs()


def test_fossen_nmpc_tracks_constant_surge_on_heron(fossen_controller):
    from usv_nmpc.plant.heron import HeronPlant

    log = run_closed_loop(HeronPlant(seed=0), fossen_controller, refs.constant(u=1.0), 15.0)
    tail = log.true_nu[log.t >= 10.0]
    assert abs(tail[:, 0].mean() - 1.0) < 0.05  # within 5 % of the surge reference
    assert np.all(np.abs(tail[:, 1:]) < 0.05)  # sway and yaw rate regulated to 0
    assert np.all((log.tau >= -19.88 - 1e-9) & (log.tau <= 33.6 + 1e-9))
    assert sum(log.failures.values()) == 0
    assert log.timing_ms["n"] == len(log.t) - 1 and log.timing_ms["mean"] > 0


def test_fossen_nmpc_tracks_surge_on_its_own_model(fossen, fossen_controller):
    log = run_closed_loop(FossenPlant(fossen), fossen_controller, refs.constant(u=1.5), 12.0)
    assert abs(log.true_nu[-20:, 0].mean() - 1.5) < 0.03


def test_cached_solver_is_reused_without_rebuilding(fossen, fossen_controller, monkeypatch):
    def no_compiler(cmd, *a, **k):
        raise AssertionError(f"a cached solver ran {cmd}")

    monkeypatch.setattr(acados_env.subprocess, "run", no_compiler)  # no make, no gcc: nothing is compiled
    monkeypatch.setattr(acados_env, "check_toolchain", lambda: no_compiler(["check_toolchain"]))
    before = acados_env.BUILD_COUNT
    again = RtiController(fossen, VelocityOcpOptions(horizon=H))
    assert acados_env.BUILD_COUNT == before
    assert not again.ocp.handle.built
    assert again.ocp.handle.directory == fossen_controller.ocp.handle.directory
    # the cached solver works: same first move as the original from the same state
    w = refs.constant(u=1.0).window(0.0, H)
    fossen_controller.reset()
    np.testing.assert_allclose(again(np.zeros(3), w), fossen_controller(np.zeros(3), w), atol=1e-8)


def test_other_options_get_another_solver(fossen, fossen_controller):
    key_a = VelocityOcpOptions(horizon=H).solver_key()
    key_b = VelocityOcpOptions(horizon=H, R=(1.0, 1.0)).solver_key()
    assert key_a != key_b
    assert VelocityOcpOptions(horizon=H, use_cython=False).solver_key() == key_a


def test_a_build_for_this_cpu_is_keyed_by_it_and_flies_the_portable_builds_thrusts(fossen, fossen_controller,
                                                                                   monkeypatch):
    from usv_nmpc.control import cpu_target
    from usv_nmpc.plant.heron import HeronPlant

    here = cpu_target.native_target()
    assert here is not None  # gcc says what -march=native means on every machine we build on
    native, portable = VelocityOcpOptions(horizon=H), VelocityOcpOptions(horizon=H, native_cpu=False)
    assert native.compile_flags() == "-O2 -march=native" and portable.compile_flags() == "-O2"
    assert native.solver_key()["native_cpu"] == here and portable.solver_key()["native_cpu"] is None
    # a cache shared with another CPU never hands this one the other's code
    key_here = native.solver_key()
    monkeypatch.setattr(cpu_target, "native_target", lambda: "x86_64:another-cpu:0123456789ab")
    assert VelocityOcpOptions(horizon=H).solver_key() != key_here
    monkeypatch.undo()
    # bit for bit the same thrusts as the portable build (no FMA contraction, nothing reordered)
    logs = [run_closed_loop(HeronPlant(seed=0), c, refs.yaw_task(8.0), 8.0)
            for c in (fossen_controller, RtiController(fossen, portable))]
    assert logs[0].tau.shape == logs[1].tau.shape and np.ptp(logs[0].tau) > 10.0  # thrusts that move
    np.testing.assert_array_equal(logs[0].tau, logs[1].tau)


def test_a_compiler_that_cannot_say_its_native_target_gets_portable_builds(monkeypatch, tmp_path):
    from usv_nmpc.control import cpu_target

    here = cpu_target.native_target()
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    o = VelocityOcpOptions(horizon=H)
    assert o.compile_flags() == "-O2" and o.solver_key()["native_cpu"] is None
    fake = tmp_path / "cc"  # a compiler that answers nothing useful to -Q --help=target
    fake.write_text("#!/bin/sh\necho 'The following options are target specific:'\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    assert o.compile_flags() == "-O2" and o.solver_key()["native_cpu"] is None
    monkeypatch.undo()  # the compiler back: its answer was not replaced by these
    assert cpu_target.native_target() == here and o.compile_flags().endswith("-march=native")


def _solver_returns(monkeypatch, c, status, plan):
    """The controller's OCP answers (status, plan) on every path of an update (step by step, one call)."""
    monkeypatch.setattr(c.ocp, "solve", lambda: (status, plan.copy()))
    monkeypatch.setattr(c.ocp, "update", lambda *a, **k: (status, plan.copy()))


def test_qp_failure_never_reaches_the_plant_and_is_counted(fossen, fossen_controller, monkeypatch):
    c = fossen_controller
    c.reset()
    w = refs.constant(u=1.0).window(0.0, H)
    c(np.zeros(3), w)
    good_plan = c.plan
    _solver_returns(monkeypatch, c, 4, np.full((H, 2), np.nan))  # ACADOS_QP_FAILURE
    tau = c(np.array([0.1, 0.0, 0.0]), w)
    np.testing.assert_allclose(tau, good_plan[1])  # the shifted previous plan
    assert c.failures["qp_status"] == 1
    _solver_returns(monkeypatch, c, 0, np.full((H, 2), np.inf))  # "success" but not finite
    tau = c(np.array([0.1, 0.0, 0.0]), w)
    assert np.all(np.isfinite(tau)) and c.failures["non_finite"] == 1
    monkeypatch.undo()
    tau = c(np.array([np.nan, 0.0, 0.0]), w)  # a broken measurement is not fed to the solver
    assert np.all(np.isfinite(tau)) and c.failures["bad_measurement"] == 1
    tau = c(np.array([0.2, 0.0, 0.0]), w)  # and the loop goes on normally
    assert np.all(np.isfinite(tau)) and c.failure_count == 3
    assert c.statuses[-1] == 0


def test_failure_with_no_previous_plan_applies_zero_thrust(fossen_controller, monkeypatch):
    c = fossen_controller
    c.reset()
    _solver_returns(monkeypatch, c, 3, np.full((H, 2), np.nan))
    tau = c(np.zeros(3), refs.constant(u=1.0).window(0.0, H))
    np.testing.assert_array_equal(tau, [0.0, 0.0])
    assert c.failures["qp_status"] == 1


def test_nan_measurements_in_closed_loop_are_counted(fossen, fossen_controller):
    class NaNEvery10(FossenPlant):
        def _obs(self):
            obs = super()._obs()
            if self.k % 10 == 5:
                object.__setattr__(obs, "nu", np.full(3, np.nan))
            return obs

    plant = NaNEvery10(fossen)
    log = run_closed_loop(plant, fossen_controller, refs.constant(u=1.0), 5.0)
    # bad input: the loop checks every observation; a NaN one gets zero thrust and a counted plant fault
    assert log.failures["plant_fault"] == 5 and log.failures["bad_measurement"] == 0
    bad = ~np.isfinite(log.nu[:, 0])
    assert bad.sum() == 5 and np.all(log.tau[bad] == 0.0)
    assert np.all(np.isfinite(np.asarray(plant.applied)))


def test_missing_compiler_is_a_clear_error(fossen, monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))  # no gcc, cc or make
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(acados_env.AcadosBuildError, match="apt-get install gcc"):
        build_velocity_ocp(fossen.transition(H), VelocityOcpOptions(horizon=H, R=(0.7, 0.7)), fossen.artifact_hash())


def test_failed_build_is_a_clear_error_and_leaves_no_cached_solver(fossen, monkeypatch, solver_cache):
    monkeypatch.setenv("CC", shutil.which("false"))  # a "compiler" that always fails
    opts = VelocityOcpOptions(horizon=3, R=(0.9, 0.9), use_cython=False)
    with pytest.raises(acados_env.AcadosBuildError, match="build-essential"):
        build_velocity_ocp(fossen.transition(3), opts, fossen.artifact_hash())
    builds = solver_cache / "solvers" / "builds"
    links = [p for p in (solver_cache / "solvers").iterdir() if p.is_symlink()]
    targets = {p.resolve() for p in links}
    assert all(d.resolve() in targets for d in builds.iterdir())  # no half-built folder left behind


def test_condensed_builder_solves(solver_cache):
    m = random_msmlp(H=5, seed=1)
    c = RtiController(m, VelocityOcpOptions(horizon=5, use_cython=False))
    assert c.ocp.structure == "condensed"
    tau = c(np.array([0.5, 0.0, 0.1]), refs.constant(u=1.0).window(0.0, 5))
    assert c.statuses[-1] == 0 and np.all(np.isfinite(tau))
    assert np.all((tau >= -19.88 - 1e-9) & (tau <= 33.6 + 1e-9))
    assert c.plan.shape == (5, 2)
    with pytest.raises(ValueError, match="trained for H = 5"):
        RtiController(m, VelocityOcpOptions(horizon=6, use_cython=False))


def test_recursive_builder_with_custom_jacobian_solves(solver_cache):
    m = random_seq2seq(seed=2)
    c = RtiController(m, VelocityOcpOptions(horizon=4, use_cython=False))
    assert c.ocp.structure == "recursive" and c.ocp.nx == 67
    meta = c.ocp.handle.meta["key_obj"]
    assert meta["custom_jacobian"] and meta["cost"] == "LINEAR_LS"
    for k in range(3):
        tau = c(np.array([0.5, 0.0, 0.1]), refs.constant(r=0.3).window(0.1 * k, 4))
        assert c.statuses[-1] == 0 and np.all(np.isfinite(tau))


def test_analytic_lstm_jacobian_matches_automatic_differentiation():
    import casadi as ca

    tr = random_seq2seq(seed=3).transition(5)
    J = tr.hooks.jacobian
    Jad = ca.jacobian(tr.x_next, ca.vertcat(tr.x, tr.u))
    f = ca.Function("f", [tr.x, tr.u], [J, Jad])
    rng = np.random.default_rng(0)
    for _ in range(3):
        a, b = f(rng.normal(size=67), rng.normal(scale=20, size=2))
        np.testing.assert_allclose(np.array(a), np.array(b), atol=1e-12)


def test_reference_window_is_the_future_signal():
    r = refs.yaw_task(40.0)
    w = r.window(19.5, 10)
    assert w.shape == (11, 3)
    t = 19.5 + 0.1 * np.arange(11)
    expect = np.where(t < 20.0, 0.6, -0.6) + 0.5 * np.sin(2 * np.pi * 0.3 * t)
    np.testing.assert_allclose(w[:, 2], expect)
    np.testing.assert_array_equal(w[:, :2], 0.0)
    s = refs.noisy_surge_task().at([0.0, 1.25])
    np.testing.assert_allclose(s[:, 0], [0.5, 2.5])


def test_options_reject_bad_weights():
    with pytest.raises(ValueError, match="Q must be 3"):
        VelocityOcpOptions(Q=(1.0, 2.0))
    with pytest.raises(ValueError, match="horizon"):
        VelocityOcpOptions(horizon=0)


def _boat_model(limits):
    """A Fossen model recorded as identified on a boat with these limits."""
    from usv_nmpc.models.boat import BoatRecord

    m = FossenModel.thesis()
    m.boat = BoatRecord(limits.name, (limits.F_left, limits.F_right), (limits.u, limits.v, limits.r), limits=limits)
    return m


def test_weights_on_the_heron_are_the_thesis_bit_for_bit():
    from usv_nmpc.control.mission_run import mission_weights
    from usv_nmpc.control.missions import S_Q, S_R, STAR_Q, STAR_R, get_mission
    from usv_nmpc.plant import HERON_LIMITS

    for model in (FossenModel.thesis(), _boat_model(HERON_LIMITS)):  # no boat record, and the Heron's
        o = VelocityOcpOptions(horizon=H).bounded_for(model)
        assert (o.Q, o.R, o.terminal_weight) == ((1e4, 1e4, 1e4), (0.5, 0.5), (1e4, 1e4, 1e4))
        thesis = VelocityOcpOptions(horizon=H, Q=(1e4, 1e4, 1e4), R=(0.5, 0.5)).bounded_for(model)
        assert o.solver_key() == thesis.solver_key()  # the same compiled solver as before
        for tag, Q, R in (("star", STAR_Q, STAR_R), ("s", S_Q, S_R)):
            w = mission_weights(get_mission(tag), model)
            assert (w["Q"], w["R"], w["Qf"]) == (list(Q), list(R), list(Q))


def test_weights_scale_to_another_boats_ranges_and_given_weights_stay_si():
    from usv_nmpc.control.mission_run import mission_weights
    from usv_nmpc.control.missions import STAR_Q, STAR_R, get_mission
    from usv_nmpc.plant import PlantLimits

    lim = PlantLimits(name="Big", F_left=(-59.64, 100.8), F_right=(-59.64, 100.8), u=(-1.78, 2.68),
                      v=(-1.48, 1.49), r=(-0.376, 0.376))
    model = _boat_model(lim)
    k_r = refs.boat_scale(model.boat.nu_min, model.boat.nu_max)[2]
    o = VelocityOcpOptions(horizon=H).bounded_for(model)
    assert o.Q[2] == pytest.approx(1e4 / k_r ** 2) and k_r == pytest.approx(0.25, abs=0.001)
    assert o.R == pytest.approx((0.5 / 9, 0.5 / 9))  # 3 x the Heron's thrust both ways
    assert o.weights_record()["factors"]["thrust"] == pytest.approx([3.0, 3.0])
    given = VelocityOcpOptions(horizon=H, Q=(1.0, 2.0, 3.0), Qf=(4.0, 5.0, 6.0)).bounded_for(model)
    assert (given.Q, given.terminal_weight) == ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))  # SI, as given
    assert given.R == o.R and "Q, Qf: given (SI)" in given.weights_record()["source"]
    w = mission_weights(get_mission("star"), model)
    assert w["Q"][:4] == list(STAR_Q[:4]) and w["Q"][6] == pytest.approx(STAR_Q[6] / k_r ** 2)  # x, y, heading kept
    assert w["R"] == pytest.approx([r / 9 for r in STAR_R])
    si = mission_weights(replace(get_mission("star"), thesis_weights=False), model)
    assert si["Q"] == list(STAR_Q) and si["R"] == list(STAR_R)


def test_cli_velocity_writes_metrics_log_and_figure(fossen_controller, tmp_path):
    from usv_nmpc.cli import main

    out = tmp_path / "run"
    rc = main(["control", "velocity", "--task", "surge", "--model", "fossen", "--horizon", str(H),
               "--duration", "4", "--out", str(out), "--no-progress"])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["task"] == "surge" and metrics["horizon"] == H and not metrics["solver_built"]
    assert np.isfinite(metrics["fit"]) and metrics["qp_failures"] == 0
    lines = (out / "log.csv").read_text().splitlines()
    assert lines[0].startswith("t,u,v,r") and len(lines) == 41
    assert (out / "figure.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_missing_model_folder_is_a_clear_error(tmp_path, capsys):
    from usv_nmpc.cli import main

    rc = main(["control", "velocity", "--task", "yaw", "--model", "msmlp", "--horizon", "5",
               "--model-dir", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert rc == 2  # a user error: one line, exit 2
    assert "no msmlp model folder" in capsys.readouterr().err


def test_velocity_study_writes_runs_figures_and_tables(fossen, fossen_controller, tmp_path):
    from usv_nmpc.experiments.stages.velocity import run_velocity_study
    from usv_nmpc.experiments.stages.velocity_tables import format_velocity_tables

    res = run_velocity_study({H: {"fossen": fossen}}, {}, tmp_path, progress=False, horizons=(H,),
                             duration={"yaw": 3.0, "surge": 3.0})
    t = res["timing_ms"][str(H)]["fossen"]
    assert t["mean"] > 0 and t["max"] >= t["mean"] and t["prep_mean"] + t["solve_mean"] == pytest.approx(t["mean"])
    assert np.isfinite(res["fit"]["yaw"][str(H)]["fossen"]) and np.isfinite(res["fit"]["surge"][str(H)]["fossen"])
    assert res["qp_failures"]["yaw"][str(H)]["fossen"] == 0
    assert (tmp_path / f"yaw_H{H}" / "fossen" / "log.csv").is_file()
    assert (tmp_path / f"fig_surge_H{H}.png").read_bytes()[:4] == b"\x89PNG"
    md = format_velocity_tables(res)
    assert "Table 4.6" in md and "Table 4.7" in md and "Table 4.8" in md
    assert "77.32" in md and "87.88" in md  # the thesis's Fossen noisy fits (Tables 4.7/4.8) stand beside ours


def test_velocity_table_states_speed_against_plain_acados_timed_in_the_same_run(fossen, tmp_path):
    """Table 4.6 gains a "x plain acados" column: plain acados flown beside ours in the same process,
    with the first-thrust check (same OCP) recorded; thread CPU per update beside the wall clock."""
    from usv_nmpc.experiments.stages.velocity import run_velocity_study
    from usv_nmpc.experiments.stages.velocity_tables import format_velocity_tables

    res = run_velocity_study({H: {"fossen": fossen}}, {}, tmp_path, progress=False, horizons=(H,),
                             duration={"yaw": 2.0}, tasks=["yaw"], peers={"enabled": True, "updates": 8})
    t = res["timing_ms"][str(H)]["fossen"]
    assert 0 < t["cpu_median"] and np.isfinite(t["cpu_mean"])
    peer = t["peer"]
    assert peer["first_thrust_diff"] <= 1e-6 and peer["first_thrust_ok"]
    assert peer["usv_nmpc"]["n"] == peer["plain_acados"]["n"] == 7  # the cold first update left out
    ratio = peer["plain_acados"]["cpu_median_ms"] / peer["usv_nmpc"]["cpu_median_ms"]
    assert np.isfinite(peer["ratio_cpu_median"]) and peer["ratio_cpu_median"] == pytest.approx(ratio)
    md = format_velocity_tables(res)
    header = next(line for line in md.splitlines() if line.startswith("| model | H |"))
    row = next(line for line in md.splitlines() if line.startswith(f"| Fossen | {H} |"))
    col = header.split("|").index(" × plain acados ")
    assert row.split("|")[col].strip() == f"{peer['ratio_cpu_median']:.2f}x"
    assert "thread-CPU median" in md and "First thrust vs plain acados" in md


def _compile_c_function(src: str, name: str, tmp_path, weights: np.ndarray):
    """Build a CasADi-ABI C function (x, u, W) into a shared library and return a NumPy caller
    (x, u) -> (x_next, d x_next / d [u; x]) with W the model's weight block."""
    import ctypes
    import subprocess

    c_file, so = tmp_path / f"{name}.c", tmp_path / f"{name}.so"
    c_file.write_text(src)
    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-o", str(so), str(c_file), "-lm"], check=True)
    fun = getattr(ctypes.CDLL(str(so)), name)
    P = ctypes.POINTER(ctypes.c_double)

    def call(x, u):
        x, u = np.ascontiguousarray(x, float), np.ascontiguousarray(u, float)
        nx = x.size
        xn, jac = np.zeros(nx), np.zeros((nx, nx + u.size))  # row i = column i of J^T (column-major J^T)
        assert fun((P * 3)(x.ctypes.data_as(P), u.ctypes.data_as(P), W.ctypes.data_as(P)),
                   (P * 2)(xn.ctypes.data_as(P), jac.ctypes.data_as(P)), None, None, 0) == 0
        return xn, jac  # jac = d x_next / d [u; x]

    W = np.ascontiguousarray(weights, float)

    return call


@pytest.mark.parametrize("source", ["synthetic", "seq2seq"])
def test_c_decoder_step_and_jacobian_equal_casadi_ad(source, tmp_path):
    """The hand-written C of the Seq2Seq step (OCP fast path) is the MX transition and its AD Jacobian."""
    import casadi as ca

    if source == "synthetic":
        tr, tr_ad = random_seq2seq(seed=4).transition(5), random_seq2seq(seed=4, analytic=False).transition(5)
    else:
        m = untrained_seq2seq()
        tr, tr_ad = m.transition(5), m.transition(5, analytic_jacobian=False)
    assert model_step_source(tr.hooks) is not None and model_step_source(tr_ad.hooks) is None
    call = _compile_c_function(model_step_source(tr.hooks)("fj"), "fj", tmp_path, model_code(tr.hooks).weights)
    ux = ca.vertcat(tr_ad.u, tr_ad.x)
    f = ca.Function("f", [tr_ad.x, tr_ad.u], [tr_ad.x_next, ca.jacobian(tr_ad.x_next, ux)])
    nx = tr.x.shape[0]
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, u = rng.normal(size=nx), rng.uniform(-19.88, 33.6, size=2)
        xn, J = call(x, u)
        xn_ad, J_ad = f(x, u)
        np.testing.assert_allclose(xn, np.array(xn_ad).ravel(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, np.array(J_ad), rtol=0, atol=1e-12)


def test_c_fast_path_and_condensing_give_the_ad_closed_loop(solver_cache):
    """The C step/Jacobian + C encoder + N3-nx2 condensing solver gives the thrusts of plain CasADi AD,
    the NumPy encoder and acados's own condensing."""
    from usv_nmpc.codegen.x0 import CInitialState

    Hs = 6
    m = untrained_seq2seq(seed=5)
    fast = RtiController(m, VelocityOcpOptions(horizon=Hs))
    plain = RtiController(m, VelocityOcpOptions(horizon=Hs, hpipm_cond_alg=0, c_stage_io=False),
                          transition=m.transition(Hs, analytic_jacobian=False))
    assert fast.ocp.handle.meta["key_obj"].get("c_fun_jac") and "c_fun_jac" not in plain.ocp.handle.meta["key_obj"]
    assert isinstance(fast._init_state, CInitialState) and plain.ocp.compiled_x0 is None
    assert fast.ocp.io is not None and plain.ocp.io is None  # one C call vs the Python set/get path
    rng = np.random.default_rng(2)
    for _ in range(3):  # the compiled encoder is the model's
        nu_h, tau_h = rng.normal(scale=0.5, size=(5, 3)), rng.uniform(-19.88, 33.6, size=(5, 2))
        np.testing.assert_allclose(fast._init_state(nu_h, tau_h), m.initial_state(nu_h, tau_h), rtol=0, atol=1e-12)
    ref = refs.yaw_task(4.0)
    nu = np.array([0.3, 0.0, 0.0])
    for k in range(15):  # both fed the same measurements (the fast controller's own prediction)
        w = ref.window(0.1 * k, Hs)
        tau_fast, tau_plain = fast(nu, w), plain(nu, w)
        np.testing.assert_allclose(tau_fast, tau_plain, rtol=0, atol=1e-8)
        assert fast.statuses[-1] == 0
        np.testing.assert_allclose(fast.ocp.predicted_nu(), plain.ocp.predicted_nu(), rtol=0, atol=1e-8)
        nu = fast.ocp.predicted_nu()[1, :3]


def test_options_reject_bad_condensing_settings():
    with pytest.raises(ValueError, match="hpipm_cond_alg"):
        VelocityOcpOptions(hpipm_cond_alg=2)
    with pytest.raises(ValueError, match="hpipm_mode"):
        VelocityOcpOptions(hpipm_mode="FAST")


def test_our_rti_step_is_in_place_and_gives_acados_own_thrusts(fossen):
    """codegen/rti_step.py replaces acados's SQP_RTI step (one workspace cast, no temporary QP):
    a solver without it is another build and flies the same closed loop to the last bit."""
    ours = RtiController(fossen, VelocityOcpOptions(horizon=H, output_condensing=False))
    theirs = RtiController(fossen, VelocityOcpOptions(horizon=H, c_rti_step=False))
    assert ours.ocp.io.step_kind() == 1 and theirs.ocp.io.step_kind() == 0
    assert ours.ocp.handle.meta["key_obj"] != theirs.ocp.handle.meta["key_obj"]
    ref = refs.yaw_task(3.0)
    nu = np.array([0.2, 0.0, 0.0])
    for k in range(20):
        w = ref.window(0.1 * k, H)
        tau_ours, tau_theirs = ours(nu, w), theirs(nu, w)
        np.testing.assert_array_equal(tau_ours, tau_theirs)
        np.testing.assert_array_equal(ours.ocp.states(), theirs.ocp.states())
        nu = ours.ocp.states()[1]


def _apply_plan(ops, G, A):
    """G A^T by a propagation plan of codegen/output_condensing.py, in NumPy."""
    out = np.zeros((G.shape[0], A.shape[0]))
    for o in ops:
        if o.kind == "gemm":
            out[:, o.r0:o.r0 + o.R] += G[:, o.j0:o.j0 + o.L] @ A[o.r0:o.r0 + o.R, o.j0:o.j0 + o.L].T
        else:
            t = np.arange(o.L)
            out[:, o.r0 + t] += A[o.r0 + t, o.j0 + t] * G[:, o.j0 + t]
    return out


def test_output_condensing_plan_reproduces_the_dense_propagation():
    """The BLASFEO calls planned from the sparsity of d x_next / d x compute exactly G A^T, touching
    every structural nonzero once; the Seq2Seq's structure (zero nu columns, diagonal c blocks)
    halves the multiply-adds; the last stage's calls give the terminal cost's states."""
    from usv_nmpc.codegen.output_condensing import OutputCondensing, propagation_plan, restrict
    from usv_nmpc.control.condensing import state_pattern

    rng = np.random.default_rng(0)
    m = random_seq2seq()
    tr = m.transition(H)
    P = state_pattern(tr.x_next, tr.x)
    nx = P.shape[0]
    patterns = [P, np.ones((4, 4), bool), np.eye(6, dtype=bool), rng.random((12, 12)) < 0.3,
                np.kron(np.eye(3, dtype=bool), np.ones((2, 2), bool)), np.zeros((3, 3), bool)]
    for pat in patterns:
        A = np.where(pat, rng.normal(size=pat.shape), 0.0)
        G = rng.normal(size=(7, pat.shape[1]))
        ops = propagation_plan(pat)
        np.testing.assert_allclose(_apply_plan(ops, G, A), G @ A.T, rtol=0, atol=1e-12)
        keep = frozenset(range(0, pat.shape[0], 2))
        sub = _apply_plan(restrict(ops, keep), G, A)
        cols = sorted(keep)
        np.testing.assert_allclose(sub[:, cols], (G @ A.T)[:, cols], rtol=0, atol=1e-12)
    Vx = np.zeros((5, nx))
    Vx[:3, :3] = np.eye(3)
    plan = OutputCondensing.build(20, P, 2, Vx, Vx[:3])
    assert plan.out_states == ((0, 3),) and plan.out_states_e == ((0, 3),)
    cost = plan.madds()
    assert cost["per_row"] == int(P.sum()) < cost["dense_per_row"] / 1.9  # 2304 of 4489 for hidden 32
    assert cost["total"] < 0.6 * cost["hpipm_propagation"]


def test_output_condensed_step_gives_the_qp_solution_of_hpipms_condensing(solver_cache):
    """The recursive OCP's RTI step condensed on the cost outputs (the default) solves the QP of
    acados's full condensing: from the same measurements, the same thrusts, plans and predicted
    states (to rounding and the QP's tolerance; here 1e-9 N)."""
    Hs = 8
    m = untrained_seq2seq(seed=3)
    cond = RtiController(m, VelocityOcpOptions(horizon=Hs))
    hpipm = RtiController(m, VelocityOcpOptions(horizon=Hs, output_condensing=False))
    assert cond.ocp.io.step_kind() == 2 and hpipm.ocp.io.step_kind() == 1
    assert "output_condensing" in cond.ocp.handle.meta["key_obj"]
    ref = refs.yaw_task(4.0)
    nu = np.array([0.3, 0.0, 0.0])
    for k in range(25):
        w = ref.window(0.1 * k, Hs) * (0.05 if k % 5 == 4 else 1.0)  # interior solutions now and then
        tau_c, tau_h = cond(nu, w), hpipm(nu, w)
        assert cond.statuses[-1] == 0 and hpipm.statuses[-1] == 0
        np.testing.assert_allclose(tau_c, tau_h, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cond.plan, hpipm.plan, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cond.ocp.states(), hpipm.ocp.states(), rtol=0, atol=1e-9)
        for stage in (0, Hs // 2, Hs - 1):  # the dynamics multipliers too
            pi_c, pi_h = cond.ocp.solver.get(stage, "pi"), hpipm.ocp.solver.get(stage, "pi")
            np.testing.assert_allclose(pi_c, pi_h, rtol=1e-7, atol=1e-9 * max(1.0, np.abs(pi_h).max()))
        nu = cond.ocp.states()[1, :3]


def test_one_call_update_is_the_step_by_step_update(monkeypatch):
    """x0 (the compiled encoder), references, warm start and the clipped plan in one C call give the
    thrusts of the step-by-step path to the last bit, including after a fallback."""
    Hs = 6
    m = untrained_seq2seq(seed=3)
    one = RtiController(m, VelocityOcpOptions(horizon=Hs))
    steps = RtiController(m, VelocityOcpOptions(horizon=Hs))
    monkeypatch.setattr(steps, "_one_call", lambda ref: None)
    calls = []
    real = one.ocp.update
    monkeypatch.setattr(one.ocp, "update", lambda *a, **k: calls.append(1) or real(*a, **k))
    ref = refs.yaw_task(4.0)
    nu = np.array([0.3, 0.0, 0.0])
    for k in range(20):
        w = ref.window(0.1 * k, Hs)
        if k == 8:  # a bad measurement: both keep the plan, the next update warm-starts from Python
            np.testing.assert_array_equal(one(np.full(3, np.nan), w), steps(np.full(3, np.nan), w))
            continue
        np.testing.assert_array_equal(one(nu, w), steps(nu, w))
        np.testing.assert_array_equal(one.ocp.states(), steps.ocp.states())
        nu = one.ocp.states()[1, :3]
    assert len(calls) == 18  # every update but the bad measurement and the one after it


def test_condensing_rule_keeps_the_thesis_horizons_and_switches_long_ones():
    from usv_nmpc.control.condensing import N2_NX3, N3_NX2, cond_alg_for

    for nx in (3, 35, 67, 71):  # Fossen, GRU, Seq2Seq, Seq2Seq position: the thesis's horizons as computed
        assert all(cond_alg_for(nx, 2, h) == N3_NX2 for h in (5, 12, 20))
    assert cond_alg_for(67, 2, 40) == N3_NX2 and cond_alg_for(67, 2, 80) == N2_NX3  # measured crossover
    assert cond_alg_for(3, 2, 40) == N2_NX3


def test_chosen_condensing_gives_the_reference_first_thrust(fossen):
    """At H = 40 the rule picks N2-nx3 for Fossen; the first update (and plan) equals the reference
    configuration's (N3-nx2, the thesis's set-up) on the same problem: the same OCP."""
    Hl = 40
    chosen = RtiController(fossen, VelocityOcpOptions(horizon=Hl))
    reference = RtiController(fossen, VelocityOcpOptions(horizon=Hl, hpipm_cond_alg=1))
    assert chosen.ocp.options.hpipm_cond_alg == 0 and reference.ocp.options.hpipm_cond_alg == 1
    w = refs.yaw_task(6.0).window(0.0, Hl)
    for scale in (1.0, 0.05):  # the task's first plan (mostly on the bounds) and an interior one
        chosen.reset()
        reference.reset()
        tau_c, tau_r = chosen(np.zeros(3), scale * w), reference(np.zeros(3), scale * w)
        assert chosen.statuses[-1] == 0 and reference.statuses[-1] == 0
        np.testing.assert_allclose(tau_c, tau_r, rtol=0, atol=1e-6)
        np.testing.assert_allclose(chosen.plan, reference.plan, rtol=0, atol=1e-6)
