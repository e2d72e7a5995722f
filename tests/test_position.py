"""Position NMPC (thesis 3.4, 4.6): pose propagation, missions as data, metrics, the closed loop's end states.

One Fossen position solver (thesis Table 4.2 parameters, H = 20) is built per module into a
temporary cache and reused by every closed-loop test.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from usv_nmpc.config import THESIS_FOSSEN_PARAMS, TS
from usv_nmpc.control.missions import (Limits, PathMission, WaypointMission, load_mission, s_mission, save_mission,
                                       star_mission)
from usv_nmpc.control.tracks import Arc, Line, Track
from doubles import untrained_seq2seq
from usv_nmpc.experiments.stages.position import path_metrics, run_metrics
from usv_nmpc.plant.base import Observation


@pytest.fixture(scope="module", autouse=True)
def solver_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("USV_NMPC_CACHE", str(tmp_path_factory.mktemp("usv-cache-position")))
        yield


@pytest.fixture(scope="module")
def fossen():
    from usv_nmpc.models.fossen import FossenModel

    return FossenModel(dict(THESIS_FOSSEN_PARAMS))


@pytest.fixture(scope="module")
def controller(fossen):
    from usv_nmpc.control.options import PositionOcpOptions
    from usv_nmpc.control.position_controller import PositionController

    return PositionController(fossen, PositionOcpOptions(horizon=20))


def _fly(controller, mission, noise_std=0.0, plant=None):
    from usv_nmpc.control.mission_run import run_mission
    from usv_nmpc.plant.heron import HeronPlant

    plant = plant or HeronPlant(seed=0, noise_std=noise_std, initial_eta=mission.start)
    return run_mission(plant, controller, mission)


# ------------------------------------------------------------------ formulation (no solver)

def test_recursive_pose_rollout_is_the_midpoint_update_of_the_model(fossen):
    """x_pos = [eta; nu]: the pose follows eqs. (3.23-3.24) on the model's own velocity prediction."""
    from usv_nmpc.control.pose import midpoint_pose, pose_model

    H = 6
    pm = pose_model(fossen.transition(H), H, TS)
    rng = np.random.default_rng(1)
    plan = rng.uniform(-10, 30, size=(H, 2))
    eta, nu = np.array([1.0, -2.0, 0.7]), np.array([1.2, 0.1, 0.3])
    x0 = np.r_[eta[:2], math.cos(eta[2]), math.sin(eta[2]), nu]  # heading carried as (cos, sin)
    rows = np.asarray(pm.rollout(x0, plan.ravel())[0])
    for i in range(H):
        nu1 = fossen.step(nu, plan[i])
        eta = midpoint_pose(eta, nu, nu1, TS)
        nu = nu1
        np.testing.assert_allclose(rows[i + 1], np.r_[eta[:2], math.atan2(math.sin(eta[2]), math.cos(eta[2])), nu],
                                   atol=1e-10)


def test_condensed_outputs_stack_stages_and_end_on_the_last_pose():
    """MS-MLP form: y = [y_k .. y_{k+H-1} (9 each); h_x(eta_{k+H}, nu_{k+H})] built from nu_horizon."""
    import casadi as ca

    from usv_nmpc.control.pose import NY, NY_X, midpoint_pose, pose_model
    from doubles import random_msmlp

    H = 4
    model = random_msmlp(H, width=8)
    tr = model.transition(H)
    pm = pose_model(tr, H, TS)
    rng = np.random.default_rng(2)
    hist = np.asarray(tr.initial_state(rng.normal(0, 0.3, (5, 3)), rng.uniform(0, 20, (4, 2)))).ravel()
    p = np.r_[3.0, 4.0, -0.5, hist]
    plan = rng.uniform(0, 30, 2 * H)
    y = np.asarray(ca.Function("y", [pm.p, pm.u], [pm.y])(p, plan)).ravel()
    assert y.shape == (NY * H + NY_X,)
    nus = np.asarray(ca.Function("n", [tr.x, tr.u], [tr.nu_horizon])(hist, plan)).reshape(H, 3)
    nu0 = np.asarray(ca.Function("n0", [tr.x], [tr.nu])(hist)).ravel()
    eta, nu = p[:3], nu0
    for i in range(H):
        np.testing.assert_allclose(y[NY * i:NY * i + NY], np.r_[eta[:2], math.cos(eta[2]), math.sin(eta[2]), nu,
                                                                plan[2 * i:2 * i + 2]], atol=1e-10)
        eta = midpoint_pose(eta, nu, nus[i], TS)
        nu = nus[i]
    np.testing.assert_allclose(y[NY * H:], np.r_[eta[:2], math.cos(eta[2]), math.sin(eta[2]), nu], atol=1e-10)


def _compiled_step(src: str, name: str, tmp_path, weights: np.ndarray):
    """Build a CasADi-ABI function (x, u, W) -> (x_next, J^T) with its workspace (W: the model's weight block);
    caller -> (x_next, d x_next / d [u; x])."""
    import ctypes
    import subprocess

    c_file, so = tmp_path / f"{name}.c", tmp_path / f"{name}.so"
    c_file.write_text(src)
    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-o", str(so), str(c_file), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    sz = [ctypes.c_int(0) for _ in range(4)]
    getattr(lib, f"{name}_work")(*[ctypes.byref(v) for v in sz])
    assert sz[0].value == 3 and sz[1].value == 2
    iw, w = np.zeros(max(sz[2].value, 1), dtype=np.intc), np.zeros(max(sz[3].value, 1))
    fun, P = getattr(lib, name), ctypes.POINTER(ctypes.c_double)

    def call(x, u):
        x, u = np.ascontiguousarray(x, float), np.ascontiguousarray(u, float)
        xn, jac = np.zeros(x.size), np.zeros((x.size, x.size + u.size))  # row i = column i of J^T
        assert fun((P * 3)(x.ctypes.data_as(P), u.ctypes.data_as(P), W.ctypes.data_as(P)),
                   (P * 2)(xn.ctypes.data_as(P), jac.ctypes.data_as(P)),
                   iw.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), w.ctypes.data_as(P), 0) == 0
        return xn, jac

    W = np.ascontiguousarray(weights, float)

    return call


@pytest.mark.parametrize("source", ["synthetic", "seq2seq", "seq2seq-copy"])
def test_c_position_step_and_jacobian_equal_the_mx_ones(source, tmp_path):
    """The one C function of the recursive position stage (model C step + pose update + chain rule) is the
    MX step x_pos+ and both its MX Jacobians (the chained model Jacobian and CasADi's AD); both for a
    model C step that writes its Jacobian in place (jac_layout) and one that does not (copied)."""
    import casadi as ca

    from usv_nmpc.codegen.sources import model_code
    from usv_nmpc.control.pose import NP, pose_model
    from doubles import random_seq2seq

    tr = random_seq2seq(seed=3).transition(5) if source == "synthetic" else untrained_seq2seq(1).transition(5)
    direct = source != "seq2seq-copy"  # else: the model's C step written through a workspace, then copied
    pm = pose_model(tr, 5, TS, in_place=direct)
    assert pm.c_fun_jac is not None and pm.jac_xu is not None
    src = pm.c_fun_jac("pstep")
    assert ("memcpy(col + " not in src) == direct  # in place: no copy of the model's Jacobian columns
    call = _compiled_step(src, "pstep", tmp_path, model_code(tr.hooks).weights)
    n = pm.x.shape[0]
    ux = ca.vertcat(pm.u, pm.x)
    f = ca.Function("f", [pm.x, pm.u], [pm.x_next, ca.horzcat(pm.jac_xu[:, n:], pm.jac_xu[:, :n]),
                                        ca.jacobian(pm.x_next, ux)])
    rng = np.random.default_rng(4)
    for _ in range(6):
        x = rng.normal(size=n)
        psi = rng.uniform(-math.pi, math.pi)
        x[:NP] = rng.normal(0, 20), rng.normal(0, 20), math.cos(psi), math.sin(psi)
        x[NP:NP + 3] = rng.normal(0, 0.8, 3)  # surge, sway, yaw rate
        u = rng.uniform(-19.88, 33.6, size=2)
        xn, J = call(x, u)
        xn_mx, J_chain, J_ad = (np.asarray(v) for v in f(x, u))
        np.testing.assert_allclose(xn, xn_mx.ravel(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, J_chain, rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, J_ad, rtol=0, atol=1e-12)


def test_models_without_a_c_step_keep_the_mx_path(fossen):
    from usv_nmpc.control.pose import pose_model

    assert pose_model(fossen.transition(5), 5, TS).c_fun_jac is None


def test_c_position_solver_gives_the_mx_closed_loop():
    """Seq2Seq position NMPC with the C stage function, C encoder and the step condensed on the outputs
    gives the thrusts of the MX dynamics (chained analytic Jacobian), the NumPy encoder and acados's
    own condensing."""
    from usv_nmpc.codegen.x0 import CInitialState
    from usv_nmpc.control.missions import STAR_Q, STAR_R
    from usv_nmpc.control.options import PositionOcpOptions
    from usv_nmpc.control.pose import NP
    from usv_nmpc.control.position_controller import PositionController

    H = 6
    m = untrained_seq2seq(seed=5)
    fast = PositionController(m, PositionOcpOptions(horizon=H, Q=STAR_Q, R=STAR_R))
    plain = PositionController(m, PositionOcpOptions(horizon=H, Q=STAR_Q, R=STAR_R, hpipm_cond_alg=0, c_stage_io=False),
                               transition=m.transition(H, c_code=False))
    key_fast, key_plain = fast.ocp.handle.meta["key_obj"], plain.ocp.handle.meta["key_obj"]
    assert key_fast.get("c_fun_jac") and key_fast.get("c_initial_state") and "c_fun_jac" not in key_plain
    assert isinstance(fast.ocp.compiled_x0, CInitialState) and plain.ocp.compiled_x0 is None
    assert fast.ocp.io is not None and plain.ocp.io is None  # one C call vs the Python set/get path
    assert fast.ocp.io.step_kind() == 2  # the RTI step condensed on the outputs (codegen/output_condensing.py)
    fast.reset()
    plain.reset()
    ref = np.tile([6.0, 3.0, math.cos(0.8), math.sin(0.8), 1.0, 0.0, 0.0], (H + 1, 1))
    nu, eta = np.array([0.3, 0.0, 0.0]), np.zeros(3)
    for k in range(15):  # both fed the same measurements (the fast controller's own prediction)
        tau_fast, tau_plain = fast(nu, eta, ref), plain(nu, eta, ref)
        np.testing.assert_allclose(tau_fast, tau_plain, rtol=0, atol=1e-8)
        assert fast.statuses[-1] == 0 and plain.statuses[-1] == 0
        np.testing.assert_allclose(fast.ocp.states(), plain.ocp.states(), rtol=0, atol=1e-8)
        x1 = fast.ocp.states()[1]
        eta, nu = np.array([x1[0], x1[1], math.atan2(x1[3], x1[2])]), x1[NP:NP + 3]
    assert np.abs(fast.plan).max() > 1.0  # the loop did steer
    with pytest.raises(RuntimeError, match="rejected a buffer of"):  # a wrong x0 length never reaches acados
        fast.ocp.io.prepare(np.zeros(fast.ocp.nx - 1), ref)


# ------------------------------------------------------------------ missions and metrics

def test_star_has_ten_alternating_points():
    m = star_mission()
    r = np.hypot(*np.asarray(m.waypoints).T)
    assert len(m.waypoints) == 10
    assert np.allclose(r[0::2], r[0]) and np.allclose(r[1::2], r[1]) and r[1] < r[0]
    assert m.acceptance_radius == 4.0 and m.u_ref == 1.5


def test_track_distance_is_exact_at_known_offsets():
    m = s_mission()
    tr = m.track
    line, arc1, arc2 = tr.segments[0], tr.segments[1], tr.segments[2]
    pts, want = [], []
    for th, d in ((-0.3, 0.5), (0.4, -0.7), (1.2, 0.25)):  # radial offsets on the first half circle
        pts.append(np.asarray(arc1.center) + (arc1.radius + d) * np.array([math.cos(th), math.sin(th)]))
        want.append(abs(d))
    th = math.pi / 2 + 0.5  # second (clockwise) half circle: angle from its centre, start at -90 deg
    pts.append(np.asarray(arc2.center) + (arc2.radius - 0.33) * np.array([math.cos(-th), math.sin(-th)]))
    want.append(0.33)
    pts.append([3.0, -0.42])  # below the lead-in
    want.append(0.42)
    end = tr.point(tr.length)
    pts.append(end + [1.5, 0.0])  # beyond the end along the tangent: distance to the end point
    want.append(1.5)
    np.testing.assert_allclose(tr.distances(pts), want, atol=1e-12)
    met = path_metrics(m, pts)
    assert met["mean_dist"] == pytest.approx(np.mean(want), abs=1e-12)
    assert met["max_dist"] == pytest.approx(max(want), abs=1e-12)
    on_track = np.array([tr.point(s) for s in np.linspace(0, tr.length, 50)])
    assert path_metrics(m, on_track)["fit"] == pytest.approx(100.0)


def test_mission_json_round_trip(tmp_path):
    for m in (s_mission(), star_mission()):
        f = save_mission(m, tmp_path / f"{m.name}.json")
        back = load_mission(f)
        assert type(back) is type(m) and back.u_ref == m.u_ref and back.Q == m.Q
        if isinstance(m, PathMission):
            assert back.track.length == pytest.approx(m.track.length)
            assert np.allclose(back.start, m.start)
        else:
            assert np.allclose(back.waypoints, m.waypoints)


def test_mission_weights_in_a_file_are_si_unless_it_says_heron(tmp_path):
    """Weights a file gives fly as given; the thesis's (no weights, or "units": "heron") fly in the boat's units."""
    base = {"type": "waypoints", "waypoints": [[0, 0], [10, 0]]}
    cases = ((base, True), ({**base, "weights": {"Q": [1] * 7}}, False),
             ({**base, "weights": {"Q": [1] * 7, "units": "heron"}}, True))
    for d, heron in cases:
        f = tmp_path / "m.json"
        f.write_text(json.dumps(d))
        m = load_mission(f)
        assert m.thesis_weights is heron
        save_mission(m, f)  # written with its units, read back the same
        assert load_mission(f).thesis_weights is heron and json.loads(f.read_text())["weights"]["units"] == \
            ("heron" if heron else "si")
    f.write_text(json.dumps({**base, "weights": {"units": "newtons"}}))
    with pytest.raises(ValueError, match=r"m.json: field 'weights.units' must be 'si' or 'heron', got 'newtons'"):
        load_mission(f)


@pytest.mark.parametrize("patch, field", [
    ({"acceptance_radius": -1}, "acceptance_radius"),
    ({"waypoints": [[0, 0], [1]]}, "waypoints[1]"),
    ({"speed": 2.0}, "speed"),
    ({"weights": {"Q": [1, 2, 3]}}, "weights.Q"),
])
def test_bad_mission_json_names_file_and_field(tmp_path, patch, field):
    d = {"type": "waypoints", "waypoints": [[0, 0], [10, 0]]}
    d.update(patch)
    f = tmp_path / "mine.json"
    f.write_text(json.dumps(d))
    with pytest.raises(ValueError) as exc:
        load_mission(f)
    assert str(f) in str(exc.value) and field in str(exc.value)


def test_broken_track_is_rejected(tmp_path):
    f = tmp_path / "gap.json"
    f.write_text(json.dumps({"type": "path", "segments": [
        {"type": "line", "from": [0, 0], "to": [5, 0]},
        {"type": "arc", "center": [5, 3], "radius": 4, "start_deg": -90, "sweep_deg": 90}]}))
    with pytest.raises(ValueError, match=r"gap.json.*segment 1 starts"):
        load_mission(f)


def test_cli_bad_map_file_is_a_clear_error(tmp_path, capsys):
    from usv_nmpc.cli import main

    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"type": "waypoints", "waypoints": "north"}))
    rc = main(["control", "position", "--map", str(f), "--out", str(tmp_path / "o")])
    assert rc == 2  # a user error: one line, exit 2
    assert "bad.json" in capsys.readouterr().err


# ------------------------------------------------------------------ closed loop

def test_fossen_completes_a_three_waypoint_mission(controller):
    wps = ((10.0, 0.0), (10.0, 10.0), (0.0, 10.0))
    mission = WaypointMission(waypoints=wps, acceptance_radius=2.0, u_ref=1.5, start=(0.0, 0.0, 0.0),
                              limits=Limits(time_limit_s=60.0), name="three")
    run = _fly(controller, mission)
    assert run.status == "completed", run.message
    assert run.completion_s is not None and run.completion_s < 45.0
    for w in wps:  # each acceptance circle was entered
        assert np.min(np.hypot(*(run.true_eta[:, :2] - w).T)) < 2.0 + 0.2
    assert np.all(np.diff(run.target) >= 0)  # waypoints in order
    assert run.failures["qp_status"] == 0
    assert np.all(run.tau >= -19.88 - 1e-9) and np.all(run.tau <= 33.6 + 1e-9)
    # the run's saturation: its updates (all rows but the final sample) with a thruster within 1 % of a bound
    near = (run.tau[:-1] <= -19.88 + 0.5348) | (run.tau[:-1] >= 33.6 - 0.5348)
    assert run.saturation["updates"] == len(run.tau) - 1
    assert run.saturation["share"] == pytest.approx(near.any(axis=1).mean()) and 0.0 < run.saturation["share"] < 1.0


def test_repeated_flights_pool_the_timing_and_keep_the_first_trajectory(fossen, controller):
    """fly(timing_flights=3): the seeded plant repeats the flight, the time per update pools every flight."""
    from usv_nmpc.experiments.stages.position import fly

    mission = WaypointMission(waypoints=((8.0, 0.0),), acceptance_radius=2.0, u_ref=1.5, start=(0.0, 0.0, 0.0),
                              limits=Limits(time_limit_s=30.0), name="one")
    ctrls = {"fossen": controller}
    one = fly(mission, {"fossen": fossen}, noise_std=0.1, controllers=ctrls)["fossen"]
    three = fly(mission, {"fossen": fossen}, noise_std=0.1, controllers=ctrls, timing_flights=3)["fossen"]
    np.testing.assert_array_equal(three.true_eta, one.true_eta)  # same seed, same boat path
    t = three.timing_ms
    n_one = len(one.t) - 2  # without the cold first update and the final row
    assert t["flights"] == 3 and t["n"] == 3 * n_one and len(t["flight_means"]) == 3
    assert min(t["flight_means"]) <= t["mean"] <= max(t["flight_means"])
    assert t["max"] >= max(t["flight_means"]) and t["max"] >= t["median"]
    assert "flights" not in one.timing_ms  # a single flight keeps run_mission's own summary
    assert run_metrics(mission, three)["timing_ms"]["flight_means"] == t["flight_means"]  # JSON-ready


def test_fossen_follows_the_s_track_start(controller):
    """A short path mission (lead-in and the first quarter circle) ends at the end of the track."""
    tr = Track([Line((0.0, 0.0), (6.0, 0.0)), Arc((6.0, 4.0), 4.0, -math.pi / 2, math.pi / 2)])
    mission = PathMission(track=tr, u_ref=1.5, limits=Limits(time_limit_s=30.0), name="quarter")
    run = _fly(controller, mission, noise_std=0.1)
    assert run.status == "completed", run.message
    assert path_metrics(mission, run.true_eta[:, :2])["mean_dist"] < 0.5


def test_unreachable_waypoint_times_out(controller):
    mission = WaypointMission(waypoints=((300.0, 0.0),), start=(0.0, 0.0, 0.0),
                              limits=Limits(time_limit_s=3.0), name="far")
    run = _fly(controller, mission)
    assert run.status == "timeout" and run.completion_s is None
    assert run.t[-1] == pytest.approx(3.0, abs=TS + 1e-9)


def test_no_progress_is_stuck(controller):
    # demand more progress than the boat can make in 1 s
    mission = WaypointMission(waypoints=((40.0, 0.0),), start=(0.0, 0.0, 0.0),
                              limits=Limits(time_limit_s=30.0, stuck_time_s=1.0, stuck_progress_m=50.0), name="slow")
    run = _fly(controller, mission)
    assert run.status == "stuck" and run.completion_s is None
    assert run.t[-1] < 2.0


class _BrokenPlant:
    """Odometry that turns non-finite after a few steps."""

    ts = TS

    def __init__(self):
        self.k = 0

    def _obs(self):
        bad = self.k > 3
        v = np.full(3, np.nan) if bad else np.zeros(3)
        return Observation(t=self.k * TS, nu=v, eta=v.copy(), true_nu=v.copy(), true_eta=v.copy())

    def reset(self):
        self.k = 0
        return self._obs()

    def step(self, tau):
        self.k += 1
        return self._obs()


def test_non_finite_state_is_diverged(controller):
    mission = WaypointMission(waypoints=((20.0, 0.0),), name="nan")
    run = _fly(controller, mission, plant=_BrokenPlant())
    assert run.status == "diverged" and run.completion_s is None


def test_cli_flies_a_user_mission_file(controller, tmp_path, capsys):
    """`control position --map FILE`: a user's waypoint file is flown; metrics and figures are written."""
    from usv_nmpc.cli import main

    f = tmp_path / "square.json"
    f.write_text(json.dumps({"type": "waypoints", "name": "square", "waypoints": [[8, 0], [8, 8]],
                             "acceptance_radius": 2.5, "u_ref": 1.5, "time_limit_s": 40,
                             "start": {"x": 0, "y": 0, "psi_deg": 0}}))
    out = tmp_path / "run"
    rc = main(["control", "position", "--map", str(f), "--model", "fossen", "--noise-std", "0.1",
               "--out", str(out), "--no-progress"])
    assert rc == 0, capsys.readouterr()
    doc = json.loads((out / "square_metrics.json").read_text())
    assert doc["metrics"]["fossen"]["status"] == "completed"
    assert doc["metrics"]["fossen"]["completion_s"] > 0
    for fig in doc["figures"]:
        assert (out / fig).stat().st_size > 10_000


def test_cli_exits_3_when_the_mission_is_not_completed(controller, tmp_path, capsys):
    """A waypoint out of reach in the time limit: the run is written, marked and the command exits 3."""
    from usv_nmpc.cli import main
    from usv_nmpc.utils.io import OUTPUT_MARKER

    f = tmp_path / "far.json"
    f.write_text(json.dumps({"type": "waypoints", "name": "far", "waypoints": [[300, 0]], "time_limit_s": 3}))
    out = tmp_path / "run"
    rc = main(["control", "position", "--map", str(f), "--model", "fossen", "--noise-std", "0", "--out", str(out),
               "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 3, captured
    doc = json.loads((out / "far_metrics.json").read_text())
    assert doc["metrics"]["fossen"]["status"] == "timeout" and doc["metrics"]["fossen"]["completion_s"] is None
    assert "far / fossen: timeout (" in captured.out and (out / OUTPUT_MARKER).is_file()


def test_position_table_times_plain_acados_on_the_same_ocp(fossen, controller):
    """Table 4.10's "x plain acados": the plain-acados position OCP flown beside ours on the star map,
    interleaved; the same first thrust (same OCP), the cold first update left out, recursive models only."""
    from doubles import random_msmlp
    from usv_nmpc.experiments.peers.timing import position_vs_plain

    peer = position_vs_plain(fossen, controller, star_mission(), n_updates=8)
    assert peer["first_thrust_diff"] <= 1e-6 and peer["first_thrust_ok"]
    assert peer["usv_nmpc"]["n"] == peer["plain_acados"]["n"] == 7
    assert peer["qp_failures"] == {"usv_nmpc": 0, "plain_acados": 0}
    ratio = peer["plain_acados"]["cpu_median_ms"] / peer["usv_nmpc"]["cpu_median_ms"]
    assert peer["ratio_cpu_median"] == pytest.approx(ratio)
    assert "recursive models only" in position_vs_plain(random_msmlp(20), controller, star_mission())["skipped"]
    assert peer["turn"] == 8  # fewer updates than a turn: one turn each


def test_peers_fly_in_turns_each_loop_in_its_own_order():
    """The timing race's turns: `block` consecutive updates of one loop, the loops' order rotated every
    round, each loop's own updates 0 .. n-1 in order (the same closed loops whatever the turn)."""
    from usv_nmpc.experiments.peers.timing import interleave

    def calls(n, block, loops=2):
        seen = []
        interleave([lambda k, j=j: seen.append((j, k)) for j in range(loops)], n, block)
        return seen

    assert calls(3, 1) == [(0, 0), (1, 0), (1, 1), (0, 1), (0, 2), (1, 2)]  # update by update
    assert calls(7, 3) == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (1, 3), (1, 4), (1, 5),
                           (0, 3), (0, 4), (0, 5), (0, 6), (1, 6)]
    for n, block in ((150, 25), (30, 25), (10, 40)):
        seen = calls(n, block, loops=3)
        assert all([k for j, k in seen if j == i] == list(range(n)) for i in range(3))
    with pytest.raises(ValueError, match="block"):
        interleave([lambda k: None], 5, 0)
