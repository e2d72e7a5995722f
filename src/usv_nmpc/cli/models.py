"""`usv-nmpc identify <model>`, `train <network>`, `evaluate`: model choices come from the registry."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..config import HORIZONS
from ..models import network_models
from ..utils.io import atomic_directory, atomic_write_json, check_output_dir
from ..utils.limits import LIMITS
from .args import (add_allow_large, add_force, check_sizes, existing_dir, existing_file, nonneg_float, output_dir,
                   positive_int, require_output, seed)


def register(subparsers) -> None:
    identify = _add_identify(subparsers)
    _add_identify_fossen(identify)
    _add_train(subparsers)
    _add_evaluate(subparsers)


# ---- identify ----------------------------------------------------------------------------------


def _add_identify(subparsers):
    p = subparsers.add_parser("identify", help="identify a physics-based model from a dataset",
                              description="Identify a physics-based model from a training dataset.")
    sub = p.add_subparsers(dest="model", metavar="MODEL", required=True)
    return sub


def _add_identify_fossen(identify_sub) -> None:
    from ..models.fossen import FossenModel

    p = identify_sub.add_parser(
        FossenModel.name, help="discrete Fossen model (thesis eq. 3.1) by output-error least squares",
        description="Identify the 13 parameters of the discrete Fossen model (thesis eq. 3.1) by "
                    "output-error (simulation-error) least squares, as MATLAB idnlgrey does (thesis 4.3). "
                    "Writes OUT/fossen.json (parameters, fits, MSEs) and the model folder OUT/fossen/.")
    p.add_argument("--train", required=True, type=existing_file, help="training dataset CSV")
    p.add_argument("--val", type=existing_file, default=None, help="validation dataset CSV (optional)")
    p.add_argument("--out", required=True, type=output_dir, help="output folder")
    add_force(p)
    p.add_argument("--weighting", choices=("none", "std", "noise"), default="none",
                   help="output weighting of the simulation error E: none = trace(E'E) in SI units, the "
                        "joint MSE of Table 4.3 (default); std = each state over its standard deviation; "
                        "noise = det(E'E), MATLAB's 'noise' weighting (slower)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_identify_fossen)


def _identify_outputs(out: Path, name: str, force: bool) -> tuple[Path, Path, Path]:
    """OUT is a folder others share (`train` writes models/<net>-H<H> beside it), so only OUT/<name>/ (a model
    folder: replaced if ours) and OUT/<name>.json (replaced if it is our report) are written."""
    from ..utils.errors import OutputError
    from ..utils.io import read_json

    check_output_dir(out, force=True, what="--out", replace=False)
    folder, report_file = out / name, out / f"{name}.json"
    check_output_dir(folder, force, what="--out")
    if report_file.is_dir():
        raise OutputError(f"--out: {report_file} is a folder, expected our report file")
    if report_file.exists() and not force:
        try:
            ours = {"params", "method"} <= set(read_json(report_file))
        except (ValueError, TypeError, OSError):
            ours = False
        if not ours:
            raise OutputError(f"--out: {report_file} exists and is not a report usv-nmpc wrote; not overwriting it "
                              f"(move it, or pass --force)")
    return out, folder, report_file


def _run_identify_fossen(args: argparse.Namespace) -> int:
    from ..data.dataset import read_dataset
    from ..models.fossen import FossenFitConfig, FossenModel, format_fossen_tables, identify_fossen

    out, folder, report_file = _identify_outputs(args.out, FossenModel.name, args.force)
    train = read_dataset(args.train)
    val = read_dataset(args.val) if args.val is not None else None
    t0 = time.perf_counter()
    model, summary = identify_fossen(train, val, progress=not args.no_progress,
                                     config=FossenFitConfig(weighting=args.weighting))
    elapsed = time.perf_counter() - t0
    report = {k: summary[k] for k in ("params", "fit_train", "fit_val", "mse_train", "mse_val", "fit_train_note",
                                      "fit_val_note", "warnings", "excitation") if k in summary}
    report.update(train=str(args.train), val=None if val is None else str(args.val),
                  train_hash=model.train_hash, method=summary.get("method", {}))
    with atomic_directory(folder, force=args.force) as stage:
        model.save(stage)
    atomic_write_json(report_file, report)
    print(f"Fossen model identified on {len(train)} samples of {args.train} in {elapsed:.1f} s "
          f"({summary['method'].get('criterion')}, weighting {args.weighting})")
    print()
    print(format_fossen_tables(summary))
    for w in summary.get("warnings", []):
        print(f"usv-nmpc: warning: {args.train}: {w}", file=sys.stderr)
    print(f"wrote {report_file} and {folder}/")
    return 0


# ---- train -------------------------------------------------------------------------------------


def _add_train(subparsers) -> None:
    p = subparsers.add_parser(
        "train", help="train a network predictor for one horizon",
        description="Train a multi-step network (thesis 3.2.2 / 3.2.4) on a training dataset; the checkpoint with "
                    "the lowest validation loss is kept (4.4.2). Defaults are the thesis's: the selected "
                    "architectures (4.4.3) and the training set-up of 4.4.2. Writes the model folder to --out.")
    p.add_argument("model", choices=network_models(), help="network type")
    p.add_argument("--train", required=True, type=existing_file, help="training dataset CSV")
    p.add_argument("--val", type=existing_file, default=None,
                   help="validation dataset CSV for checkpoint selection (default: last 20%% of --train)")
    p.add_argument("--horizon", required=True, type=positive_int, help="prediction horizon H in steps of Ts")
    p.add_argument("--layers", type=positive_int, default=None, help="hidden / recurrent layers (default: selected)")
    p.add_argument("--width", type=positive_int, default=None, help="hidden width (default: selected)")
    p.add_argument("--noise-std", type=nonneg_float, default=None,
                   help="velocity noise std added to the training data (thesis 4.5.3 uses 0.1; default 0)")
    p.add_argument("--epochs", type=positive_int, default=None,
                   help="epochs (default: the thesis's); another count compresses or stretches the "
                        "learning-rate schedule to the same number of halvings")
    p.add_argument("--seed", type=seed, default=None, help="seed of weights, shuffling and noise (default 0)")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch threads (default: 1, fastest for these small nets)")
    p.add_argument("--out", required=True, type=output_dir, help="model folder to write")
    add_force(p)
    add_allow_large(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_train)


def _run_train(args: argparse.Namespace) -> int:
    from ..data.dataset import read_dataset
    from ..experiments.evaluation import evaluate_horizon
    from ..experiments.jobs import train_model

    check_sizes(args, {"--horizon": LIMITS["horizon"], "--layers": LIMITS["layers"], "--width": LIMITS["width"],
                       "--epochs": LIMITS["epochs"], "--threads": LIMITS["threads"]})
    out = require_output(args.out, args.force)  # before a long training run, not after it
    train = read_dataset(args.train)
    val = read_dataset(args.val) if args.val is not None else None
    overrides = {k: v for k, v in (("layers", args.layers), ("width", args.width), ("noise_std", args.noise_std),
                                    ("epochs", args.epochs), ("seed", args.seed), ("torch_threads", args.threads))
                 if v is not None}
    t0 = time.perf_counter()
    model = train_model(args.model, train, val, args.horizon, progress=not args.no_progress, **overrides)
    elapsed = time.perf_counter() - t0
    with atomic_directory(out, force=args.force) as stage:
        model.save(stage)
    tr = model.training
    print(f"{args.model} H={args.horizon} trained on {tr.get('n_train_windows')} windows of {args.train} in "
          f"{elapsed:.1f} s: best epoch {tr.get('best_epoch')} of {tr.get('epochs_run')}, "
          f"validation loss (normalized) {tr.get('best_val_loss', float('nan')):.4g}")
    if val is not None:
        mse = evaluate_horizon({args.model: model}, val, args.horizon).mse[args.model]
        print(f"validation MSE(H={args.horizon}) in physical units, eq. (4.7): {mse:.6f}")
    print(f"wrote {out}/")
    return 0


# ---- evaluate ----------------------------------------------------------------------------------


def _add_evaluate(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate", help="validation MSE(H) of saved models beside thesis Table 4.5",
        description="Evaluate saved model folders on a validation dataset: MSE(H) of eq. (4.7) in physical "
                    "units, all models on the same windows, Fossen rolled out recursively. A model trained for "
                    "one horizon is evaluated only at that horizon. With --out, writes the RMSE growth and "
                    "example-segment figures (thesis Figs. 4.8-4.13) and evaluation.json.")
    p.add_argument("--val", required=True, type=existing_file, help="validation dataset CSV")
    p.add_argument("--models", required=True, nargs="+", type=existing_dir, metavar="DIR", help="model folders")
    p.add_argument("--horizons", nargs="+", type=positive_int, default=list(HORIZONS), metavar="H",
                   help="horizons to evaluate (default: 5 12 20)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the example segment's start (default 0)")
    p.add_argument("--out", type=output_dir, default=None, help="folder for figures and evaluation.json")
    add_force(p)
    add_allow_large(p)
    p.set_defaults(func=_run_evaluate)


def _run_evaluate(args: argparse.Namespace) -> int:
    from ..data.dataset import read_dataset
    from ..experiments.evaluate import evaluate_folders
    from ..experiments.report.tables import format_mse_table

    check_sizes(args, {"--horizons": LIMITS["horizon"]})
    if args.out is not None:
        require_output(args.out, args.force)
    val = read_dataset(args.val)
    if args.out is None:
        res = evaluate_folders(val, args.models, args.horizons, out_dir=None, seed=args.seed)
    else:
        with atomic_directory(args.out, force=args.force) as stage:
            res = evaluate_folders(val, args.models, args.horizons, out_dir=stage, seed=args.seed)
    for s in res["skipped"]:
        print(f"note: {s} not evaluated: its horizon is not among --horizons {args.horizons}", file=sys.stderr)
    from ..models.boat import boat_from_data

    heron = boat_from_data([val], warn=False).is_heron  # thesis values only describe the Heron
    print(f"Validation MSE(H), eq. (4.7), physical units, on {args.val} "
          f"({', '.join(f'H = {h}: {n} windows' for h, n in res['windows'].items())})"
          + ("; thesis Table 4.5 beside:" if heron else f" ({boat_from_data([val], warn=False).name}):"))
    print()
    print(format_mse_table(res["mse"], markdown=False, **({} if heron else {"thesis": {}})))
    if args.out is not None:
        print(f"wrote {len(res['figures'])} figures and evaluation.json to {args.out}/")
    return 0
