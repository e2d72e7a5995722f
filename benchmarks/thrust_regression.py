"""Closed-loop thrusts of the shipped controllers, recorded once and compared after a code change.

    .venv/bin/python benchmarks/thrust_regression.py models DIR          # train and save the models once
    .venv/bin/python benchmarks/thrust_regression.py record OUT.npz --models DIR [--src OTHER/src]
    .venv/bin/python benchmarks/thrust_regression.py compare OUT.npz --models DIR [--tol 1e-9]

`record` flies every case (velocity NMPC on the noiseless yaw task, position NMPC on the star map,
each from a fresh built-in Heron) for --updates updates and stores the applied thrusts; run it
with the code before a change (--src points at that checkout's src/). `compare` flies the same
cases with this checkout's code and prints the max |difference| per case (with fewer --updates
than recorded, over the first ones); exit status 1 if any exceeds --tol [N]. The models are saved folders (`models`), so both runs fly the same weights.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

# (kind, model, H): velocity at the thesis's horizons and the long ones, position at H = 20
CASES = [("velocity", m, H) for H in (5, 20) for m in ("fossen", "msmlp", "seq2seq", "gru")] + \
        [("velocity", m, 40) for m in ("fossen", "gru")] + \
        [("position", m, 20) for m in ("fossen", "msmlp", "seq2seq", "gru")]


def _models(folder: Path) -> None:
    """Briefly trained networks of the default (thesis) shapes, saved under folder/<name>-H<H>."""
    from usv_nmpc.data.collect import collect_dataset
    from usv_nmpc.models.registry import predictor_class

    train, val = collect_dataset(60.0, 0, progress=False), collect_dataset(20.0, 1, progress=False)
    for name, H in (("seq2seq", None), ("gru", None), ("msmlp", 5), ("msmlp", 20)):
        cls = predictor_class(name)
        extra = {} if H is None else {"horizon": H}
        m = cls(seed=0, **extra, **cls.schedule_for(3)).fit(train, val, progress=False)
        out = folder / f"{name}-H{H or 0}"
        m.save(out)
        print("saved", out, flush=True)


def _load(folder: Path, name: str, H: int):
    from usv_nmpc.models import load_predictor
    from usv_nmpc.models.fossen import FossenModel

    if name == "fossen":
        return FossenModel.thesis()
    return load_predictor(folder / (f"{name}-H{H}" if name == "msmlp" else f"{name}-H0"))


def fly(kind: str, model, H: int, n: int, task_n: int | None = None) -> np.ndarray:
    """The applied thrusts (n, 2) of the first n closed-loop updates from a fresh noiseless Heron, of
    the task laid out for task_n updates (default n: the yaw task's schedule depends on its length)."""
    from usv_nmpc.config import TS
    from usv_nmpc.plant.heron import HeronPlant

    out = np.empty((n, 2))
    if kind == "velocity":
        from usv_nmpc.control.controller import RtiController
        from usv_nmpc.control.options import VelocityOcpOptions
        from usv_nmpc.control.references import yaw_task

        c = RtiController(model, VelocityOcpOptions(horizon=H))
        ref = yaw_task((n if task_n is None else task_n) * TS + 5)
        plant = HeronPlant(seed=0)
        obs = plant.reset()
        t0 = float(obs.t)
        for k in range(n):
            out[k] = c(obs.nu, ref.window(float(obs.t) - t0, H, TS))
            obs = plant.step(out[k])
        return out
    from usv_nmpc.control.missions import star_mission
    from usv_nmpc.control.options import PositionOcpOptions
    from usv_nmpc.control.position_controller import PositionController

    mission = star_mission()
    c = PositionController(model, PositionOcpOptions(horizon=H))
    c.set_weights(mission.Q, mission.R, mission.Q if mission.Qf is None else mission.Qf)
    plant = HeronPlant(seed=0, initial_eta=mission.start)
    obs = plant.reset()
    tracker = mission.tracker(TS, H)
    for k in range(n):
        eta = np.asarray(obs.eta, float)
        tracker.update(k * TS, eta)
        out[k] = c(obs.nu, eta, tracker.reference(eta))
        obs = plant.step(out[k])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("models", "record", "compare"))
    ap.add_argument("path", type=Path, help="models: folder to write; record/compare: the .npz")
    ap.add_argument("--models", type=Path, help="folder written by `models`")
    ap.add_argument("--src", type=Path, default=HERE.parent / "src", help="the checkout's src/ to run")
    ap.add_argument("--updates", type=int, default=400)
    ap.add_argument("--tol", type=float, default=1e-9, help="max |thrust difference| [N] (compare)")
    ap.add_argument("--only", nargs="+", default=None, help="case labels, e.g. velocity-gru-20")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(args.src.resolve()))
    import usv_nmpc

    print("usv_nmpc from", usv_nmpc.__file__, flush=True)
    if args.action == "models":
        args.path.mkdir(parents=True, exist_ok=True)
        _models(args.path)
        return 0
    cases = [c for c in CASES if args.only is None or f"{c[0]}-{c[1]}-{c[2]}" in args.only]
    ref = dict(np.load(args.path)) if args.action == "compare" else {}
    got, worst = {}, 0.0
    for kind, name, H in cases:
        label = f"{kind}-{name}-{H}"
        t0 = time.perf_counter()
        task_n = len(ref[label]) if label in ref else None  # the recorded run's task, maybe fewer updates
        tau = fly(kind, _load(args.models, name, H), H, min(args.updates, task_n or args.updates), task_n)
        got[label] = tau
        line = f"{label:24s} {time.perf_counter() - t0:6.1f} s"
        if args.action == "compare":
            if label not in ref:
                line += "  (not recorded)"
            else:
                d = float(np.max(np.abs(tau - ref[label][:len(tau)])))  # fewer --updates: the first ones
                worst = max(worst, d)
                line += f"  max |dF| = {d:.2e} N{'' if d <= args.tol else '  EXCEEDS ' + format(args.tol, 'g')}"
        print(line, flush=True)
    if args.action == "record":
        np.savez(args.path, **got)
        print("wrote", args.path)
        return 0
    print(f"worst max |dF| = {worst:.2e} N (tolerance {args.tol:g})")
    return 0 if worst <= args.tol else 1


if __name__ == "__main__":
    sys.exit(main())
