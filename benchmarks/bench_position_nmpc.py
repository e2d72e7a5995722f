"""Position NMPC speed at H = 20 beside thesis Table 4.10, on the star and S maps.

Flies each map with each model on the built-in Heron (sigma = 0.1, as in 4.6) and prints the
mean / median / max time per update (x0 incl. the Seq2Seq encoder + preparation + SQP_RTI
solve). The baseline of the ratio is the thesis's own mean (Table 4.10, a desktop i5-12400F).
Models come from a folder (`--model-dir`: the pipeline's neural stage folder, or one holding
<model>-H20-noisy folders); without one, random-weight stand-ins of the thesis's sizes time the
solver (their missions need not finish, so the runs are capped at 30 s).
Each mission is flown --repeat times (default 3) and the updates pooled: an S-map run has only
~215 updates, so one 20 ms preemption of this shared machine moves its mean by 0.1 ms.

    .venv/bin/python benchmarks/bench_position_nmpc.py [--model-dir results/stages/neural-*] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the random-weight stand-ins (tests/doubles.py)

from usv_nmpc.config import THESIS_STAR_TIMING_MS
from usv_nmpc.control.missions import s_mission, star_mission
from usv_nmpc.control.mission_run import run_mission
from usv_nmpc.cli.modelpaths import find_model  # the CLI's model-folder conventions
from usv_nmpc.experiments.stages.position import controller_for
from usv_nmpc.plant.heron import HeronPlant

H = 20  # thesis 4.6


def models(model_dir: Path | None) -> dict:
    if model_dir is not None:
        return {n: find_model(n, model_dir, H, noisy=True)[0] for n in ("fossen", "msmlp", "seq2seq")}
    from doubles import random_msmlp, random_seq2seq
    from usv_nmpc.models.fossen import FossenModel

    return {"fossen": FossenModel.thesis(), "msmlp": random_msmlp(H), "seq2seq": random_seq2seq()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-dir", type=Path, default=None)
    ap.add_argument("--repeat", type=int, default=3, help="flights per map and model, updates pooled")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}, cores {os.cpu_count()}, models: "
          f"{args.model_dir or 'random-weight stand-ins'}")
    print(f"{'map':5} {'model':8} {'status':10} {'mean':>7} {'median':>7} {'p99':>7} {'max':>7}  runs' means"
          f"       thesis mean  ratio  target")
    for mission in (star_mission(), s_mission()):
        if args.model_dir is None:
            mission = replace(mission, limits=replace(mission.limits, time_limit_s=30.0))
        for name, model in models(args.model_dir).items():
            ctrl = controller_for(model, H)
            runs = [run_mission(HeronPlant(seed=0, noise_std=0.1, initial_eta=mission.start), ctrl, mission,
                                record_predictions=False) for _ in range(max(1, args.repeat))]
            # without each run's cold first update and its final row
            ts = [(r.prep_s + r.solve_s)[1:-1] * 1e3 for r in runs]
            t = np.concatenate(ts)
            thesis = THESIS_STAR_TIMING_MS[name][0]
            each = " ".join(f"{x.mean():.3f}" for x in ts)
            print(f"{mission.name:5} {name:8} {runs[0].status:10} {t.mean():7.3f} {np.median(t):7.3f} "
                  f"{np.percentile(t, 99):7.3f} {t.max():7.2f}  {each:17} {thesis:11.3f}  {thesis / t.mean():5.1f}x  "
                  f"{'ok' if t.mean() < 1.0 else 'MISS'} (< 1 ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
