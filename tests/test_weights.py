"""Weights as data: one compiled solver per (architecture, horizon, OCP), every model's numbers set at load.

Two models of one architecture and different weights share one build, fly interleaved in one process
(distinct weight blocks in the one library), and each gives the thrusts of its own CasADi path (the
MX expressions with its numbers compiled in, a solver of its own).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from usv_nmpc.control import acados_env
from usv_nmpc.control import references as refs
from usv_nmpc.control.controller import RtiController
from usv_nmpc.control.options import VelocityOcpOptions
from usv_nmpc.models.base import CodegenHooks
from usv_nmpc.models.fossen import FossenModel
from doubles import random_msmlp, untrained_seq2seq


@pytest.fixture(scope="module", autouse=True)
def solver_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("USV_NMPC_CACHE", str(tmp_path_factory.mktemp("usv-cache")))
        yield


def _casadi_path(model, H: int, options: VelocityOcpOptions) -> RtiController:
    """The model's MX transition without codegen hooks: CasADi's AD, its numbers compiled in, Python set/get."""
    tr = model.transition(H)
    return RtiController(model, dataclasses.replace(options, c_stage_io=False),
                         transition=dataclasses.replace(tr, hooks=CodegenHooks()))


def _perturbed_fossen() -> FossenModel:
    m = FossenModel.thesis()
    return FossenModel({k: v * (1.05 if i % 2 else 0.97) for i, (k, v) in enumerate(m.params.items())})


CASES = {  # two models of one architecture, different weights
    "recursive network": (lambda: untrained_seq2seq(seed=0, width=4, head_hidden=3),
                          lambda: untrained_seq2seq(seed=1, width=4, head_hidden=3), 4),
    "condensed network": (lambda: random_msmlp(H=3, seed=1, width=8), lambda: random_msmlp(H=3, seed=2, width=8), 3),
    "parametric physics": (FossenModel.thesis, _perturbed_fossen, 4),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_two_models_of_one_architecture_share_one_solver_and_fly_their_own(kind):
    make_a, make_b, H = CASES[kind]
    a, b = make_a(), make_b()
    assert a.artifact_hash() != b.artifact_hash()
    opts = VelocityOcpOptions(horizon=H)
    ca_ = RtiController(a, opts)
    n_builds = acados_env.BUILD_COUNT
    cb = RtiController(b, opts)
    assert acados_env.BUILD_COUNT == n_builds and not cb.ocp.handle.built  # loaded, not compiled again
    assert cb.ocp.handle.directory == ca_.ocp.handle.directory
    assert ca_.ocp.handle.meta["key_obj"]["model"] == "weights as data"
    ra, rb = _casadi_path(a, H, opts), _casadi_path(b, H, opts)
    assert ra.ocp.handle.directory != rb.ocp.handle.directory  # the CasADi path compiles each model's numbers
    ref = refs.yaw_task(4.0)
    nu = np.array([0.4, 0.02, -0.05])
    diff_ab = 0.0
    for k in range(6):  # interleaved: both weight blocks live in the one library
        w = ref.window(0.1 * k, H)
        ta, tb, tra, trb = ca_(nu, w), cb(nu, w), ra(nu, w), rb(nu, w)
        assert ca_.statuses[-1] == cb.statuses[-1] == 0
        np.testing.assert_allclose(ta, tra, rtol=0, atol=1e-8)
        np.testing.assert_allclose(tb, trb, rtol=0, atol=1e-8)
        diff_ab = max(diff_ab, float(np.max(np.abs(ta - tb))))
        nu = nu + 0.01 * np.array([1.0, -0.5, 0.3])
    assert diff_ab > 1e-3  # each flew its own weights


def _thrusts(controller, H: int, n: int = 5) -> np.ndarray:
    ref, nu, out = refs.yaw_task(4.0), np.array([0.4, 0.02, -0.05]), []
    for k in range(n):
        out.append(controller(nu, ref.window(0.1 * k, H)))
        nu = nu + 0.01 * np.array([1.0, -0.5, 0.3])
    return np.array(out)


def test_one_solver_built_in_two_caches_and_a_copied_cache_fly_each_models_own_weights(tmp_path, monkeypatch):
    """A process that loads one architecture from two solver caches (a test suite, a user who points
    USV_NMPC_CACHE elsewhere) or from a copy of a cache: each model still flies its own numbers, the
    same thrusts as from the first cache (the libraries are loaded RTLD_GLOBAL: two of one name would
    run each other's functions, each reading its weights from the other's registry)."""
    import shutil

    H, opts = 4, VelocityOcpOptions(horizon=4)
    a, b = FossenModel.thesis(), _perturbed_fossen()
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "first"))
    RtiController(a, opts)  # the first cache's library holds a's block first
    want = _thrusts(RtiController(b, opts), H)
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "second"))
    n_builds = acados_env.BUILD_COUNT
    cb = RtiController(b, opts)  # the same key compiled again in another cache: a block of its own
    assert acados_env.BUILD_COUNT == n_builds + 1
    np.testing.assert_array_equal(_thrusts(cb, H), want)
    shutil.copytree(tmp_path / "first", tmp_path / "copy", symlinks=True)
    monkeypatch.setenv("USV_NMPC_CACHE", str(tmp_path / "copy"))
    cc = RtiController(b, opts)  # a copy of the first build: loaded from the folder loaded first
    assert not cc.ocp.handle.built and cc.ocp.handle.directory.parent.parent.parent == tmp_path / "first"
    np.testing.assert_array_equal(_thrusts(cc, H), want)


def test_a_solver_whose_weights_were_never_set_fails_the_update_instead_of_using_other_numbers():
    """The weight slot of a fresh solver is 0 (no block): its C returns NaN, the QP fails, and the
    controller applies its fallback (zero thrust) rather than another model's numbers."""
    m = untrained_seq2seq(seed=0, width=4, head_hidden=3)
    c = RtiController(m, VelocityOcpOptions(horizon=4))
    for i in range(5):
        c.ocp.solver.set(i, "p", np.array([0.0]))
    tau = c(np.array([0.4, 0.0, 0.0]), refs.yaw_task(2.0).window(0.0, 4))
    assert c.statuses[-1] != 0 and c.failures["qp_status"] + c.failures["non_finite"] == 1
    np.testing.assert_array_equal(tau, 0.0)


# ---- the generated C of standard layers against CasADi's AD of the model's own MX (no solver builds)

def _untrained(cls, layers: int, seed: int = 0):
    import torch

    torch.manual_seed(seed)
    m = cls(width=5, head_hidden=4, layers=layers, epochs=1)
    m._set_net(m.build_net(m.architecture()))
    return m


def _compile(sources: dict, tmp_path, prefix: str):
    """Compile C files (and a weight-block registry) into one library; (library, slot of `block`)."""
    import ctypes
    import subprocess

    from usv_nmpc.codegen import weights

    files = []
    for i, src in enumerate(list(sources.values()) + [weights.registry_source(prefix)]):
        f = tmp_path / f"{prefix}_{i}.c"
        f.write_text(src)
        files.append(str(f))
    so = tmp_path / f"{prefix}.so"
    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-o", str(so), *files, "-lm"], check=True)
    return ctypes.CDLL(str(so))


def _P(a):
    import ctypes

    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


@pytest.mark.parametrize("cell,layers", [("gru", 1), ("gru", 2), ("lstm", 2)])
def test_generated_recursive_step_jacobian_and_x0_are_the_models(cell, layers, tmp_path):
    """Any stack of LSTM / GRU cells with a Dense head: the generated step and Jacobian are the MX
    transition and its AD Jacobian, the generated x0 map the model's encoder (NumPy)."""
    import ctypes

    import casadi as ca

    from usv_nmpc.codegen.sources import model_code
    from usv_nmpc.models.gru import Seq2SeqGRU
    from usv_nmpc.models.seq2seq import Seq2Seq

    m = _untrained(Seq2SeqGRU if cell == "gru" else Seq2Seq, layers)
    tr = m.transition(5)
    mc = model_code(tr.hooks)
    assert mc.step is not None and mc.x0 is not None
    lib = _compile({"s": mc.step("fj"), "e": mc.x0.source("x0f")}, tmp_path, "k")
    fj, x0f = lib.fj, lib.x0f
    W = np.ascontiguousarray(mc.weights)
    P = ctypes.POINTER(ctypes.c_double)
    nx = tr.x.shape[0]
    ad = ca.Function("f", [tr.x, tr.u], [tr.x_next, ca.jacobian(tr.x_next, ca.vertcat(tr.u, tr.x))])
    rng = np.random.default_rng(3)
    for _ in range(4):
        x, u = rng.normal(size=nx), rng.uniform(-19.88, 33.6, size=2)
        xn, J = np.zeros(nx), np.zeros((nx, nx + 2))
        assert fj((P * 3)(_P(x), _P(u), _P(W)), (P * 2)(_P(xn), _P(J)), None, None, 0) == 0
        xa, Ja = (np.asarray(v) for v in ad(x, u))
        np.testing.assert_allclose(xn, xa.ravel(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, Ja, rtol=0, atol=1e-12)
        nh, th = rng.normal(scale=0.5, size=(5, 3)), rng.uniform(-19.88, 33.6, size=(5, 2))
        x0 = np.zeros(nx)
        assert x0f(_P(nh), _P(th), _P(x0), _P(W)) == 0
        np.testing.assert_allclose(x0, m.initial_state(nh, th), rtol=0, atol=1e-12)


@pytest.mark.parametrize("cell,layers", [("gru", 2), ("lstm", 2)])
def test_row_blocked_products_give_the_one_row_at_a_time_numbers_bit_for_bit(cell, layers, tmp_path, monkeypatch):
    """The step's and the x0 map's matrix-vector sums computed several rows at a time (codegen/kernels.py
    ROW_BLOCK) add in each row's own order: the same step, Jacobian and x0 as one row at a time, for
    blocks that divide the rows and blocks that leave a remainder (width 5: 15 GRU / 20 LSTM gate rows,
    head 4 and 3)."""
    import ctypes

    from usv_nmpc.codegen import kernels
    from usv_nmpc.codegen.sources import model_code
    from usv_nmpc.models.gru import Seq2SeqGRU
    from usv_nmpc.models.seq2seq import Seq2Seq

    m = _untrained(Seq2SeqGRU if cell == "gru" else Seq2Seq, layers, seed=2)
    tr = m.transition(5)
    nx = tr.x.shape[0]
    P = ctypes.POINTER(ctypes.c_double)
    rng = np.random.default_rng(7)
    cases = [(rng.normal(size=nx), rng.uniform(-19.88, 33.6, size=2), rng.normal(scale=0.5, size=(5, 3)),
              rng.uniform(-19.88, 33.6, size=(5, 2))) for _ in range(3)]
    out = {}
    for B in (1, 3, 4, 8):
        monkeypatch.setattr(kernels, "ROW_BLOCK", B)
        mc = model_code(tr.hooks)
        srcs = {"s": mc.step("fj"), "e": mc.x0.source("x0f")}
        assert (B > 1) == ("double z0 = " in srcs["s"] and "z1 = " in srcs["s"])  # rows side by side
        (tmp_path / f"b{B}").mkdir()
        lib = _compile(srcs, tmp_path / f"b{B}", "k")
        W = np.ascontiguousarray(mc.weights)
        res = []
        for x, u, nh, th in cases:
            xn, J, x0 = np.zeros(nx), np.zeros((nx, nx + 2)), np.zeros(nx)
            assert lib.fj((P * 3)(_P(x), _P(u), _P(W)), (P * 2)(_P(xn), _P(J)), None, None, 0) == 0
            assert lib.x0f(_P(nh), _P(th), _P(x0), _P(W)) == 0
            res.append((xn, J, x0))
        out[B] = res
    for B in (3, 4, 8):
        for a, b in zip(out[1], out[B]):
            for va, vb in zip(a, b):
                np.testing.assert_array_equal(va, vb)


@pytest.mark.parametrize("ocp", ["velocity", "position"])
def test_generated_condensed_cost_is_the_mx_cost_with_its_gauss_newton_hessian(ocp, tmp_path):
    """The condensed OCP's EXTERNAL cost from the MS-MLP's layers: value, gradient J^T w (y - yref) and
    Gauss-Newton Hessian J^T diag(w) J of the MX outputs (velocity: [nu_horizon; plan]; position: the
    pose rolled out over them), for its own weights found through the slot in p."""
    import casadi as ca

    from usv_nmpc.codegen.multistep import position_cost_sources, velocity_cost_sources
    from usv_nmpc.codegen.sources import model_code
    from usv_nmpc.control.pose import pose_model
    from usv_nmpc.control.solver import linear_output

    H = 4
    m = random_msmlp(H=H, seed=3, width=6)
    tr = m.transition(H)
    mc = model_code(tr.hooks)
    n_hist = tr.x.shape[0]
    rng = np.random.default_rng(5)
    hist = np.concatenate([rng.normal(scale=0.3, size=15), rng.uniform(-19, 33, 8)])
    plan = rng.uniform(-19, 33, 2 * H)
    u = ca.MX.sym("u", 2 * H)
    if ocp == "velocity":
        src = velocity_cost_sources("c", ("initial",), mc.multistep, n_hist)
        y = ca.vertcat(ca.Function("f", [tr.x, tr.u], [tr.nu_horizon])(hist, u), u)
        head = hist
    else:
        src = position_cost_sources("c", ("initial",), mc.multistep, n_hist, linear_output(tr.nu, tr.x, tr.u), 0.1)
        pm = pose_model(tr, H, 0.1)
        head = np.concatenate([[2.0, -1.0, 0.6], hist])
        y = ca.Function("y", [pm.p, pm.u], [pm.y])(head, u)
    lib = _compile(src, tmp_path, "c")
    import ctypes

    add = lib.c_weights_add
    add.argtypes, add.restype = [ctypes.c_void_p, ctypes.c_int], ctypes.c_int
    W = np.ascontiguousarray(mc.weights)
    slot = add(W.ctypes.data, W.size)
    ny = y.shape[0]
    yref, w = rng.normal(size=ny), rng.uniform(0.1, 10, ny)
    p = np.concatenate([head, yref, w, [slot]])
    nux = 2 * H + 1
    cost, g, Hs = np.zeros(1), np.zeros(nux), np.zeros(nux * nux)
    P = ctypes.POINTER(ctypes.c_double)
    x = np.zeros(1)
    assert lib.c_cost_ext_cost_0_fun_jac_hess((P * 4)(_P(x), _P(plan), None, _P(p)),
                                              (P * 5)(_P(cost), _P(g), _P(Hs), None, None), None, None, 0) == 0
    J = ca.jacobian(y, u)
    r = y - yref
    ref = ca.Function("r", [u], [0.5 * ca.sum1(w * r * r), ca.mtimes(J.T, w * r), ca.mtimes([J.T, ca.diag(w), J])])
    c0, g0, H0 = (np.asarray(v) for v in ref(plan))
    np.testing.assert_allclose(cost, c0.ravel(), rtol=1e-12)
    np.testing.assert_allclose(g[:-1], g0.ravel(), rtol=0, atol=1e-10 * np.abs(g0).max())
    np.testing.assert_allclose(Hs.reshape(nux, nux)[:-1, :-1], H0, rtol=0, atol=1e-10 * np.abs(H0).max())
    assert g[-1] == 0.0 and not np.any(Hs.reshape(nux, nux)[-1])  # nothing on the dummy state
