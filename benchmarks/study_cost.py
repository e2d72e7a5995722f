"""Core-hours of a `usv-nmpc reproduce` study's training jobs, before running it.

Counts the jobs of every engine stage (neural, sweep, latency) exactly as the stages build them
(their settings: grid, horizons, epochs per network, seeds) and sums each job's estimated
single-thread seconds, `Predictor.estimate_train_seconds`, which the models fit to per-epoch times
measured on thesis-size data (7641 training rows) with benchmarks/bench_training.py. One job
holds one core, so core-hours = the sum; wall time on C cores is at least max(sum / C, the
longest job). Not counted: data collection, the identified models, evaluation, and the
velocity/position NMPC stages (driver-side, minutes), and the robustness grid.

    .venv/bin/python benchmarks/study_cost.py --full-sweep --thesis-epochs --seeds 5 [--cores 64]
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from usv_nmpc.experiments.stages.identification import latency_settings, neural_settings, sweep_settings
from usv_nmpc.experiments.jobs import job_cost
from usv_nmpc.experiments.pipeline import RunContext
from usv_nmpc.experiments.stages.sweep import sweep_jobs


def stage_jobs(ctx: RunContext) -> dict[str, list[dict]]:
    """The job dicts (model, horizon, config) of each engine stage for one seed; no data needed."""
    n = neural_settings(ctx)
    neural = []
    for noisy in (False, True):
        for m, arch in n["architectures"].items():
            for H in n["noisy_horizons"] if noisy else n["horizons"]:
                ep = (n["noisy_epochs"] if noisy else n["epochs"])[m]
                neural.append({"model": m, "horizon": H, "config": dict(arch, epochs=ep)})
    s = sweep_settings(ctx)
    sweep = sweep_jobs(None, None, horizons=s["horizons"], widths=s["widths"], layers=s["layers"],
                       models=list(s["epochs"]), epochs=s["epochs"], seed=s["seed"])
    lat = latency_settings(ctx)
    from usv_nmpc.models.registry import model_info

    latency = [{"model": m, "horizon": lat["horizon"], "config": dict(model_info(m).architecture, epochs=ep)}
               for _ in lat["latencies"] for m, ep in lat["epochs"].items()]
    return {"neural": neural, "sweep": sweep, "latency": latency}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--full-sweep", action="store_true")
    p.add_argument("--thesis-epochs", action="store_true")
    p.add_argument("--epochs-scale", type=float, default=1.0)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--cores", type=int, nargs="*", default=[2, 16, 64, 256], help="cluster sizes for wall time")
    a = p.parse_args(argv)
    ctx = RunContext(out=Path(tempfile.gettempdir()), quick=a.quick,
                     options={"full_sweep": a.full_sweep, "thesis_epochs": a.thesis_epochs,
                              "epochs_scale": a.epochs_scale, "seed": 0})
    per_seed = stage_jobs(ctx)
    flags = " ".join(f for f, on in (("--quick", a.quick), ("--full-sweep", a.full_sweep),
                                      ("--thesis-epochs", a.thesis_epochs)) if on)
    print(f"reproduce {flags} --seeds {a.seeds}: training jobs and estimated single-thread time")
    print(f"{'stage':<10}{'jobs':>7}{'core-h':>10}{'longest job':>14}  by network (jobs, core-h)")
    total, longest, count = 0.0, 0.0, 0
    for name, jobs in per_seed.items():
        costs = [job_cost(j) for j in jobs]
        by: dict[str, list[float]] = {}
        for j, c in zip(jobs, costs):
            by.setdefault(j["model"], []).append(c)
        secs = a.seeds * sum(costs)
        total += secs
        count += a.seeds * len(jobs)
        longest = max(longest, max(costs, default=0.0))
        detail = ", ".join(f"{m} {a.seeds * len(c)}, {a.seeds * sum(c) / 3600:.2f}" for m, c in by.items())
        print(f"{name:<10}{a.seeds * len(jobs):>7}{secs / 3600:>10.2f}{max(costs, default=0) / 60:>11.1f} min"
              f"  {detail}")
    print(f"{'total':<10}{count:>7}{total / 3600:>10.2f}{longest / 60:>11.1f} min")
    for c in a.cores:
        print(f"  on {c:>4} cores: wall time >= {max(total / c, longest) / 3600:.2f} h")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
