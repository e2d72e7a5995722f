"""Tasks and maps the boat can fly: the feasible variants (control/feasible.py), the truth NMPC's
saturation on them, the study's results and tables beside the thesis's tasks, and the grid on them."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from usv_nmpc.control import feasible as fz
from usv_nmpc.control.missions import get_mission
from usv_nmpc.data.capability import BoatCapability, measure_capability
from usv_nmpc.experiments.stages.velocity import TASKS, VelocityTask, run_velocity_task
from usv_nmpc.models.registry import baseline_model, model_info, reference_models
from usv_nmpc.models.truth import TruthModel, equations_for_plant
from usv_nmpc.plant import HeronPlant

from boats import Catamaran

SHORT_S = 12.0  # the quick study's task length


@pytest.fixture(scope="module")
def heron_capability():
    return measure_capability(HeronPlant())


def _peaks(rec: dict) -> tuple[float, float]:
    T = rec["time_constant_s"]
    hi = max(p["bias"] + p["amplitude"] * math.hypot(1, 2 * math.pi * p["frequency_hz"] * T) for p in rec["pieces"])
    lo = min(p["bias"] - p["amplitude"] * math.hypot(1, 2 * math.pi * p["frequency_hz"] * T) for p in rec["pieces"])
    return hi, lo


@pytest.mark.parametrize("plant", [HeronPlant, Catamaran], ids=["heron", "catamaran"])
def test_a_feasible_variant_keeps_the_shape_and_asks_at_most_half_the_boat(plant):
    cap = measure_capability(plant())
    assert cap.max_yaw_acceleration > 0
    for name, task in TASKS.items():
        thesis = task.reference(40.0)
        ref, rec = fz.feasible_reference(thesis, cap)
        assert ref.name == f"{name}-feasible" and len(ref.pieces) == len(thesis.pieces)
        k, slow = rec["amplitude_factor"], rec["frequency_factor"]
        assert 0 < k <= 1 and 0 < slow <= 1
        for a, b in zip(thesis.pieces, ref.pieces):  # one factor for every piece: the same shape
            assert (b.bias, b.amplitude, b.frequency) == pytest.approx((a.bias * k, a.amplitude * k, a.frequency * slow))
            assert 2 * math.pi * b.frequency * rec["time_constant_s"] <= fz.CORNER + 1e-12
        hi, lo = _peaks(rec)
        assert hi <= fz.RANGE_FRACTION * rec["range"][1] + 1e-9 and lo >= fz.RANGE_FRACTION * rec["range"][0] - 1e-9
        assert max(hi / rec["range"][1], lo / rec["range"][0]) == pytest.approx(fz.RANGE_FRACTION)  # not smaller


def test_a_capability_from_before_the_yaw_acceleration_says_what_stands_in():
    old = BoatCapability.from_dict({"top_speed_ahead": 2.0, "top_speed_astern": 1.0, "max_acceleration": 1.0,
                                    "max_deceleration": 1.5, "yaw_rate_at_rest": 0.8})
    assert old.max_yaw_acceleration is None and "max_yaw_acceleration" not in old.to_dict()
    _, rec = fz.feasible_reference(TASKS["noisy-yaw"].reference(30.0), old)
    assert rec["time_constant_s"] == pytest.approx(2.0) and "surge time constant" in rec["note"]
    with pytest.raises(ValueError, match="max_yaw_acceleration must be a number"):
        BoatCapability.from_dict({**old.to_dict(), "max_yaw_acceleration": "fast"})


def test_the_0_2_rad_s_reading_and_the_feasible_maps(heron_capability):
    ref = fz.radps_reading(TASKS["noisy-surge"].reference(30.0))
    assert ref.name == "noisy-surge-0.2rad"
    assert ref.pieces[0].frequency == pytest.approx(0.2 / (2 * math.pi)) and ref.pieces[0].amplitude == 2.0
    for tag in ("star", "s"):
        thesis = get_mission(tag)
        m, rec = fz.feasible_mission(thesis, heron_capability)
        assert m.name == f"{tag}-feasible" and rec["turn_check"]["flyable"]
        assert m.u_ref == pytest.approx(fz.MAP_SPEED_FRACTION * heron_capability.top_speed_ahead)
        assert m.limits.time_limit_s == pytest.approx(thesis.limits.time_limit_s * thesis.u_ref / m.u_ref)


def test_the_truth_nmpc_saturates_in_under_10_percent_of_every_feasible_task(heron_capability):
    """The Heron, noiseless, a quick study's task length and horizon; the tasks as written saturate it in
    21-88 % of the updates (docs/ceilings.md)."""
    model = TruthModel(equations_for_plant(HeronPlant()))
    shares = {}
    for name, t in TASKS.items():
        ref, _ = fz.feasible_reference(t.reference(SHORT_S), heron_capability)
        task = VelocityTask(ref.name, lambda d, r=ref: r, SHORT_S, 0.0, t.axis, t.fit_from, boat_units=True)
        _, met = run_velocity_task(model, task, 5, duration=SHORT_S, noise_std=0.0)
        shares[name] = met["saturation"]["share"]
        assert met["reference_scale"] == [1.0, 1.0, 1.0]
    from usv_nmpc.experiments.stages.position import fly, run_metrics

    for tag in ("star", "s"):  # the feasible maps, whole, at the quick study's horizon
        mission, _ = fz.feasible_mission(get_mission(tag), heron_capability)
        met = run_metrics(mission, fly(mission, {"truth": model}, horizon=5, noise_std=0.0)["truth"])
        assert met["status"] == "completed", (tag, met["status"])
        shares[mission.name] = met["saturation"]["share"]
    assert all(s < 0.10 for s in shares.values()), shares
    _, met = run_velocity_task(model, "noisy-surge", 5, duration=SHORT_S, noise_std=0.0)
    assert met["saturation"]["share"] > 0.5  # the task as written: the thrusters


def test_a_waypoint_maps_corners_become_arcs_the_boat_turns_at_half_its_yaw_rate(heron_capability):
    """The feasible star: every corner an arc of R = u / (half the yaw rate at u) tangent to both legs,
    a waypoint every 30 degrees of heading along it, R the acceptance radius; the last waypoint kept."""
    thesis = get_mission("star")
    m, rec = fz.feasible_mission(thesis, heron_capability)
    R = m.u_ref / (fz.RANGE_FRACTION * heron_capability.yaw_rate_at(m.u_ref))
    assert rec["corner_radius"] == pytest.approx(R) and m.acceptance_radius == pytest.approx(R)
    assert rec["turn_check"]["flyable"] and rec["waypoints"] == len(m.waypoints) > len(thesis.waypoints)
    g = rec["geometry_factor"]
    x0, y0 = thesis.start[:2]
    assert m.waypoints[-1] == pytest.approx((x0 + g * (thesis.waypoints[-1][0] - x0), y0 + g * (thesis.waypoints[-1][1] - y0)))
    pts = np.vstack([m.start[:2], m.waypoints])
    d = np.diff(pts, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    assert np.max(np.abs(np.diff(heading))) <= math.radians(fz.CORNER_STEP_DEG) + 1e-9  # no sharp corner left
    # the first corner's arc (points 1 .. k + 1): equal chords of radius R over the corner's deflection
    a, b, c = (np.array(p) for p in (thesis.start[:2], thesis.waypoints[0], thesis.waypoints[1]))
    u, w = b - a, c - b
    turn = abs(math.atan2(u[0] * w[1] - u[1] * w[0], np.dot(u, w)))
    k = math.ceil(math.degrees(turn) / fz.CORNER_STEP_DEG - 1e-9)
    chords = np.hypot(*np.diff(pts[1:k + 2], axis=0).T)
    assert chords == pytest.approx(np.full(k, 2 * R * math.sin(turn / (2 * k))), rel=1e-9)


def test_the_baseline_and_the_reference_come_from_the_registry():
    b = baseline_model()
    assert b is not None and model_info(b).baseline and not model_info(b).reference
    assert all(not model_info(r).baseline for r in reference_models())


def test_the_variants_results_tables_and_reading(tmp_path, heron_capability):
    """Tiny runs of the velocity stage's variants with the baseline and the truth model: the keys the
    results hold, the comparison's columns and the reading computed from them."""
    from usv_nmpc.experiments.report.reading import study_reading
    from usv_nmpc.experiments.stages.velocity_variant_stage import variant_comparison, variants_report
    from usv_nmpc.experiments.stages.velocity_variants import VARIANT_SEEDS, run_variant_study, variant_tasks
    from usv_nmpc.models.registry import predictor_class

    base = baseline_model()
    truth = reference_models()[0]
    models = {base: predictor_class(base).thesis(), truth: TruthModel(equations_for_plant(HeronPlant()))}
    dur = {t: 3.0 for t in TASKS}
    specs = variant_tasks(heron_capability, ["yaw", "noisy-yaw"], dur)
    assert set(specs) == {"yaw-feasible", "noisy-yaw-feasible", "noisy-yaw-0.2rad"}
    v = run_variant_study({5: models}, models, specs, tmp_path, horizons=[5], noisy_horizon=5, noise_std=0.1,
                          progress=False)
    assert set(v["fit"]) == set(v["saturation"]) == set(specs)
    assert set(v["seeded"]["noisy-yaw-feasible"]) == {"0", "0.1"}
    assert v["seeded"]["noisy-yaw-feasible"]["0.1"][base]["n"] == VARIANT_SEEDS
    assert v["seeded"]["noisy-yaw-feasible"]["0"][base]["n"] == 1  # noiseless: one run serves every seed
    v["comparison"] = variant_comparison(v)
    noisy = v["comparison"]["noisy-yaw-feasible"]
    assert [e["noise_std"] for e in noisy] == [0.0, 0.1]
    row = noisy[1]["rows"][base]
    assert row["noise_loss"]["n"] == VARIANT_SEEDS and "gap_to_truth_nmpc" in row and 0 <= row["saturation"] <= 1
    assert noisy[1]["rows"][truth]["reference"] and "vs_baseline" not in noisy[1]["rows"][truth]
    json.dumps(v)
    md = variants_report({"variants": v, "fit": {}, "noisy_fit": {}, "saturation": {}})
    assert "| Model | fit [%] | saturated [%] | short of truth NMPC [%] | short of open-loop ceiling [%] | vs " in md
    assert "loss sigma 0 → noisy" in md and "noisy-yaw-0.2rad" in md
    lines = study_reading({"variants": v}, None)
    assert lines and lines[0].startswith("No learned model is clearly ahead of")  # only the baseline competes


def test_the_variants_fly_on_a_pool_with_the_numbers_of_one_after_another(tmp_path, heron_capability):
    """The velocity stage flies its variants' runs on worker processes when it has the models' folders:
    every fit, saturated share, seed statistic and logged row is what the runs give one after another
    in this process (the runs are independent), and the logs come back for the figures."""
    from usv_nmpc.experiments.stages.velocity_variants import VariantPool, run_variant_study, variant_tasks
    from usv_nmpc.models.base import load_predictor
    from usv_nmpc.models.registry import predictor_class

    base, truth = baseline_model(), reference_models()[0]
    dirs = {base: predictor_class(base).thesis().save(tmp_path / "m" / base),
            truth: TruthModel(equations_for_plant(HeronPlant())).save(tmp_path / "m" / truth)}
    models = {m: load_predictor(d) for m, d in dirs.items()}
    dur = {t: 3.0 for t in TASKS}
    specs = variant_tasks(heron_capability, ["yaw", "noisy-yaw"], dur)
    kw = dict(horizons=[5], noisy_horizon=5, noise_std=0.1, progress=False)
    here = run_variant_study({5: models}, models, specs, tmp_path / "here", **kw)
    pool = VariantPool({5: dirs}, dirs, capability=heron_capability.to_dict(), tasks=["yaw", "noisy-yaw"],
                       durations=dur, workers=2)
    pooled = run_variant_study({5: models}, models, specs, tmp_path / "pool", pool=pool, **kw)
    for key in ("fit", "saturation", "seeded", "seeded_saturation", "qp_failures", "figures"):
        assert pooled[key] == here[key], key
    runs = sorted(p.relative_to(tmp_path / "here") for p in (tmp_path / "here").rglob("log.csv"))
    assert len(runs) == 2 * (1 + 1 + 3 + 3)  # 2 models x (yaw, noisy-yaw noiseless, 3 seeds noisy, 0.2 rad 3 seeds)
    for rel in runs:  # every logged row but the update times (measured two at a time on the pool)
        a, b = (np.genfromtxt(tmp_path / d / rel, delimiter=",", names=True) for d in ("here", "pool"))
        cols = [c for c in a.dtype.names if c not in ("prep_ms", "solve_ms")]
        assert len(cols) == 16 and all(np.array_equal(a[c], b[c]) for c in cols), rel
    assert all((tmp_path / "pool" / f).stat().st_size > 10_000 for f in pooled["figures"])


def test_the_grid_flies_the_feasible_variants(tmp_path, heron_capability):
    from usv_nmpc.experiments.pipeline import RunContext
    from usv_nmpc.experiments.robustness.job import _task
    from usv_nmpc.experiments.robustness.stage import robustness_settings

    ctx = RunContext(out=tmp_path, quick=True, options={"progress": False})
    job = robustness_settings(ctx)["job"]
    assert job["task_variant"] == "feasible"
    u_ref, k = fz.feasible_speed(get_mission("s").u_ref, heron_capability)
    assert job["s_u_ref"] == pytest.approx(u_ref) and job["feasible"]["s_speed_factor"] == pytest.approx(k)
    for t in ("noisy-surge", "noisy-yaw"):
        task = _task(t, json.loads(json.dumps(job)))  # as a job gets it
        want, _ = fz.feasible_reference(TASKS[t].reference(30.0), heron_capability)
        assert task.boat_units and task.noise_std == TASKS[t].noise_std
        ts = np.linspace(0, 30, 301)
        assert np.allclose(task.reference(30.0).at(ts), want.at(ts))


def test_the_reading_of_a_study_over_seeds_gives_one_mean_and_its_spread():
    """With --seeds N the numbers are means over the study's seeds: the reading states each comparison
    once (mean difference, its paired half-width, the seeds' spread), not "a ± b ± c ± d"."""
    from usv_nmpc.experiments.report.reading import study_reading
    from usv_nmpc.experiments.seeds import MeanStd
    from usv_nmpc.models.registry import competitor_models

    base, truth = baseline_model(), reference_models()[0]
    other = next(m for m in competitor_models() if m != base)
    rows = {other: {"reference": False, "value": MeanStd([79.0, 81.0]), "saturation": 0.1,
                    "gap_to_truth_nmpc": MeanStd([0.5, 1.5]),
                    "vs_baseline": {"baseline": base, "clear": True, "diff": MeanStd([10.0, 23.8]),
                                    "half": MeanStd([4.0, 6.0]), "n": 3, "state": "ahead"}},
            base: {"reference": False, "value": MeanStd([69.0, 71.0]), "saturation": 0.1,
                   "gap_to_truth_nmpc": MeanStd([-0.4, -0.6])},
            truth: {"reference": True, "value": MeanStd([80.0, 82.0]), "saturation": 0.6}}
    v = {"comparison": {"noisy-yaw": [{"horizon": 20, "noise_std": 0.1, "rows": rows}]}}
    lines = study_reading(v, None)
    ahead = next(x for x in lines if x.startswith("Learned models clearly ahead"))
    assert "+16.9 ± 5, n = 3 (std 9.8 over the study's seeds)" in ahead and ahead.count("±") == 1
    assert any("(60 %)" in x for x in lines)  # the truth NMPC at a bound most of the time: the boat decides
    # seed 0 called it ahead, but the mean over the seeds is inside the paired half-width: a tie
    rows[other]["vs_baseline"]["diff"] = MeanStd([1.0, 2.0])
    lines = study_reading(v, None)
    assert not any(x.startswith("Learned models clearly ahead") for x in lines)
    assert any(x.startswith("The ceiling sets the result") and "0.5 better than it" in x for x in lines)
