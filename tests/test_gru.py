"""The Seq2Seq GRU, the fourth predictor: trained on collected data, saved and loaded, and flown by
the velocity and position NMPC through the same public API as every other model (the controller
never asks which model it holds). The export to CasADi equal to torch is in tests/test_neural.py.

Solver builds take a minute on a loaded 2-core machine, so the closed-loop tests are marked slow.
"""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
ca = pytest.importorskip("casadi")

from usv_nmpc.config import TAU_MAX, TAU_MIN  # noqa: E402
from usv_nmpc.models import load_predictor, predictor_class  # noqa: E402

H = 10
WIDTH = 8  # tiny: the behaviour, not the thesis numbers


@pytest.fixture(scope="module", autouse=True)
def solver_cache(tmp_path_factory):
    """Solvers built here go to a fresh cache folder (a real build, no solver of an earlier run)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("USV_NMPC_CACHE", str(tmp_path_factory.mktemp("usv-cache-gru")))
        yield


@pytest.fixture(scope="module")
def data():
    from usv_nmpc.data.collect import collect_dataset

    return collect_dataset(120.0, 0, progress=False), collect_dataset(40.0, 1, progress=False)


@pytest.fixture(scope="module")
def gru(data):
    """A GRU trained briefly on 120 s of the built-in Heron's excitation (found by its registry name)."""
    cls = predictor_class("gru")
    return cls(horizon=H, width=WIDTH, head_hidden=WIDTH, batch_size=128, lr=2e-2, seed=0,
               **cls.schedule_for(25)).fit(*data, progress=False)


def test_gru_learns_the_boat(gru, data):
    from usv_nmpc.data.windows import make_windows

    assert gru.training["best_val_loss"] < 0.05 * gru.training["initial_val_loss"]
    w = make_windows(data[1].nu, data[1].tau, gru.vel_history, gru.thrust_history, 20)  # any horizon
    mse = ((gru.predict(w.nu_hist, w.tau_hist, w.tau_future) - w.target) ** 2).sum(-1).mean()
    hold = ((w.nu_hist[:, -1:, :] - w.target) ** 2).sum(-1).mean()  # "the velocity stays nu_k"
    assert mse < 0.5 * hold


def test_transition_state_is_velocity_and_hidden_state(gru):
    tr = gru.transition(H)
    assert tr.structure == "recursive" and tr.x.shape == (3 + WIDTH, 1)  # x = [nu; h], no cell state
    rng = np.random.default_rng(0)
    nu_hist = rng.uniform([-1, -0.5, -0.5], [2, 0.5, 0.5], size=(gru.vel_history, 3))
    tau_hist = rng.uniform(TAU_MIN, TAU_MAX, size=(gru.thrust_history, 2))
    x0 = tr.initial_state(nu_hist, tau_hist)
    np.testing.assert_array_equal(x0[:3], nu_hist[-1])
    (h,) = gru.encode(nu_hist, tau_hist)
    np.testing.assert_array_equal(x0[3:], h)


def test_save_load_round_trips_predictions_exactly(gru, data, tmp_path):
    loaded = load_predictor(gru.save(tmp_path / "gru"))
    assert type(loaded) is type(gru) and loaded.config == gru.config
    assert loaded.artifact_hash() == gru.artifact_hash()
    rng = np.random.default_rng(1)
    args = (rng.uniform(-1, 2, (6, gru.vel_history, 3)), rng.uniform(TAU_MIN, TAU_MAX, (6, gru.thrust_history, 2)),
            rng.uniform(TAU_MIN, TAU_MAX, (6, 15, 2)))
    np.testing.assert_array_equal(loaded.predict(*args), gru.predict(*args))
    a, b = gru.transition(H), loaded.transition(H)
    np.testing.assert_array_equal(a.initial_state(args[0][0], args[1][0]), b.initial_state(args[0][0], args[1][0]))
    fa, fb = ca.Function("a", [a.x, a.u], [a.x_next]), ca.Function("b", [b.x, b.u], [b.x_next])
    x = a.initial_state(args[0][0], args[1][0])
    np.testing.assert_array_equal(np.array(fa(x, args[2][0, 0])), np.array(fb(x, args[2][0, 0])))



def _grads_of(net, batches, weights):
    """Output and the grads of sum_k <weights_k, net(batch_k)> w.r.t. the parameters and the first batch's inputs."""
    net.zero_grad(set_to_none=True)
    inputs = [[x.clone().requires_grad_(i == 0) for x in b] for i, b in enumerate(batches)]
    outs = [net(*x) for x in inputs]
    sum((o * w).sum() for o, w in zip(outs, weights)).backward()
    return [o.detach() for o in outs], [p.grad.clone() for p in net.parameters()] + [x.grad for x in inputs[0]]


@pytest.mark.parametrize("layers", [1, 2])
def test_training_pass_is_torch_gru_to_rounding(layers):
    """Training runs a hand-written backward through time (models/gru_training.py); in float64 its
    outputs and gradients (weights and inputs) equal nn.GRU's autograd, which evaluation uses."""
    cls = predictor_class("gru")
    torch.manual_seed(layers)
    net = cls.build_net(cls(layers=layers, width=6, head_hidden=5).architecture()).double()
    g = torch.Generator().manual_seed(0)

    def batch(b, h):
        return [torch.randn(b, 5, 3, generator=g, dtype=torch.float64), torch.randn(b, 5, 2, generator=g, dtype=torch.float64),
                torch.randn(b, h, 2, generator=g, dtype=torch.float64)]

    batches = [batch(9, 7), batch(4, 3)]
    weights = [torch.randn(9, 7, 3, generator=g, dtype=torch.float64), torch.randn(4, 3, 3, generator=g, dtype=torch.float64)]
    # two graphs alive before one backward: the training pass must not reuse a buffer the first still needs
    out_t, grad_t = _grads_of(net.train(), batches, weights)
    out_e, grad_e = _grads_of(net.eval(), batches, weights)  # nn.GRU
    for a, b in zip(out_t + grad_t, out_e + grad_e):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_velocity_nmpc_tracks_a_surge_step_with_the_gru(gru):
    from usv_nmpc.control import references as refs
    from usv_nmpc.control.controller import RtiController
    from usv_nmpc.control.loop import run_closed_loop
    from usv_nmpc.control.options import VelocityOcpOptions
    from usv_nmpc.plant.heron import HeronPlant

    controller = RtiController(gru, VelocityOcpOptions(horizon=H))
    assert controller.ocp.nx == 3 + WIDTH
    log = run_closed_loop(HeronPlant(seed=0), controller, refs.constant(u=1.0), 3.0)  # 30 updates
    assert len(log.t) >= 30 and sum(log.failures.values()) == 0
    assert np.all((log.tau >= TAU_MIN - 1e-9) & (log.tau <= TAU_MAX + 1e-9))
    tail = log.true_nu[log.t >= 2.0]
    # from rest to within 15 % of the 1 m/s step in 2 s (zero thrust would stay at 0, full thrust overshoot)
    assert np.all(np.abs(tail[:, 0] - 1.0) < 0.15)
    assert np.all(np.abs(tail[:, 1:]) < 0.1)  # sway and yaw rate regulated to 0


@pytest.mark.slow
def test_position_nmpc_reaches_a_waypoint_with_the_gru(gru):
    from usv_nmpc.control.mission_run import run_mission
    from usv_nmpc.control.missions import Limits, WaypointMission
    from usv_nmpc.control.options import PositionOcpOptions
    from usv_nmpc.control.position_controller import PositionController
    from usv_nmpc.plant.heron import HeronPlant

    controller = PositionController(gru, PositionOcpOptions(horizon=H))
    mission = WaypointMission(waypoints=((8.0, 3.0),), acceptance_radius=2.0, u_ref=1.0, start=(0.0, 0.0, 0.0),
                              limits=Limits(time_limit_s=30.0), name="one waypoint")
    run = run_mission(HeronPlant(seed=0, initial_eta=mission.start), controller, mission)
    assert run.status == "completed", run.message
    assert np.min(np.hypot(*(run.true_eta[:, :2] - (8.0, 3.0)).T)) < 2.0 + 0.2
    assert run.failures["qp_status"] == 0
