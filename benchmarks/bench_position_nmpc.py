"""Position NMPC speed at H = 20 beside thesis Table 4.10, on the star and S maps.

Flies each map with each model on the built-in Heron (sigma = 0.1, as in 4.6) and prints the
mean / median / max time per update (x0 incl. the Seq2Seq encoder + preparation + SQP_RTI
solve). The baseline of the ratio is the thesis's own mean (Table 4.10, a desktop i5-12400F).
Models come from a folder (`--model-dir`: the pipeline's neural stage folder, or one holding
<model>-H20-noisy folders); without one, random-weight stand-ins of the thesis's sizes time the
solver (their missions need not finish, so the runs are capped at 30 s).

    .venv/bin/python benchmarks/bench_position_nmpc.py [--model-dir results/stages/neural-*]
"""
from __future__ import annotations

import argparse
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from usv_nmpc.config import THESIS_STAR_TIMING_MS
from usv_nmpc.control.missions import s_mission, star_mission
from usv_nmpc.control.position_ocp import run_mission
from usv_nmpc.experiments.position import _find_model, controller_for
from usv_nmpc.plant.heron import HeronPlant

H = 20  # thesis 4.6


def models(model_dir: Path | None) -> dict:
    if model_dir is not None:
        return {n: _find_model(n, model_dir, H, noisy=True)[0] for n in ("fossen", "msmlp", "seq2seq")}
    from usv_nmpc.control.synthetic import random_msmlp, random_seq2seq
    from usv_nmpc.models.fossen import FossenModel

    return {"fossen": FossenModel.thesis(), "msmlp": random_msmlp(H), "seq2seq": random_seq2seq()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-dir", type=Path, default=None)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}, cores {os.cpu_count()}, models: "
          f"{args.model_dir or 'random-weight stand-ins'}")
    print(f"{'map':5} {'model':8} {'status':10} {'mean':>7} {'median':>7} {'max':>7}  thesis mean  ratio  target")
    for mission in (star_mission(), s_mission()):
        if args.model_dir is None:
            mission = replace(mission, limits=replace(mission.limits, time_limit_s=30.0))
        for name, model in models(args.model_dir).items():
            ctrl = controller_for(model, H)
            run = run_mission(HeronPlant(seed=0, noise_std=0.1, initial_eta=mission.start), ctrl, mission,
                              record_predictions=False)
            t = (run.prep_s + run.solve_s)[1:-1] * 1e3  # without the cold first update and the final row
            thesis = THESIS_STAR_TIMING_MS[name][0]
            print(f"{mission.name:5} {name:8} {run.status:10} {t.mean():7.3f} {np.median(t):7.3f} {t.max():7.2f}"
                  f"  {thesis:11.3f}  {thesis / t.mean():5.1f}x  {'ok' if t.mean() < 1.0 else 'MISS'} (< 1 ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
