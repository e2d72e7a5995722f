"""Core-seconds of one robustness grid point, and what the grids cost on one machine and on Ray.

Measures one point of the robustness stage (its data, training and flight jobs, experiments/robustness/) in this process on a small
point: the thesis's point (sigma 0.1, 50 ms, no current), short data (--train-s / --val-s), the
quick epoch budget, but H = 20 and the full task durations (30 s noisy surge and yaw, the S map), so
the flights and the solver builds are what a real point runs. CPU time is this process's plus its
children's (gcc builds the solvers), split into data, training, solver builds and flights.

A full point differs only in its data (764.1 s / 180 s) and epochs (the "robustness" budget): the
training is then the registry's `estimate_train_seconds` (thesis-size data), scaled by how this
machine's measured small training compares with the same estimate. Every job runs on one core, so the
grid's wall time on N workers is ceil(jobs / N) x a point's core-seconds (jobs of equal size).
Peer: one noisy-surge flight of the identified model, warm solver, timed in the same process.

    .venv/bin/python benchmarks/bench_robustness.py [--seed 7] [--train-s 150] [--val-s 50]
A seed not used before compiles every solver (cold, as in a real grid); the same seed again loads them.

    .venv/bin/python benchmarks/bench_robustness.py --from-run DIR
measures nothing: it reads the seconds every job of a finished `study robustness --out DIR` (or
reproduce) recorded, and prints the same grid table from their median.
"""
from __future__ import annotations

import argparse
import math
import platform
import resource
import time
from pathlib import Path

from usv_nmpc.engine import single_thread_torch, usable_cores
from usv_nmpc.experiments.pipeline import RunContext
from usv_nmpc.experiments.robustness.stage import RobustnessConfig, grid_points, robustness_settings, run_robustness
from usv_nmpc.experiments.study_models import budget_epochs
from usv_nmpc.models import registry


def cpu_seconds() -> float:
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def point_settings(seed: int, train_s: float, val_s: float) -> tuple[dict, dict]:
    from usv_nmpc.experiments.stages.velocity import TASKS

    cfg = RobustnessConfig()
    ctx = RunContext(out=None, quick=True, options={"seed": seed})
    small = robustness_settings(ctx)
    small["points"] = [small["default_point"]]
    job = small["job"]
    job.update(horizon=cfg.horizon, train_duration=train_s, val_duration=val_s,
               durations_s={t: TASKS[t].duration for t in job["durations_s"]})
    return small, job


def peer_seconds(seed: int) -> float:
    """One noisy-surge flight of the first identified model on a warm solver [core-s]."""
    from usv_nmpc.data.collect import collect_dataset
    from usv_nmpc.experiments.stages.velocity import run_velocity_task
    from usv_nmpc.plant.heron import HeronPlant

    name = next(m for m in registry.available_models() if not registry.model_info(m).is_network)
    train = collect_dataset(150.0, 2 * seed, progress=False)
    model = registry.predictor_class(name)().fit(train, None, progress=False)
    run_velocity_task(model, "noisy-surge", 20, seed=seed, duration=3.0, plant=HeronPlant(seed=seed, noise_std=0.1))
    c0 = cpu_seconds()
    run_velocity_task(model, "noisy-surge", 20, seed=seed, plant=HeronPlant(seed=seed, noise_std=0.1))
    return cpu_seconds() - c0


def grid_table(per_job_s: float, cores: int) -> None:
    """The coarse and full grids' job-hours and wall time at one job per worker."""
    cfg = RobustnessConfig()
    coarse, full = len(grid_points(cfg)) * cfg.seeds, len(grid_points(RobustnessConfig(full_grid=True))) * cfg.seeds
    print(f"\n| grid | jobs | core-hours | this machine ({cores} workers) | " +
          " | ".join(f"{n} Ray workers" for n in (8, 32, 108)) + " |")
    print("|---|---:|---:|---:|" + "---:|" * 3)
    for name, n_jobs in (("coarse (default)", coarse), ("full", full)):
        walls = [math.ceil(n_jobs / n) * per_job_s / 3600 for n in (cores, 8, 32, 108)]
        print(f"| {name} | {n_jobs} | {n_jobs * per_job_s / 3600:.1f} | " + " | ".join(f"{w:.2f} h" for w in walls)
              + " |")


def from_run(folder: str) -> None:
    """The recorded seconds of a finished run's jobs (no measurement)."""
    import statistics as st
    from pathlib import Path

    from usv_nmpc.engine.cache import JobCache

    results = {}  # a job cached under two settings folders counts once
    for folder_ in sorted(Path(folder).glob("cache/robustness-*")):
        cache = JobCache(folder_)
        results.update({k: cache.get(k) for k in cache.keys()})
    if not results:
        raise SystemExit(f"error: {folder}/cache/robustness-*/ holds no finished robustness job")
    sec = [r["seconds"] for r in results.values()]
    part = lambda k: st.median(sum(s[k].values()) for s in sec)  # noqa: E731
    total = [s["total"] for s in sec]
    print(f"{len(sec)} jobs in {folder}: per job median {st.median(total):.0f} s wall ({min(total):.0f}-{max(total):.0f}); "
          f"solver builds {part('solver_builds'):.0f} s, training {part('training'):.0f} s "
          f"({part('training_cpu'):.0f} s CPU), flights {part('closed_loop'):.0f} s, "
          f"data {st.median(s['data'] for s in sec):.1f} s")
    grid_table(st.median(total), usable_cores())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--train-s", type=float, default=150.0)
    ap.add_argument("--val-s", type=float, default=50.0)
    ap.add_argument("--from-run", metavar="DIR", help="summarize a finished run's recorded job seconds instead")
    a = ap.parse_args()
    if a.from_run:
        return from_run(a.from_run)
    single_thread_torch()
    small, job = point_settings(a.seed, a.train_s, a.val_s)
    import tempfile

    with tempfile.TemporaryDirectory(prefix="bench-robustness-") as tmp:
        c0, w0 = cpu_seconds(), time.perf_counter()
        # the point's data, training and flight jobs, all in this process (one worker)
        res = next(iter(run_robustness(Path(tmp), small, workers=1, progress=False)["jobs"].values()))
        core, wall = cpu_seconds() - c0, time.perf_counter() - w0
    sec = res["seconds"]
    train_s, data_s = sum(sec["training_cpu"].values()), sec["data_cpu"]  # CPU: the machine may be shared
    build_s, fly_s = sum(sec["solver_builds"].values()), sum(sec["closed_loop"].values())
    print(f"measured: {core:.1f} core-s, {wall:.1f} s wall; {sec}", flush=True)
    peer = peer_seconds(a.seed)

    cfg = RobustnessConfig()
    full_epochs = budget_epochs(cfg.epochs_budget)
    arch = {m: registry.model_info(m).architecture for m in full_epochs}
    est = lambda epochs: sum(registry.predictor_class(m).estimate_train_seconds(  # noqa: E731
        cfg.horizon, arch[m]["layers"], arch[m]["width"], epochs[m]) for m in epochs)
    data_ratio = (cfg.train_duration + cfg.val_duration) / (a.train_s + a.val_s)
    calib = train_s / max(est(job["epochs"]) / ((cfg.train_duration) / a.train_s), 1e-9)
    full_train = est(full_epochs) * calib
    other = core - train_s - data_s  # solver builds (gcc), flights, evaluation [core-s]
    full_point = data_s * data_ratio + full_train + other

    print(f"machine: {platform.processor() or platform.machine()}, {usable_cores()} usable cores, "
          f"Python {platform.python_version()}")
    print(f"small point (sigma 0.1, 50 ms, no current; {a.train_s:g} s / {a.val_s:g} s data, epochs {job['epochs']}, "
          f"H = {job['horizon']}, tasks {job['tasks']}): {core:.1f} core-s ({wall:.1f} s wall)")
    print(f"  core-s: data {data_s:.1f}, training {train_s:.1f}, solver builds + flights + evaluation {other:.1f} "
          f"(wall: builds {build_s:.1f} s for {sec['solvers_compiled']} solvers, flights {fly_s:.1f} s)")
    print(f"  peer: one noisy-surge flight (identified model, warm solver) {peer:.2f} core-s; "
          f"the small point = {core / max(peer, 1e-9):.0f} x that")
    print(f"full point ({cfg.train_duration:g} s / {cfg.val_duration:g} s data, epochs {full_epochs}): "
          f"about {full_point:.0f} core-s (training {full_train:.0f} s = registry estimate x {calib:.2f} measured)")
    grid_table(full_point, usable_cores())


if __name__ == "__main__":
    main()
