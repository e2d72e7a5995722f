"""The plant's own equations as a reference model, the saturation share and the open-loop ceilings."""
from __future__ import annotations

import math

import numpy as np
import pytest

import usv_nmpc.models  # noqa: F401  (registers every model)
from usv_nmpc.config import THRUST_MAX, THRUST_MIN
from usv_nmpc.control.saturation import saturation
from usv_nmpc.models.registry import competitor_models, is_reference, model_info, reference_models
from usv_nmpc.models.truth import ModelUnavailable, TruthModel, equations_for_plant
from usv_nmpc.plant.heron import HeronPlant

TRUTH = reference_models()[0]


def _fly(plant, tau):
    """True (u, v, r) at t_0 .. t_N of the plant under the thrusts tau (N, 2), from rest."""
    out = [plant.reset().true_nu]
    for t in tau:
        out.append(plant.step(t).true_nu)
    return np.asarray(out)


def _thrusts(n, seed):
    rng = np.random.default_rng(seed)
    tau = rng.uniform(THRUST_MIN, THRUST_MAX, (n, 2))
    tau[::7] = THRUST_MAX  # bounds and zero thrust (a knot of Table 4.1) held for a while
    tau[3::11] = THRUST_MIN
    tau[5::13] = 0.0
    return tau


@pytest.mark.parametrize("latency", [0.05, 0.0])
def test_the_truth_model_predicts_the_plant_to_1e9_in_numpy_and_in_casadi(latency):
    import casadi as ca

    plant = HeronPlant(latency=latency)
    tau = _thrusts(70, seed=1)
    nu = _fly(plant, tau)
    model = TruthModel(equations_for_plant(plant))
    W, H = model.thrust_history, 20
    padded = np.vstack([np.zeros((W, 2)), tau])  # nothing commanded before t = 0
    anchors = [0, 4, 25, 45]
    hist = np.stack([padded[k:k + W] for k in anchors])
    fut = np.stack([tau[k:k + H] for k in anchors])
    target = np.stack([nu[k + 1:k + 1 + H] for k in anchors])
    pred = model.predict(nu[anchors][:, None, :], hist, fut)
    assert np.abs(pred - target).max() < 1e-9
    tr = model.transition(H)
    step = ca.Function("step", [tr.x, tr.u], [tr.x_next])
    for i, k in enumerate(anchors[:2]):
        x = tr.initial_state(nu[k][None], hist[i])
        for j in range(H):
            x = np.asarray(step(x, fut[i, j])).ravel()
            assert np.abs(x[:3] - target[i, j]).max() < 1e-9
    assert model.equations.n_inputs == (1 if latency else 0)  # the half-step latency is one input state


def test_fit_reads_the_plant_from_the_data_and_refuses_data_without_one(tmp_path):
    from usv_nmpc.data.collect import collect_dataset
    from usv_nmpc.data.dataset import read_dataset, write_dataset
    from usv_nmpc.models.base import load_predictor

    ds = collect_dataset(3.0, 0, plant=HeronPlant(latency=0.13), progress=False)
    write_dataset(tmp_path / "d.csv", ds)
    model = TruthModel().fit(read_dataset(tmp_path / "d.csv"))
    assert model.equations.latency == pytest.approx(0.13) and model.equations.n_inputs == 2
    assert model.summary["exact"] and model.summary["latency_s"] == pytest.approx(0.13)
    back = load_predictor(model.save(tmp_path / "truth"))
    assert isinstance(back, TruthModel) and back.artifact_hash() == model.artifact_hash()
    ds.meta = {}  # a hand-made record: no plant to take equations from
    with pytest.raises(ModelUnavailable, match="no plant record"):
        TruthModel().fit(ds)


class _HookBoat(HeronPlant):
    """A plugin boat offering its equations through the optional hook (here the Heron's own)."""

    def __init__(self, **kw):
        super().__init__(**kw)

    def truth_model(self):
        return TruthModel(equations_for_plant(HeronPlant(latency=0.0)))


def test_a_plant_offers_its_equations_through_the_hook():
    from usv_nmpc.models.truth import _hook_model

    assert isinstance(_hook_model(_HookBoat()), TruthModel)
    assert _hook_model(object()) is None


def test_the_reference_is_registered_but_never_a_competitor():
    from usv_nmpc.experiments.robustness.stats import ranked, winner
    from usv_nmpc.experiments.study_models import competitors, identified_models

    assert model_info(TRUTH).reference and is_reference(TRUTH) and is_reference(f"{TRUTH} noisy")
    assert TRUTH not in competitor_models() and TRUTH in identified_models()
    assert not any(model_info(m).reference for m in competitor_models())
    assert competitors(["fossen", TRUTH, "msmlp"]) == ["msmlp", "fossen"]
    point = {"noise_std": 0.1, "latency_ms": 50.0, "current": 0.0}
    cell = lambda v: {"mean": v, "std": 0.0, "n": 1, "values": [v], "by_seed": {"0": v}}  # noqa: E731
    table = {"models": ["fossen", TRUTH], "rows": [{"point": point, "model": "fossen", "noisy-yaw": cell(80.0)},
                                                   {"point": point, "model": TRUTH, "noisy-yaw": cell(90.0)}]}
    assert winner(table, point, "noisy-yaw") == "fossen"  # the ceiling is higher, but it does not win
    assert [m for m, _ in ranked(table, point, "noisy-yaw")] == ["fossen"]


def test_adding_the_reference_leaves_the_other_models_windows_and_numbers_alone():
    from usv_nmpc.data.collect import collect_dataset
    from usv_nmpc.experiments.evaluation import evaluate_horizon
    from usv_nmpc.models.fossen import FossenModel

    val = collect_dataset(8.0, 3, plant=HeronPlant(), progress=False)
    fossen = FossenModel.thesis()
    alone = evaluate_horizon({"fossen": fossen}, val, 5)
    both = evaluate_horizon({"fossen": fossen, TRUTH: TruthModel().fit(val)}, val, 5)
    assert both.n_windows == alone.n_windows and both.mse["fossen"] == alone.mse["fossen"]
    assert both.mse[TRUTH] < 1e-12  # the plant's own equations, from the first window on


def test_saturation_counts_updates_with_either_thruster_near_a_bound():
    lo, hi = -20.0, 30.0  # range 50 N: within 0.5 N of a bound counts
    tau = np.array([[29.6, 0.0], [0.0, -19.6], [10.0, 10.0], [29.4, -19.6], [-20.0, 30.0], [5.0, 29.0]])
    s = saturation(tau, lo, hi)  # rows 1, 2, 4, 5 (29.4 and 29.0 are more than 0.5 N from 30)
    assert s["share"] == pytest.approx(4 / 6) and s["updates"] == 6
    assert s["left"] == pytest.approx(2 / 6) and s["right"] == pytest.approx(3 / 6)
    keep = np.array([True, True, True, False, False, True])  # e.g. stale updates left out
    assert saturation(tau, lo, hi, keep=keep)["share"] == pytest.approx(2 / 4)
    per = saturation(tau, (-20.0, -19.0), (30.0, 29.0))  # per-thruster bounds: F_right in [-19, 29] N
    assert per["right"] == pytest.approx(4 / 6)  # within 0.48 N: -19.6 (beyond), 30, 29 count


def test_the_dynamic_program_finds_the_known_optimum_of_a_tiny_problem():
    from usv_nmpc.experiments.ceilings import scalar_program

    def phi(x, d):  # an integrator: x_{k+1} = x_k + d_k, |d| <= 1
        return x + d

    targets = np.array([0.0, 0.5, 3.0, 3.0])
    res = scalar_program(phi, 0.0, targets, np.ones(4), -1.0, 1.0, 0.01, (-4.0, 4.0))
    # best: x = 0, 1, 2, 3 (errors 0, 0.5, 1, 0): 1.25; the cell form bounds it from below within the grid
    assert 1.25 - 0.05 < res["bound_sse"] <= 1.25 + 1e-9
    assert res["path_sse"] == pytest.approx(1.25, abs=1e-6)
    assert np.allclose(res["states"], [0.0, 1.0, 2.0, 3.0]) and np.all(np.abs(res["d"]) <= 1.0 + 1e-12)


def test_the_yaw_bound_holds_against_sequences_flown_on_the_plant():
    from usv_nmpc.control.references import Reference, Sinusoid
    from usv_nmpc.experiments.ceilings import velocity_ceiling
    from usv_nmpc.models.metrics import fit_percent

    plant = HeronPlant()
    eq = equations_for_plant(plant)
    ref = Reference([Sinusoid("r", 0.0, 1.5, 0.2)])
    c = velocity_ceiling(eq, ref, 5.0, 2, 0.0, THRUST_MIN, THRUST_MAX)
    assert c["kind"] == "bound" and c["fit"] >= c["best_found"] >= c["on_plant"]
    target = ref.at(0.1 * np.arange(50))[:, 2]
    rng = np.random.default_rng(0)
    for _ in range(3):  # random bang-bang-ish differential sequences never beat the bound
        d = np.clip(rng.normal(0, 40, 49), -53.0, 53.0)
        tau = np.column_stack([6.86 - d / 2, 6.86 + d / 2])
        r = _fly(plant, tau)[:, 2]
        assert fit_percent(target, r) <= c["fit"]
    flown = _fly(plant, np.asarray(c["thrusts"]))[:, 2]
    assert fit_percent(target, flown) == pytest.approx(c["on_plant"])


def test_the_map_ceilings_on_known_geometry():
    from usv_nmpc.experiments.map_ceilings import shortest_disc_path, speed_bound

    assert shortest_disc_path((0.0, 0.0), [(10.0, 0.0)], 4.0) == pytest.approx(6.0, abs=1e-6)
    # a detour to (10, 0) (a disc of 1 um) by way of the disc of radius 1 around (5, 5): through (5, 4)
    got = shortest_disc_path((0.0, 0.0), [(5.0, 5.0), (10.0, 0.0)], 1.0)
    assert got == pytest.approx(2 * math.hypot(5.0, 4.0) - 1.0, abs=1e-4)  # the last disc's radius 1 too
    eq = equations_for_plant(HeronPlant())
    top = speed_bound(eq, 2 * THRUST_MAX)
    assert 2.74 < top < 3.5  # above the straight-line top speed (heron.md: about 2.74 m/s)


def test_without_plant_equations_the_reference_stage_says_why_and_the_study_goes_on(tmp_path):
    from usv_nmpc.data.collect import collect_dataset
    from usv_nmpc.data.dataset import write_dataset
    from usv_nmpc.experiments import study_models
    from usv_nmpc.experiments.pipeline import RunContext
    from usv_nmpc.experiments.stages import identification as ident

    ds = collect_dataset(3.0, 0, plant=HeronPlant(), progress=False)
    ds.meta = {}  # e.g. a bag from a real boat: no plant record
    write_dataset(tmp_path / "train.csv", ds)
    write_dataset(tmp_path / "val.csv", ds)
    ctx = RunContext(out=tmp_path, options={"progress": False})
    ctx._results["data"], ctx._dirs["data"] = {"train": "train.csv", "val": "val.csv"}, tmp_path
    stage = {s.name: s for s in ident.stages()}[TRUTH]
    res = stage.run(ctx, tmp_path / "truth")
    assert res[TRUTH]["available"] is False and "not available" in res[TRUTH]["note"]
    ctx._results[TRUTH], ctx._dirs[TRUTH] = res, tmp_path / "truth"
    assert TRUTH not in study_models.identified_paths(ctx)  # the later stages fly the others
    assert "not available" in study_models.unavailable_references(ctx)[TRUTH]
    assert "Not available on this boat" in stage.report(ctx, res)


def test_the_ceiling_block_flags_a_task_where_even_the_truth_nmpc_saturates():
    from usv_nmpc.experiments.stages.velocity_ceilings import ceiling_block
    from usv_nmpc.experiments.stages.velocity_tables import format_velocity_tables

    ol = {"kind": "bound", "fit": 91.6, "best_found": 91.4, "on_plant": 85.0, "method": "dynamic program",
          "relaxations": ["no thruster lag"], "available": True}
    res = {"noisy_fit": {"yaw": {"fossen": 81.1, TRUTH: 80.1}, "surge": {"fossen": 90.0, TRUTH: 91.0}},
           "saturation": {"noisy-yaw": {"20": {"fossen": 0.9, TRUTH: 0.86}},
                          "noisy-surge": {"20": {"fossen": 0.3, TRUTH: 0.05}}}}
    res["ceilings"] = ceiling_block(res, {"noisy-yaw": ol, "noisy-surge": dict(ol, kind="best found")}, [TRUTH], {})
    assert res["ceilings"]["noisy-yaw"]["measures_the_thrusters"]
    assert not res["ceilings"]["noisy-surge"]["measures_the_thrusters"]
    assert res["ceilings"]["noisy-yaw"]["truth_nmpc"][TRUTH] == {"fit": {"20": 80.1}, "saturation": {"20": 0.86}}
    md = format_velocity_tables(res)
    assert "noisy-yaw: the truth NMPC saturates in more than half of the updates" in md
    assert "noisy-surge: the truth NMPC" not in md
    assert "| Fossen | 81.10 | 90 |" in md  # fit, saturated share, thesis
    assert "| open-loop ceiling, any controller (bound) | 91.60 | |" in md
