"""The `--quick` sweep's training jobs on the local process pool and on Ray, with 1 and 2 workers.

Jobs: every network of the registry x the default sweep grid (experiments.sweep.SMALL_GRID) at
H = 5 with the quick sweep's epochs (thesis_study "sweep_quick"), on the quick run's data (150 s
train / 50 s validation from the built-in plant). Each configuration runs the same jobs; the
speed-ups are ratios against the local engine with one worker (in-process) timed in the same
run. Ray runs on a loopback Ray started here for each worker count (start-up timed apart).
Ray's per-task overhead comes from empty jobs ("builtins:dict") through RayEngine.run: one at a
time (round trip) and 200 at once (throughput), beside the local pool's for the same empty jobs.
Results are checked identical (artifact hash and training history) across all configurations.

    .venv/bin/python benchmarks/bench_engine.py [--epochs-scale 1.0] [--skip-ray]
"""
from __future__ import annotations

import argparse
import os
import platform
import time

from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.experiments.engine import Job, LocalEngine, RayEngine, dataset_payload, usable_cores
from usv_nmpc.experiments.study_models import budget_epochs
from usv_nmpc.experiments.sweep import SMALL_GRID
from usv_nmpc.models import registry

HORIZON = 5  # the quick sweep's only horizon
TRAIN = "usv_nmpc.experiments.engine:train_predictor_job"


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


def timed_run(engine, jobs) -> tuple[float, dict]:
    t0 = time.perf_counter()
    res = engine.run(jobs, progress=False)
    return time.perf_counter() - t0, res


def empty_jobs(n: int, tag: str) -> list[Job]:
    return [Job(f"empty {tag} {i}", "builtins:dict", {"i": i}) for i in range(n)]


def fingerprint(results: dict) -> dict:
    return {k: (r["artifact_hash"], r["history"]) for k, r in results.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs-scale", type=float, default=1.0, help="scale the quick sweep's epochs (faster runs)")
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
    for n in (1, 2):
        wall, res = timed_run(LocalEngine(workers=n), jobs)
        rows.append(("local", n, wall, None))
        prints[("local", n)] = fingerprint(res)
    t0 = time.perf_counter()
    LocalEngine(workers=2).run(empty_jobs(2, "start"), progress=False)
    pool_start = time.perf_counter() - t0
    t0 = time.perf_counter()
    LocalEngine(workers=2).run(empty_jobs(200, "local"), progress=False)
    local_empty = (time.perf_counter() - t0 - pool_start) / 200

    overhead = None
    if ray is not None and not args.skip_ray:
        for n in (1, 2):
            t0 = time.perf_counter()
            ray.init(address="local", num_cpus=n, include_dashboard=False, _node_ip_address="127.0.0.1",
                     log_to_driver=False)
            start = time.perf_counter() - t0
            try:
                engine = RayEngine()
                engine.run(empty_jobs(n, "warm"), progress=False)  # start the worker processes
                wall, res = timed_run(engine, jobs)
                rows.append(("ray", n, wall, start))
                prints[("ray", n)] = fingerprint(res)
                if n == 2:
                    t0 = time.perf_counter()
                    for i in range(50):
                        engine.run([Job(f"rt {i}", "builtins:dict", {})], progress=False)
                    round_trip = (time.perf_counter() - t0) / 50
                    t0 = time.perf_counter()
                    engine.run(empty_jobs(200, "ray"), progress=False)
                    overhead = (round_trip, (time.perf_counter() - t0) / 200)
            finally:
                ray.shutdown()

    base = rows[0][2]
    print(f"{'engine':<7} {'workers':>7} {'wall [s]':>9} {'speed-up vs local 1':>20} {'vs own 1 worker':>16}"
          f" {'start-up [s]':>13}")
    for name, n, wall, start in rows:
        own = next(w for e, k, w, _ in rows if e == name and k == 1)
        st = f"{start:13.1f}" if start is not None else f"{pool_start if n > 1 else 0.0:13.1f}"
        print(f"{name:<7} {n:>7} {wall:9.1f} {base / wall:19.2f}x {own / wall:15.2f}x {st}")
    print(f"\nlocal start-up = spawning 2 workers and importing torch in them (inside each local run's wall time);"
          f" ray start-up = ray.init of a loopback head (outside the wall time).")
    print(f"local pool, 2 workers: {1e3 * local_empty:.2f} ms per empty job (200 at once, start-up removed)")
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
