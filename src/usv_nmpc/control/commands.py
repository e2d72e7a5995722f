"""`usv-nmpc control ...`: closed-loop NMPC runs on the built-in Heron.

    usv-nmpc control velocity --task {yaw,surge,noisy-surge,noisy-yaw} --model {fossen,msmlp,seq2seq}
                              --horizon H --out DIR [--model-dir PATH]

Model folder (read with usv_nmpc.models.load_predictor): --model-dir, else the default
`models/<model>-H<H>` (noiseless tasks) or `models/<model>-H<H>-noisy` (noisy tasks) under the
current folder (or $USV_NMPC_MODELS). For fossen with no folder, the thesis's Table 4.2
parameters are used.

Position control adds its sub-command by appending a `(name, add_function)` pair to
`CONTROL_COMMANDS` (see `_add_velocity` for the pattern).
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path


def default_model_dir(model: str, horizon: int, noisy: bool) -> Path:
    root = Path(os.environ.get("USV_NMPC_MODELS", "models"))
    return root / (f"{model}-H{horizon}" + ("-noisy" if noisy else ""))


def load_model(model: str, horizon: int, model_dir: Path | None, noisy: bool = False):
    """The predictor for a run; a clear error naming the folder looked in if there is none."""
    from ..models import load_predictor

    path = Path(model_dir) if model_dir is not None else default_model_dir(model, horizon, noisy)
    if path.is_dir():
        pred = load_predictor(path)
        if pred.name != model:
            raise ValueError(f"{path} holds a '{pred.name}' model, but --model {model} was asked for")
        return pred, str(path)
    if model == "fossen" and model_dir is None:
        from ..models.fossen import FossenModel

        return FossenModel.thesis(), "thesis Table 4.2 parameters"
    raise FileNotFoundError(
        f"no {model} model folder at {path}: train one (`usv-nmpc train {model} --horizon {horizon} --out {path} ...`)"
        " or pass --model-dir")


def _add_velocity(sub) -> None:

    p = sub.add_parser(
        "velocity", help="velocity-tracking NMPC run (thesis 4.5)",
        description="Track a thesis velocity reference (4.5.1-4.5.3) with the SQP_RTI NMPC around one model on the "
                    "built-in Heron. Writes DIR/metrics.json (fit eq. 4.8, time per update, QP failures), "
                    "DIR/log.csv and DIR/figure.png.")
    p.add_argument("--task", required=True, choices=("yaw", "surge", "noisy-surge", "noisy-yaw"))
    from ..models import available_models

    p.add_argument("--model", required=True, choices=available_models())
    p.add_argument("--horizon", type=int, default=20, help="prediction horizon H in steps of 0.1 s (default 20)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--model-dir", type=Path, default=None,
                   help="model folder (default: models/<model>-H<H>[-noisy]; fossen falls back to Table 4.2)")
    p.add_argument("--duration", type=float, default=None, help="run length [s] (default 40 / 30 for noisy tasks)")
    p.add_argument("--noise-std", type=float, default=None, help="velocity measurement noise std (default: task's)")
    p.add_argument("--seed", type=int, default=0, help="plant seed (noise)")
    p.add_argument("--Q", type=float, nargs=3, default=None, metavar=("QU", "QV", "QR"),
                   help="tracking weights (default 1e4 1e4 1e4, Section 4.5)")
    p.add_argument("--R", type=float, nargs=2, default=None, metavar=("R1", "R2"),
                   help="thrust weights (default 0.5 0.5, Section 4.5)")
    p.add_argument("--Qf", type=float, nargs=3, default=None, metavar=("QU", "QV", "QR"),
                   help="terminal weights (default Q)")
    p.add_argument("--plant", default="builtin", metavar="PLANT",
                   help="where the boat is: 'builtin' (default) or ws://HOST:PORT for a boat behind rosbridge "
                        "(Gazebo, a real Heron, `usv-nmpc serve-sim`; noise and latency are then the simulator's)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run_velocity)


def _run_velocity(args: argparse.Namespace) -> int:
    from ..experiments.velocity import get_task, plot_velocity, run_velocity_task, write_run
    from .ocp import VelocityOcpOptions

    task = get_task(args.task)
    model, source = load_model(args.model, args.horizon, args.model_dir, noisy=task.noise_std > 0)
    kw = {k: v for k, v in (("Q", args.Q), ("R", args.R), ("Qf", args.Qf)) if v is not None}
    opts = VelocityOcpOptions(horizon=args.horizon, **kw)
    from ..plant.factory import make_plant

    sigma = task.noise_std if args.noise_std is None else float(args.noise_std)
    remote = getattr(args, "plant", "builtin") != "builtin"
    plant = make_plant(args.plant) if remote else make_plant("builtin", seed=args.seed, noise_std=sigma)
    t0 = time.perf_counter()
    try:
        log, metrics = run_velocity_task(model, task, args.horizon, seed=args.seed, options=opts,
                                         duration=args.duration, noise_std=args.noise_std, plant=plant,
                                         progress=not args.no_progress)
    finally:
        close = getattr(plant, "close", None)
        if callable(close):
            close()
    metrics["plant"] = args.plant
    metrics["stale_steps"] = int(getattr(log, "stale_steps", 0))
    metrics["model_source"] = source
    metrics["wall_s"] = time.perf_counter() - t0
    png = plot_velocity({args.model: log}, f"{task.name} tracking, {args.model}, H = {args.horizon}",
                        noisy=metrics["noise_std"] > 0)
    write_run(args.out, log, metrics, png)
    t = metrics["timing_ms"]
    print(f"{task.name} H={args.horizon} {args.model} ({source}): fit {metrics['fit']:.2f} %, "
          f"time per update {t['mean']:.3f} ms mean / {t['max']:.3f} ms max "
          f"(prep {t['prep_mean']:.3f}, solve {t['solve_mean']:.3f}), QP failures {metrics['qp_failures']}, "
          f"solver {'built' if metrics['solver_built'] else 'cached'} in {metrics['build_s']:.1f} s")
    print(f"wrote {args.out}/metrics.json, log.csv, figure.png")
    return 0


# (name, add_function(control_subparsers)); position control appends its own entry.
def _add_position(sub) -> None:
    from ..experiments.position import add_position_parser  # `control position` (thesis 4.6)

    add_position_parser(sub)


CONTROL_COMMANDS: list = [("velocity", _add_velocity), ("position", _add_position)]


def register(subparsers) -> None:
    p = subparsers.add_parser("control", help="closed-loop NMPC on the built-in Heron",
                              description="Closed-loop NMPC runs (thesis 4.5 / 4.6).")
    sub = p.add_subparsers(dest="control_command", metavar="KIND")
    for _, add in CONTROL_COMMANDS:
        add(sub)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
