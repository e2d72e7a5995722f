"""The closed-loop robustness stage: its grid, its cache by (point, seed), its reading."""
import copy
import math

import pytest

from usv_nmpc.experiments.pipeline import RunContext
from usv_nmpc.experiments.robustness.stage import (GridPoint, RobustnessConfig, default_point, grid_points, job_key,
                                             robustness_settings, run_robustness)
from usv_nmpc.experiments.robustness.stats import aggregate
from usv_nmpc.experiments.robustness.tables import format_table, reading
from usv_nmpc.models.registry import available_models, label


def test_coarse_grid_is_the_default_point_plus_each_axis_extremes_with_the_others_at_default():
    cfg = RobustnessConfig()
    d = default_point(cfg)
    assert d == GridPoint(0.1, 50.0, 0.0)  # the thesis's point
    pts = grid_points(cfg)
    assert pts[0] == d and len(pts) == len(set(pts)) == 6
    assert {p.noise_std for p in pts} == {0.0, 0.1, 0.2} and {p.latency_ms for p in pts} == {0.0, 50.0, 100.0}
    assert {p.current for p in pts} == {0.0, 0.4}
    for p in pts[1:]:  # every other point leaves exactly one axis
        assert sum(a != b for a, b in zip((p.noise_std, p.latency_ms, p.current), (0.1, 50.0, 0.0))) == 1
    full = grid_points(RobustnessConfig(full_grid=True))
    assert len(full) == len(set(full)) == 4 * 3 * 3 and set(pts) <= set(full)
    assert grid_points(cfg, quick=True) == [d, GridPoint(0.2, 50.0, 0.0)]


def test_a_default_outside_its_axis_or_an_unknown_rule_is_one_error_naming_the_key():
    with pytest.raises(ValueError, match="default_latency_ms"):
        RobustnessConfig(latencies_ms=[0.0, 100.0]).check()
    with pytest.raises(ValueError, match="noise_training"):
        RobustnessConfig(noise_training="sometimes").check()


def test_study_file_robustness_table_sets_the_grid(tmp_path):
    from usv_nmpc.experiments.study import StudyFileError, load_study

    f = tmp_path / "s.toml"
    f.write_text("[robustness]\nfull_grid = true\nseeds = 2\ncurrents = [0.0, 0.3]\n")
    cfg = load_study(f)
    assert cfg.robustness.full_grid and cfg.options()["robustness"]["currents"] == [0.0, 0.3]
    f.write_text("[robustness]\nnoise = 0.1\n")
    with pytest.raises(StudyFileError, match=r"s.toml:2: unknown key 'robustness.noise'"):
        load_study(f)


def _fake_result(learned_fit_at_100ms: float) -> dict:
    """A result of two seeds at three latencies: the identified model flat at 80 %, a network
    below it at 0 and 50 ms and at `learned_fit_at_100ms` at 100 ms."""
    from usv_nmpc.models.registry import model_info

    models = available_models()

    nets = [m for m in models if model_info(m).is_network]
    phys = [m for m in models if not model_info(m).is_network]
    net = nets[0]
    points = [GridPoint(0.1, L, 0.0).as_dict() for L in (0.0, 50.0, 100.0)]
    jobs = {}
    for p in points:
        for seed in (0, 1):
            fit = {m: 80.0 + 0.1 * seed for m in phys}
            fit.update({m: 60.0 + seed for m in nets})
            if p["latency_ms"] == 100.0:
                fit[net] = learned_fit_at_100ms + seed
            jobs[f"{GridPoint(**p).key} seed={seed}"] = {
                "fit": {"noisy-surge": fit}, "s_map": {},
                "open_loop_mse": {m: 1e-3 * (1 + p["latency_ms"] / 100) for m in models},
                "open_loop_mse_noisy": {m: 2e-3 * (1 + p["latency_ms"] / 100) for m in models},
                "training": {m: {"variant": "v"} for m in models}}
    settings = {"points": points, "seeds": [0, 1], "default_point": points[1], "job": {"horizon": 20}}
    return {"settings": settings, "jobs": jobs}, net, phys[0]


def test_reading_says_where_a_learned_model_overtakes_the_identified_one_from_the_numbers():
    res, net, phys = _fake_result(learned_fit_at_100ms=90.0)
    table = aggregate(res)
    lines = reading(table)
    lat = [s for s in lines if s.startswith("actuation latency") and "noisy-surge" in s]
    assert lat and f"against {label(phys)}: " in lat[0]
    # paired seed differences 10 and 10.9 points: clearly ahead at 100 ms, clearly behind below
    assert f"{label(net)} overtakes from 100 ms (between 50 ms and 100 ms on this grid)" in lat[0]
    md = format_table(table)
    assert md.count("(thesis)") == len(available_models())  # the thesis's point marked on each model's row
    assert "noisy inputs |" in md.splitlines()[0] and "| 2.00e-03 ± 0.00e+00 |" in md
    # every network's fit is flat from 0 to 50 ms, then jumps at 100 ms while its open-loop MSE grows:
    # that closed-loop improvement is a trend the open loop does not show
    trends = [s for s in lines if s.startswith("From 0 ms to 100 ms, the closed-loop noisy-surge fit")]
    assert any(" improves (" in s and f"{label(net)} 60.5 -> 90.5 %" in s and s.endswith("worsens.")
               for s in trends)
    # and the identified model's flat fit while its open-loop MSE grows is said too
    assert any(" does not change clearly (" in s and f"{label(phys)} 80 -> 80 %" in s for s in trends)

    res, net, phys = _fake_result(learned_fit_at_100ms=70.0)
    lat = [s for s in reading(aggregate(res)) if s.startswith("actuation latency")]
    assert lat and f"{label(net)} behind at every value" in lat[0]


def test_a_lead_inside_the_seed_spread_is_a_tie_and_the_who_wins_map_draws_it(tmp_path):
    from usv_nmpc.experiments.robustness.figures import draw_figures
    from usv_nmpc.experiments.robustness.stats import lead

    res, net, phys = _fake_result(learned_fit_at_100ms=80.0)  # net 80 / 81 against 80.0 / 80.1
    table = aggregate(res)
    p0, p100 = table["points"][0], table["points"][2]
    best, second, clear = lead(table, p0, "noisy-surge")
    assert best == phys and clear  # 80 against 60-61: far beyond the spread
    best, second, clear = lead(table, p100, "noisy-surge")
    assert {best, second} == {net, phys} and not clear  # 80.5 +- 0.7 against 80.05 +- 0.07
    files = draw_figures(table, tmp_path)
    assert files == ["robustness_axes.png", "robustness_who_wins.png"]
    assert all((tmp_path / f).stat().st_size > 10_000 for f in files)


def test_reading_compares_the_thesis_noisy_fit_with_the_seed_spread():
    from usv_nmpc.config import THESIS_NOISY_FIT

    res, net, phys = _fake_result(90.0)
    lines = [s for s in reading(aggregate(res)) if "vs thesis" in s]
    named = {m for m in THESIS_NOISY_FIT["surge"] if m in available_models()}
    assert len(lines) == len(named)  # one line per model the thesis tabulates
    # Seeds 60 and 61 (std 0.71): every network is far outside 2 std of the thesis's 83-91 %.
    assert all("outside" in s for s in lines if not s.startswith(label(phys)))


def test_paired_seed_differences_decide_a_lead_not_the_spread_across_seeds():
    from usv_nmpc.experiments.robustness.stats import paired, state, stats

    # a large spread across seeds (the data draw) that both models share: every seed says a > b
    a = stats({0: 60.0, 1: 75.0, 2: 90.0})
    b = stats({0: 59.0, 1: 74.1, 2: 88.9})
    cmp = paired(a, b, higher=True)
    assert cmp["n"] == 3 and abs(cmp["diff"] - 1.0) < 1e-12 and state(cmp) == "ahead"
    assert state(paired(b, a, higher=True)) == "behind" and state(paired(a, b, higher=False)) == "behind"
    # the same means with seed differences of both signs: no clear lead
    assert state(paired(a, stats({0: 63.0, 1: 70.0, 2: 89.0}), higher=True)) == "tie"
    # one seed: no spread, a relative difference above 5 % counts
    assert state(paired(stats({0: 80.0}), stats({0: 79.0}), True)) == "tie"
    assert state(paired(stats({0: 80.0}), stats({0: 70.0}), True)) == "ahead"
    # seeds not in common are left out; none in common: no comparison
    assert paired(stats({0: 1.0, 5: 2.0}), stats({5: 1.0, 6: 0.0}), True)["n"] == 1
    assert paired(stats({0: 1.0}), stats({1: 1.0}), True) is None
    assert stats({0: float("nan"), 1: 2.0})["n"] == 1  # a non-finite run is not averaged in


def _one_point_result(fits: dict, s_done: dict | None = None, seeds=(0, 1, 2)) -> dict:
    """One grid point (the thesis's) with the given noisy-surge fits {model: [per seed]}."""
    p = GridPoint(0.1, 50.0, 0.0).as_dict()
    jobs = {}
    for i, seed in enumerate(seeds):
        s_map = {m: {"mean_dist": 0.3 + 0.1 * i, "status": "completed" if (s_done or {}).get(m, [True] * 9)[i]
                     else "timeout"} for m in fits}
        jobs[f"{GridPoint(**p).key} seed={seed}"] = {
            "fit": {"noisy-surge": {m: v[i] for m, v in fits.items()}}, "s_map": s_map,
            "open_loop_mse": {m: 1e-3 for m in fits}, "training": {m: {"variant": "v"} for m in fits}}
    return {"settings": {"points": [p], "seeds": list(seeds), "default_point": p,
                         "job": {"horizon": 20, "epochs": {"msmlp": 300}}}, "jobs": jobs}


def test_thesis_gap_uses_a_prediction_interval_and_calls_a_wide_seed_spread_a_finding():
    table = aggregate(_one_point_result({"fossen": [77.9, 78.0, 78.1], "msmlp": [51.1, 76.6, 80.0]}))
    lines = {s.split(" noisy-surge")[0]: s for s in reading(table) if "vs thesis" in s}
    fossen, msmlp = lines[label("fossen")], lines[label("msmlp")]
    assert "outside the 95% prediction interval" in fossen  # 78.0 +- 0.5 against the thesis's 77.32
    assert "the thesis's value below every seed" in fossen
    # 69.2 +- 15.8: the thesis's 83.3 % is a plausible run; the spread itself is said
    assert "inside the 95% prediction interval" in msmlp and "is itself the finding" in msmlp
    assert "trained 300 epochs here; the velocity stage's noise-trained networks 1000" in msmlp  # the budget named


def test_s_map_distance_counts_completed_runs_only_and_says_so():
    res = _one_point_result({"fossen": [77.0, 77.0, 77.0], "seq2seq": [78.0, 78.0, 78.0]},
                            s_done={"seq2seq": [True, False, True]})
    table = aggregate(res)
    row = next(r for r in table["rows"] if r["model"] == "seq2seq")
    assert row["s_completed"] == 2 and row["s_mean_dist"]["n"] == 2
    assert abs(row["s_mean_dist"]["mean"] - 0.4) < 1e-12  # seeds 0 and 2: 0.3 and 0.5
    assert "(n = 2/3)" in format_table(table) and "| 2/3 |" in format_table(table)
    assert any(s.startswith(f"{label('seq2seq')} completed the S map in 2/3 seeds") for s in reading(table))


def test_one_seed_tables_have_no_spread_and_say_so():
    table = aggregate(_one_point_result({"fossen": [77.6], "msmlp": [60.0]}, seeds=(0,)))
    assert "± " not in format_table(table).split("\n", 2)[2]  # no +- on one seed
    assert all("one seed: no spread" in s for s in reading(table) if "vs thesis" in s)


def test_the_job_cache_follows_what_changes_a_job_and_not_the_grid_or_the_seeds(tmp_path):
    from usv_nmpc.experiments.robustness.stage import cache_folder

    def folder(**options):
        ctx = RunContext(out=tmp_path, quick=True, options={"progress": False, **options})
        return cache_folder(tmp_path, robustness_settings(ctx))

    base = folder()
    assert folder(robustness={"seeds": 5, "full_grid": True, "currents": [0.0, 0.3]}) == base
    assert folder(robustness={"noise_training": "none"}) != base
    assert folder(epochs_scale=0.5) != base
    assert folder(plant_args={"m": 30.0}) != base  # another hull: other jobs
    # the grid sets latency and noise itself: such plant settings are dropped (and said), not keyed
    ctx = RunContext(out=tmp_path, quick=True, options={"plant_args": {"latency": 0.2}})
    s = robustness_settings(ctx)
    assert s["plant"]["dropped"] == ["latency"] and cache_folder(tmp_path, s) == base
    # the grid flies the S map at its feasible speed on the Heron (control/feasible.py), the tasks' variants
    assert s["job"]["s_u_ref"] == pytest.approx(0.25 * 2.7412, abs=1e-3) and s["job"]["job_schema"] >= 4
    assert s["job"]["task_variant"] == "feasible"
    ctx = RunContext(out=tmp_path, quick=True, options={"mission_speeds": {"s": {"u_ref": 2.0}}})
    assert robustness_settings(ctx)["job"]["s_u_ref"] == 2.0  # [missions.s] u_ref, as the position stage


def test_a_real_boat_is_not_flown_by_the_grid_and_the_report_says_why(tmp_path):
    from usv_nmpc.experiments.robustness.stage import stages

    stage = stages()[0]
    ctx = RunContext(out=tmp_path, quick=True, options={"plant": "ws://127.0.0.1:9", "progress": False})
    res = stage.run(ctx, tmp_path)
    assert res["skipped"].startswith("not run on ws://127.0.0.1:9: the grid collects data and flies at every point")
    assert "ws://127.0.0.1:9" in stage.report(ctx, res) and stage.summary(res) == res["skipped"]


def test_the_grid_runs_on_a_plugin_boat_without_the_points_it_cannot_set(tmp_path):
    """Noise and latency reach any simulator; a boat that takes no current setting skips the current points."""
    ctx = RunContext(out=tmp_path, quick=False, options={"plant": "boats:Catamaran", "progress": False,
                                                         "robustness": {"currents": [0.0, 0.4]}})
    s = robustness_settings(ctx)
    assert s["plant"]["usable"] and s["plant"]["current"] is False and s["job"]["plant_spec"] == "boats:Catamaran"
    assert s["points"] and all(p["current"] == 0.0 for p in s["points"])
    assert s["dropped_points"] == [{"noise_std": 0.1, "latency_ms": 50.0, "current": 0.4}]
    assert s["job"]["s_u_ref"] == pytest.approx(0.25 * 2.8526, abs=1e-3)  # the feasible speed: a quarter of its top speed


# ------------------------------------------------------------------ the stage on a tiny grid (slow)
TINY = {"tasks": ["noisy-surge"], "quick_train_duration": 80.0, "quick_val_duration": 30.0}


@pytest.fixture(scope="module")
def tiny_grid(tmp_path_factory):
    """The tiny grid (2 points, 1 seed) on 2 workers from an empty solver cache (so its builds are counted)."""
    out = tmp_path_factory.mktemp("robustness")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("USV_NMPC_CACHE", str(tmp_path_factory.mktemp("grid-solvers")))
        ctx = RunContext(out=out, quick=True, options={"robustness": TINY, "progress": False})
        settings = robustness_settings(ctx)
        settings["job"]["durations_s"] = {"noisy-surge": 6.0}
        assert len(settings["points"]) == 2
        yield out, settings, run_robustness(out, settings, workers=2, progress=False)


@pytest.mark.slow
def test_tiny_grid_table_has_both_points_and_every_registered_model(tiny_grid):
    out, settings, res = tiny_grid
    assert res["jobs_run"] == 2 and res["jobs_cached"] == 0
    table = aggregate(res)
    assert table["models"] == available_models()
    for p in settings["points"]:
        rows = [r for r in table["rows"] if r["point"] == p]
        assert [r["model"] for r in rows] == available_models()
        assert all(math.isfinite(r["noisy-surge"]["mean"]) and math.isfinite(r["open_loop_mse"]["mean"])
                   for r in rows)
    noisy = next(r for r in table["rows"] if r["point"]["noise_std"] == 0.2 and r["variant"] != "identified on "
                 "the clean data")
    assert "augmentation sigma = 0.2" in noisy["variant"]  # the training variant is recorded per point
    md = format_table(table)
    n = len(available_models())
    assert md.count("\n| 0.1 (thesis) |") == n and md.count("\n| 0.2 |") == n


@pytest.mark.slow
def test_tiny_grid_builds_no_more_solvers_than_one_point(tiny_grid):
    """Every model's solver is built for the first point flown; the second point (and the seeds) load them."""
    out, settings, res = tiny_grid
    built = [b for r in res["jobs"].values() for b in r["builds"]]
    # the two points ran side by side on two workers, each asking for every model's solver
    assert len(built) == len({b["key"] for b in built})  # none compiled twice
    assert 0 < len(built) <= len(available_models())  # one velocity solver per model at most


@pytest.mark.slow
def test_adding_a_point_runs_only_that_point(tiny_grid):
    out, settings, res = tiny_grid
    assert res["networks_trained"] == 2 * len(res["settings"]["job"]["networks"])  # two sigmas, one seed
    more = copy.deepcopy(settings)
    # a current point: the current acts in closed loop only, so its data and networks are the default
    # point's: the data job and the trainings come from the caches, only its flights run
    current = GridPoint(0.1, 50.0, 0.4).as_dict()
    more["points"].append(current)
    res2 = run_robustness(out, more, workers=1, progress=False)
    assert res2["jobs_run"] == 1 and res2["jobs_cached"] == 2
    assert res2["data_jobs_run"] == 0 and res2["networks_trained"] == 0
    assert res2["networks_from_store"] == len(settings["job"]["networks"])
    for key, r in res["jobs"].items():  # the cached points come back with the same numbers
        assert res2["jobs"][key]["fit"] == r["fit"]
    seed = settings["seeds"][0]
    default = res2["jobs"][job_key(default_point(RobustnessConfig(**TINY)).as_dict(), seed)]
    new = res2["jobs"][job_key(current, seed)]
    # the same networks on the same windows: the open loop is the default point's to the bit
    assert new["open_loop_mse"] == default["open_loop_mse"]
    nets = settings["job"]["networks"]  # their one training, reported by both points
    assert {n: new["training"][n] for n in nets} == {n: default["training"][n] for n in nets}


@pytest.mark.slow
def test_the_same_seed_gives_the_same_numbers(tiny_grid):
    from usv_nmpc.engine.cache import JobCache
    from usv_nmpc.experiments.robustness.job import robustness_job
    from usv_nmpc.experiments.robustness.stage import cache_folder, data_jobs, make_jobs, network_jobs, network_store

    out, settings, res = tiny_grid
    cache, store = JobCache(cache_folder(out, settings)), network_store(out)
    data = {j.key: cache.get(j.key) for j in data_jobs(settings)}
    trained = {tk: store.get(tk) for _, _, tk, _ in network_jobs(settings, data)}
    job = make_jobs(settings, data, trained)[0]
    again = robustness_job(job.payload)
    cached = res["jobs"][job.key]
    assert again["fit"] == cached["fit"]
    assert again["open_loop_mse"] == cached["open_loop_mse"]


def test_reproduce_runs_the_grid_by_default_and_the_study_file_can_leave_it_out():
    from usv_nmpc.experiments.reproduce import stages

    stage = next(s for s in stages() if s.name == "robustness")
    assert stage.enabled(RunContext(out=None, quick=False, options={}))
    assert not stage.enabled(RunContext(out=None, quick=False, options={"robustness": {"enabled": False}}))
