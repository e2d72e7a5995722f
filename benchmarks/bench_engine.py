"""The `--quick` sweep's training jobs on the local process pool and on Ray, with 1 and 2 workers.

Jobs: every network of the registry x the default sweep grid (experiments.sweep.SMALL_GRID) at
H = 5 with the quick sweep's epochs (thesis_study "sweep_quick"), on the quick run's data (150 s
train / 50 s validation from the built-in plant). Each configuration runs the same jobs; the
speed-ups are ratios against the local engine with one worker (in-process) timed in the same
run, each on an engine already started (start-up timed apart). Ray runs on a loopback head
started here for each worker count.
Ray's per-task overhead comes from empty jobs ("builtins:dict") through RayEngine.run: one at a
time (round trip) and 200 at once (throughput), beside the local pool's for the same empty jobs.
Results are checked identical (artifact hash and training history) across all configurations.

    .venv/bin/python benchmarks/bench_engine.py [--epochs-scale 1.0] [--repeat 1] [--skip-ray]
"""
from __future__ import annotations

import argparse
import os
import platform
import time

from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.engine import Job, LocalEngine, RayEngine, usable_cores
from usv_nmpc.experiments.jobs import dataset_payload
from usv_nmpc.experiments.study_models import budget_epochs
from usv_nmpc.experiments.stages.sweep import SMALL_GRID
from usv_nmpc.models import registry

HORIZON = 5  # the quick sweep's only horizon
TRAIN = "usv_nmpc.experiments.jobs:train_predictor_job"


def sweep_jobs(scale: float) -> list[Job]:
    train = dataset_payload(collect_dataset(150.0, 0, progress=False))
    val = dataset_payload(collect_dataset(50.0, 1, progress=False))
    jobs = []
    for model, epochs in budget_epochs("sweep_quick").items():
        cls = registry.predictor_class(model)
        epochs = max(1, int(round(epochs * scale)))
        for layers in SMALL_GRID["layers"]:
            for width in SMALL_GRID["widths"]:
                cfg = {"layers": layers, "width": width, "seed": 0, **cls.schedule_for(epochs)}
                jobs.append(Job(f"{model} H={HORIZON} {layers}x{width}", TRAIN,
                                {"model": model, "horizon": HORIZON, "config": cfg, "train": train, "val": val},
                                cost=cls.estimate_train_seconds(HORIZON, layers, width, epochs)))
    return jobs


def timed_run(engine, jobs, repeat: int) -> tuple[float, dict]:
    """Best wall time of `repeat` runs (the machine is shared: the best is the least disturbed)."""
    best, res = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = engine.run(jobs, progress=False)
        best = min(best, time.perf_counter() - t0)
    return best, res


def warm_up(engine, jobs: list[Job], n: int) -> None:
    """One 1-epoch job per worker: start the processes and import torch and the models in each."""
    warm = [Job(f"warm {i}", j.fn, {**j.payload, "config": {**j.payload["config"], "epochs": 1}}, 1.0)
            for i, j in enumerate([jobs[-1]] * n)]
    engine.run(warm, progress=False)


def empty_jobs(n: int, tag: str) -> list[Job]:
    return [Job(f"empty {tag} {i}", "builtins:dict", {"i": i}) for i in range(n)]


def fingerprint(results: dict) -> dict:
    return {k: (r["artifact_hash"], r["history"]) for k, r in results.items()}


def measure(engine, name: str, n: int, t0: float, jobs: list[Job], repeat: int) -> tuple[tuple, dict]:
    """Warm a fresh engine up (start-up: since t0), then time the jobs on it; (row, fingerprint)."""
    warm_up(engine, jobs, n)
    start = time.perf_counter() - t0
    wall, res = timed_run(engine, jobs, repeat)
    return (name, n, wall, start), fingerprint(res)


def per_empty_job(engine, tag: str, n: int = 200) -> float:
    """Seconds per empty job with n in flight."""
    t0 = time.perf_counter()
    engine.run(empty_jobs(n, tag), progress=False)
    return (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs-scale", type=float, default=1.0, help="scale the quick sweep's epochs (faster runs)")
    ap.add_argument("--repeat", type=int, default=1, help="best of this many runs per configuration")
    ap.add_argument("--skip-ray", action="store_true")
    args = ap.parse_args()
    import torch

    try:
        import ray
    except ImportError:
        ray = None
    jobs = sweep_jobs(args.epochs_scale)
    print(f"{platform.processor() or platform.machine()}, {usable_cores()} usable cores, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}; Python {platform.python_version()}, "
          f"torch {torch.__version__}, ray {getattr(ray, '__version__', 'not installed')}")
    print(f"{len(jobs)} jobs (the --quick sweep: {', '.join(sorted({j.payload['model'] for j in jobs}))} x "
          f"{len(SMALL_GRID['layers'])} depths x {len(SMALL_GRID['widths'])} widths, H = {HORIZON}), "
          f"estimated {sum(j.cost for j in jobs):.0f} s of single-thread work on thesis-size data\n")

    rows, prints = [], {}
    local_empty = None
    for n in (1, 2):
        with LocalEngine(workers=n) as engine:
            row, prints[("local", n)] = measure(engine, "local", n, time.perf_counter(), jobs, args.repeat)
            rows.append(row)
            if n == 2:
                local_empty = per_empty_job(engine, "local")

    overhead = None
    if ray is not None and not args.skip_ray:
        for n in (1, 2):
            t0 = time.perf_counter()
            ray.init(address="local", num_cpus=n, include_dashboard=False, _node_ip_address="127.0.0.1",
                     log_to_driver=False)
            try:
                with RayEngine() as engine:
                    row, prints[("ray", n)] = measure(engine, "ray", n, t0, jobs, args.repeat)
                    rows.append(row)
                    if n == 2:
                        t0 = time.perf_counter()
                        for i in range(50):
                            engine.run([Job(f"rt {i}", "builtins:dict", {})], progress=False)
                        round_trip = (time.perf_counter() - t0) / 50
                        overhead = (round_trip, per_empty_job(engine, "ray"))
            finally:
                ray.shutdown()

    base = rows[0][2]
    print(f"{'engine':<7} {'workers':>7} {'wall [s]':>9} {'speed-up vs local 1':>20} {'vs own 1 worker':>16}"
          f" {'start-up [s]':>13}")
    for name, n, wall, start in rows:
        own = next(w for e, k, w, _ in rows if e == name and k == 1)
        print(f"{name:<7} {n:>7} {wall:9.1f} {base / wall:19.2f}x {own / wall:15.2f}x {start:13.1f}")
    print("\nwall = the sweep's jobs on a started engine; start-up (not in wall) = ray.init for Ray, and for both"
          " a 1-epoch\njob per worker (spawn, import torch and the models); local 1 worker runs in this process.")
    print(f"local pool, 2 workers: {1e3 * local_empty:.2f} ms per empty job (200 at once)")
    if overhead:
        print(f"ray, 2 CPUs: {1e3 * overhead[0]:.1f} ms per empty task one at a time (round trip), "
              f"{1e3 * overhead[1]:.2f} ms per empty task with 200 in flight")
    ref = prints[("local", 1)]
    same = all(p == ref for p in prints.values())
    print(f"results identical across {len(prints)} configurations (artifact hash and training history): "
          f"{'yes' if same else 'NO'}")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
