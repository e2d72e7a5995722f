"""`usv-nmpc control velocity|position`: closed-loop NMPC runs (thesis 4.5 / 4.6) on the built-in
Heron or any boat (--plant).

A run whose stale-observation fraction exceeds --max-stale (default 5 % of the steps) or whose
solver fell back to the previous plan on more than --max-fallbacks of the steps (default 0: any
fallback) is degraded: it is printed, written into metrics.json as "degraded": {"reasons": [...]},
and the command exits 3. A time per update above Ts is warned about (the loop is then not real-time).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..config import NOISE_STD, TS
from ..models import available_models
from ..models.metrics import fit_defined, fit_note, format_fit
from ..utils.errors import UsageError
from ..utils.io import atomic_directory, atomic_write_json, read_json
from ..utils.limits import LIMITS, check_size
from .args import (EXIT_DEGRADED, add_allow_large, add_force, add_plant, check_sizes, existing_dir, fraction,
                   nonneg_float, output_dir, positive_float, positive_int, require_output, seed)
from .modelpaths import default_model, find_model, load_model

TASKS = ("yaw", "surge", "noisy-surge", "noisy-yaw")


def degradation(steps: int, stale_steps: float, fallbacks: int, max_stale: float, max_fallbacks: float) -> list[str]:
    """Reasons a run is degraded (empty: it is fine)."""
    reasons = []
    steps = max(int(steps), 1)
    if stale_steps / steps > max_stale:
        reasons.append(f"{stale_steps / steps:.1%} of {steps} steps had stale observations "
                       f"(zero thrust; threshold --max-stale {max_stale:g})")
    if fallbacks / steps > max_fallbacks:
        reasons.append(f"the solver fell back to the previous plan on {fallbacks} of {steps} steps "
                       f"(threshold --max-fallbacks {max_fallbacks:g})")
    return reasons


def _warn_realtime(what: str, timing: dict) -> None:
    t = timing.get("median", timing.get("mean"))
    if t is not None and t == t and t > TS * 1e3:
        print(f"usv-nmpc: warning: {what}: time per update {t:.1f} ms (median) exceeds Ts = {TS * 1e3:.0f} ms; "
              f"the loop is no longer real-time (a shorter --horizon is faster)", file=sys.stderr)


def _add_run_options(p: argparse.ArgumentParser, boat: str) -> None:
    """What every closed-loop run takes: degradation thresholds, --out, --force, --no-progress, the boat."""
    p.add_argument("--max-stale", type=fraction, default=0.05, metavar="F",
                   help="fraction of steps with stale observations above which the run is degraded (exit 3; "
                        "default 0.05)")
    p.add_argument("--max-fallbacks", type=fraction, default=0.0, metavar="F",
                   help="fraction of steps with a solver fallback above which the run is degraded (exit 3; "
                        "default 0: any)")
    p.add_argument("--out", required=True, type=output_dir, help="output folder (replaced by a rerun)")
    add_force(p)
    add_allow_large(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_plant(p, boat)


def _check_run(args: argparse.Namespace) -> Path:
    """Before anything is loaded or built: the sizes, --out may be written, a malformed --plant-arg."""
    from ..control.acados_env import check_solver_fits
    from ..plant.factory import parse_plant_args

    check_sizes(args, {"--horizon": LIMITS["horizon"], "--duration": LIMITS["run_s"]})
    # Even with --allow-large: a horizon whose solver cannot fit in memory (acados would crash). The
    # smallest model (3 states) needs the least; the build checks again with the model's own size.
    check_solver_fits(args.horizon, 3, 2, what=f"--horizon {args.horizon}")
    out = require_output(args.out, args.force)
    parse_plant_args(args.plant_arg)
    return out


def _add_velocity(sub) -> None:
    p = sub.add_parser(
        "velocity", help="velocity-tracking NMPC run (thesis 4.5)",
        description="Track a thesis velocity reference (4.5.1-4.5.3) with the SQP_RTI NMPC around one model, on the "
                    "built-in Heron or the boat --plant names. Writes DIR/metrics.json (fit eq. 4.8, time per "
                    "update, QP failures), DIR/log.csv and DIR/figure.png.")
    p.add_argument("--task", required=True, choices=TASKS)
    p.add_argument("--model", required=True, choices=available_models())
    p.add_argument("--horizon", type=positive_int, default=20,
                   help="prediction horizon H in steps of 0.1 s (default 20)")
    # --model-dir is checked by load_model: its message says how to train one
    p.add_argument("--model-dir", type=Path, default=None,
                   help="model folder (default: models/<model>-H<H>[-noisy]; a model with published thesis "
                        "parameters falls back to them)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="run length [s] (default 40 / 30 for noisy tasks)")
    p.add_argument("--noise-std", type=nonneg_float, default=None,
                   help="velocity measurement noise std (default: task's)")
    p.add_argument("--seed", type=seed, default=0, help="plant seed (noise)")
    p.add_argument("--Q", type=nonneg_float, nargs=3, default=None, metavar=("QU", "QV", "QR"),
                   help="tracking weights in SI (default: Section 4.5's 1e4 relative to the Heron's ranges, in the "
                        "boat's units; 1e4 1e4 1e4 on the Heron)")
    p.add_argument("--R", type=nonneg_float, nargs=2, default=None, metavar=("R1", "R2"),
                   help="thrust weights in SI (default: Section 4.5's 0.5 relative to the Heron's thrusts, in the "
                        "boat's units; 0.5 0.5 on the Heron)")
    p.add_argument("--Qf", type=nonneg_float, nargs=3, default=None, metavar=("QU", "QV", "QR"),
                   help="terminal weights in SI (default Q)")
    _add_run_options(p, "the boat to control")
    p.set_defaults(func=_run_velocity)


def _run_velocity(args: argparse.Namespace) -> int:
    from ..control.options import VelocityOcpOptions
    from ..experiments.stages.velocity import get_task, plot_velocity, run_velocity_task, write_run
    from ..plant.factory import make_plant

    out = _check_run(args)
    task = get_task(args.task)
    if args.duration is not None and args.duration < TS:
        raise UsageError(f"argument --duration: expected at least one step of Ts = {TS:g} s, got {args.duration:g}")
    model, source = load_model(args.model, args.horizon, args.model_dir, noisy=task.noise_std > 0)
    kw = {k: v for k, v in (("Q", args.Q), ("R", args.R), ("Qf", args.Qf)) if v is not None}
    opts = VelocityOcpOptions(horizon=args.horizon, **kw)  # validates the weights before any build
    sigma = task.noise_std if args.noise_std is None else float(args.noise_std)
    if args.plant.startswith("ws://"):  # a real boat: no seed, its noise is its own
        plant = make_plant(args.plant, args.plant_arg)
    else:
        plant = make_plant(args.plant, args.plant_arg, seed=args.seed, noise_std=sigma)
    t0 = time.perf_counter()
    try:
        log, metrics = run_velocity_task(model, task, args.horizon, seed=args.seed, options=opts,
                                         duration=args.duration, noise_std=args.noise_std, plant=plant,
                                         progress=not args.no_progress)
    finally:
        close = getattr(plant, "close", None)
        if callable(close):
            close()
    steps = len(log.t)
    if not fit_defined(metrics.get("fit")) and "fit_note" not in metrics:
        metrics["fit_note"] = fit_note("the reference over the fit window")
    metrics["plant"] = args.plant
    metrics["stale_steps"] = int(getattr(log, "stale_steps", 0))
    metrics["stale_fraction"] = metrics["stale_steps"] / max(steps, 1)
    metrics["model_source"] = source
    metrics["wall_s"] = time.perf_counter() - t0
    reasons = degradation(steps, metrics["stale_steps"], int(metrics["qp_failures"]), args.max_stale,
                          args.max_fallbacks)
    metrics["degraded"] = {"degraded": bool(reasons), "reasons": reasons,
                           "max_stale": args.max_stale, "max_fallbacks": args.max_fallbacks}
    png = plot_velocity({args.model: log}, f"{task.name} tracking, {args.model}, H = {args.horizon}",
                        noisy=metrics["noise_std"] > 0)
    with atomic_directory(out, force=args.force) as stage:
        write_run(stage, log, metrics, png)
    t = metrics["timing_ms"]
    print(f"{task.name} H={args.horizon} {args.model} ({source}): fit {format_fit(metrics['fit'])}, "
          f"time per update {t['mean']:.3f} ms mean / {t['max']:.3f} ms max "
          f"(prep {t['prep_mean']:.3f}, solve {t['solve_mean']:.3f}), QP failures {metrics['qp_failures']}, "
          f"stale steps {metrics['stale_steps']} of {steps}, "
          f"solver {'built' if metrics['solver_built'] else 'cached'} in {metrics['build_s']:.1f} s")
    print(f"wrote {out}/metrics.json, log.csv, figure.png")
    _warn_realtime(f"H = {args.horizon}", t)
    if reasons:
        for r in reasons:
            print(f"usv-nmpc: degraded run: {r}", file=sys.stderr)
        return EXIT_DEGRADED
    return 0


def _add_position(sub) -> None:
    p = sub.add_parser("position", help="position NMPC on a map (thesis 4.6): star, s, or a mission JSON file",
                       description="Fly a mission with the position NMPC around one or more models, on the built-in "
                                   "Heron or the boat --plant names; exit 3 when it is not completed.")
    p.add_argument("--map", default="star", help="'star', 's' or a mission JSON file (waypoints or a path; the "
                                                 "format is in control/missions.py)")
    p.add_argument("--model", default=None, choices=available_models(), action="append", dest="models",
                   help="model to fly; repeat to compare several on the same map (default: the first with published "
                        "parameters, i.e. no training needed)")
    p.add_argument("--model-dir", type=existing_dir, default=None,
                   help="a saved model folder, or a folder holding <model>/ or <model>_H<H>[_noisy]/ folders; "
                        "a model with published thesis parameters falls back to them")
    p.add_argument("--horizon", type=positive_int, default=20, help="prediction horizon H (default 20, thesis 4.6)")
    p.add_argument("--noise-std", type=nonneg_float, default=NOISE_STD,
                   help=f"velocity measurement noise sigma (default {NOISE_STD:g})")
    p.add_argument("--seed", type=seed, default=0, help="plant seed (noise)")
    p.add_argument("--gif", action="store_true", help="also write an animation (GIF)")
    _add_run_options(p, "the boat to fly (a plugin boat flies the mission from wherever its reset() puts it)")
    p.set_defaults(func=_run_position)


def _run_position(args: argparse.Namespace) -> int:
    from ..control.missions import get_mission
    from ..experiments.stages.position import run_scenario
    from ..models.boat import model_boat

    out = _check_run(args)
    mission = get_mission(args.map)  # a bad mission file fails here, before any model or solver
    check_size(mission.limits.time_limit_s, LIMITS["run_s"], f"--map {args.map}: time_limit_s", args.allow_large)
    names = list(dict.fromkeys(args.models or [default_model()]))
    models = {}
    for n in names:
        models[n], source = find_model(n, args.model_dir, args.horizon, noisy=args.noise_std > 0)
        print(f"{n}: {source}")
    mission = _fit_map(args.map, mission, model_boat(next(iter(models.values()))))
    degraded = False
    with atomic_directory(out, force=args.force) as stage:
        doc = run_scenario(mission, models, stage, horizon=args.horizon, noise_std=args.noise_std, seed=args.seed,
                           gif=args.gif, progress=not args.no_progress, plant=args.plant, plant_args=args.plant_arg,
                           hull=model_boat(next(iter(models.values()))).hull)
        for name, m in doc["metrics"].items():
            fails = {k: v for k, v in (m.get("failures") or {}).items() if k != "stale_s"}
            steps = int(round(float(m.get("duration_s") or 0.0) / TS)) + 1
            stale = float((m.get("failures") or {}).get("stale_s", 0.0)) / TS
            reasons = degradation(steps, stale, int(sum(fails.values())), args.max_stale, args.max_fallbacks)
            m["degraded"] = {"degraded": bool(reasons), "reasons": reasons,
                             "max_stale": args.max_stale, "max_fallbacks": args.max_fallbacks}
            degraded |= bool(reasons)
        metrics_file = stage / f"{mission.name}_metrics.json"
        if metrics_file.is_file():
            saved = read_json(metrics_file)
            saved["metrics"] = doc["metrics"]
            atomic_write_json(metrics_file, saved)
    for name, m in doc["metrics"].items():
        extra = (f", mean dist {m['mean_dist']:.3f} m, max {m['max_dist']:.3f} m" if "mean_dist" in m else "")
        if "mean_dist" in m:
            extra += f", fit {format_fit(m.get('fit'))}"
        comp = f" in {m['completion_s']:.1f} s" if m["completion_s"] is not None else f" ({m['message']})"
        print(f"{mission.name} / {name}: {m['status']}{comp}; time per update mean "
              f"{m['timing_ms']['mean']:.3f} ms, max {m['timing_ms']['max']:.3f} ms{extra}")
        _warn_realtime(f"{name}, H = {args.horizon}", m["timing_ms"])
        for r in m["degraded"]["reasons"]:
            print(f"usv-nmpc: degraded run: {name}: {r}", file=sys.stderr)
    print(f"wrote {out / (mission.name + '_metrics.json')} and figures {doc['figures']}")
    incomplete = not all(m["status"] == "completed" for m in doc["metrics"].values())
    return EXIT_DEGRADED if (incomplete or degraded) else 0


def _fit_map(spec: str, mission, boat):
    """A thesis map scaled to the boat's recorded capability, a map file checked against it; a map the
    boat cannot fly is one error line (yaw rate needed against available), before any solver is built."""
    from ..experiments.stages.position_fit import fit_to_boat

    fitted, check = fit_to_boat(spec, mission, boat.capability)
    if check is not None and not check.ok:
        raise UsageError(check.message(boat.name))
    if check is not None and check.scale != 1.0:
        print(f"{spec}: scaled by {check.scale:.3g} to {boat.name}: {check.message(boat.name)}")
    return fitted


def register(subparsers) -> None:
    p = subparsers.add_parser("control", help="closed-loop NMPC: track a velocity reference or fly a mission",
                              description="Closed-loop NMPC runs (thesis 4.5 / 4.6) on the built-in Heron or any "
                                          "boat (--plant).")
    sub = p.add_subparsers(dest="control_command", metavar="KIND", required=True)
    _add_velocity(sub)
    _add_position(sub)


__all__ = ["register", "degradation", "find_model"]
