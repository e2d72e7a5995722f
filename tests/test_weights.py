"""Weights as data: one compiled solver per (architecture, horizon, OCP), every model's numbers set at load.

Two models of one architecture and different weights share one build, fly interleaved in one process
(distinct weight blocks in the one library), and each gives the thrusts of its own CasADi path (the
MX expressions with its numbers compiled in, a solver of its own).
"""
from __future__ import annotations

import dataclasses
import os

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
    old = os.environ.get("USV_NMPC_CACHE")
    os.environ["USV_NMPC_CACHE"] = str(tmp_path_factory.mktemp("usv-cache"))
    yield
    if old is None:
        os.environ.pop("USV_NMPC_CACHE", None)
    else:
        os.environ["USV_NMPC_CACHE"] = old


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
