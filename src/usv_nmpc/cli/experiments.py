"""`usv-nmpc reproduce` (the whole study, cached and resumable) and `usv-nmpc report`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..utils.errors import OutputError
from ..utils.io import check_output_dir
from ..utils.limits import LIMITS
from .args import (add_allow_large, add_force, add_plant, check_sizes, existing_dir, output_dir, plant_spec,
                   positive_float, positive_int, seed)

# The flags' sizes; the study file's are checked in experiments/study.py.
FLAG_SIZES = {"--seeds": LIMITS["seeds"], "--epochs-scale": LIMITS["epochs_scale"], "--workers": LIMITS["workers"]}


def _check_study_dir(out: Path, force: bool) -> None:
    """Reproduce adds to its folder (it resumes): a non-empty folder must be an earlier study, or --force."""
    check_output_dir(out, force=True, what="--out", replace=False)
    if force or not out.is_dir():
        return
    entries = [e.name for e in out.iterdir()]
    if entries and not ((out / "stages").is_dir() or (out / "results.json").is_file()):
        raise OutputError(f"--out {out} is a non-empty folder that is not a usv-nmpc study (no stages/ or "
                          f"results.json; holds e.g. {sorted(entries)[0]}); choose a new folder, or pass --force "
                          f"to write the study into it (nothing in it is deleted; report.md/html and results.json "
                          f"are overwritten)")


def _shared_overrides(args: argparse.Namespace) -> dict:
    """The flags `reproduce` and `study robustness` both take, as study-file overrides (None: not given)."""
    return {"study.quick": args.quick, "study.seed": args.seed, "study.epochs_scale": args.epochs_scale,
            "study.workers": args.workers, "study.engine": args.engine, "study.ray_address": args.ray_address,
            "study.progress": False if args.no_progress else None}


def _study(args: argparse.Namespace):
    """The study file (or the thesis's defaults) with the flags that were given laid over it."""
    from ..experiments.study import StudyFileError, resolve
    from ..plant.factory import parse_plant_args

    over = _shared_overrides(args) | {
        "study.full_sweep": args.full_sweep, "study.seeds": args.seeds, "study.thesis_epochs": args.thesis_epochs,
        "study.gif": args.gif, "study.only": args.only, "plant.spec": args.plant,
        "plant.args": parse_plant_args(args.plant_arg) if args.plant_arg else None,
        "robustness.enabled": False if args.no_robustness else None, "robustness.full_grid": args.full_robustness}
    peers = getattr(args, "peers", None)  # --peers also asks for them in a quick run
    over |= {"study.peers": peers, "study.quick_peers": True if peers else None}
    cfg = resolve(args.config, over, allow_large=args.allow_large)
    try:
        plant_spec(cfg.plant.spec)
    except argparse.ArgumentTypeError as exc:
        raise StudyFileError(f"{args.config or 'command line'}: plant.spec: {exc}") from None
    if not cfg.plant.spec.startswith("ws://"):  # a bad plant setting is an error now, not after a stage
        from ..plant.factory import make_plant

        getattr(make_plant(cfg.plant.spec, cfg.plant.args, seed=cfg.study.seed), "close", lambda: None)()
    return cfg


def _run_study(args: argparse.Namespace, out: Path, cfg, kept: str, **select) -> int:
    """Write the resolved study into `out` and run its stages (`select`: reproduce's only= / seeds=); a failed
    stage is one line naming what is kept (`kept`) and exit 1, its traceback under --debug."""
    from ..experiments.pipeline import StageError
    from ..experiments.reproduce import reproduce
    from ..experiments.study import write_resolved

    # progress on: a bar on a terminal, a line a minute in a log (utils/progress.py decides which)
    opts = cfg.options() | {"progress": bool(cfg.study.progress)}
    out.mkdir(parents=True, exist_ok=True)
    write_resolved(out, cfg, str(args.config) if args.config else None)
    try:
        doc = reproduce(out, quick=cfg.study.quick, options=opts, **select)
    except StageError as exc:
        print(f"usv-nmpc: failed: {str(exc).splitlines()[0]}; {kept}", file=sys.stderr)
        if getattr(args, "debug", False):
            raise
        return 1
    _print_summary(doc, out)
    return 0


def _robustness(args: argparse.Namespace) -> int:
    """`usv-nmpc study robustness`: the robustness stage alone (its own cache under --out)."""
    from ..experiments.study import resolve

    out = Path(args.out)
    check_sizes(args, FLAG_SIZES)
    _check_study_dir(out, args.force)
    cfg = resolve(args.config, _shared_overrides(args) | {"robustness.full_grid": args.full_grid,
                                                          "robustness.seeds": args.seeds},
                  allow_large=args.allow_large)
    return _run_study(args, out, cfg, f"finished grid points are kept under {out}/cache: rerun the same command "
                                      f"to resume", only=["robustness"])


def _register_study(sub) -> None:
    p = sub.add_parser("study", help="a study of its own (robustness: noise x latency x current in closed loop)",
                       description="A study beside the thesis's, with its own folder and cache.")
    group = p.add_subparsers(dest="study", metavar="STUDY", required=True, parser_class=type(p))
    what = "measurement noise, actuation latency and water current"
    r = group.add_parser("robustness",
                         help=f"closed-loop fit and S-map distance of every model over a grid of {what}",
                         description=f"Train and fly every model at each point and seed of a grid of {what}; "
                                     "finished points are cached, so a rerun or a larger grid runs only the new ones.")
    r.add_argument("--out", required=True, type=output_dir, help="output folder (results.json, report.md, cache/)")
    add_force(r)
    r.add_argument("--config", type=Path, default=None, metavar="STUDY.toml",
                   help="a study file; its [robustness] table sets the grid (studies/thesis.toml lists every "
                        "key with its default)")
    r.add_argument("--quick", action="store_true", default=None,
                   help="two points, one seed, tiny epochs, short tasks: a first look")
    r.add_argument("--full-grid", action="store_true", default=None,
                   help="every combination of the axes (36 points) instead of the default point and the extremes")
    r.add_argument("--seeds", type=positive_int, default=None, metavar="N", help="seeds per point (default 3)")
    r.add_argument("--seed", type=seed, default=None, help="the first seed (default 0)")
    r.add_argument("--epochs-scale", type=positive_float, default=None, metavar="F", help="scale every epoch count")
    r.add_argument("--engine", choices=("local", "ray"), default=None,
                   help="where the grid points run: local processes (default) or a Ray cluster")
    r.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                   help="the Ray head (default auto: $RAY_ADDRESS, else a local Ray)")
    r.add_argument("--workers", type=positive_int, default=None, help="local processes (default: cores)")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_allow_large(r)
    r.set_defaults(func=_robustness)


def _reproduce(args: argparse.Namespace) -> int:
    out = Path(args.out)
    check_sizes(args, FLAG_SIZES)
    _check_study_dir(out, args.force)
    cfg = _study(args)
    return _run_study(args, out, cfg, f"finished stages are kept under {out}/stages: fix the cause and rerun the "
                                      f"same command to resume (--debug shows the traceback)",
                      only=cfg.study.only or None, seeds=cfg.study.seeds)


def _print_summary(doc: dict, out: Path) -> None:
    for line in doc.get("summary", []):
        print(f"  {line}")
    print(f"results: {out / 'results.json'}\nreport:  {out / 'report.html'} (and report.md)")
    if doc.get("wall_time_s") is not None:
        print(f"wall time: {doc['wall_time_s']} s")


def _report(args: argparse.Namespace) -> int:
    from ..experiments.reproduce import rebuild_report

    doc = rebuild_report(args.dir)
    _print_summary(doc, Path(args.dir))
    return 0


def register(sub) -> None:
    p = sub.add_parser("reproduce", help="run the whole study (cached, resumable) on the built-in Heron or your boat",
                       description="Run the thesis's study (Chapter 4) as cached stages into results.json and "
                                   "report.html; the same command resumes an interrupted run.")
    p.add_argument("--out", required=True, type=output_dir, help="output folder (results.json, report.md, stages/)")
    add_force(p)
    p.add_argument("--config", type=Path, default=None, metavar="STUDY.toml",
                   help="a study file (see studies/thesis.toml, the defaults); the flags below override it")
    # Flags default to None: "not given", so the study file's value stands (experiments/study.py).
    p.add_argument("--quick", action="store_true", default=None,
                   help="short data, few epochs, H = 5 only: a first look")
    p.add_argument("--full-sweep", action="store_true", default=None,
                   help="the thesis's full architecture grid (slow)")
    p.add_argument("--seeds", type=positive_int, default=None, metavar="N",
                   help="repeat data, training and noise over N seeds and report mean ± std (default 1)")
    p.add_argument("--seed", type=seed, default=None, help="the first study seed (default 0)")
    p.add_argument("--thesis-epochs", action="store_true", default=None,
                   help="train the clean models for the thesis's epochs (about 20 min more)")
    p.add_argument("--epochs-scale", type=positive_float, default=None, metavar="F",
                   help="scale every epoch count by F (default 1)")
    p.add_argument("--workers", type=positive_int, default=None, help="parallel training processes (default: cores)")
    p.add_argument("--engine", choices=("local", "ray"), default=None,
                   help="where the training jobs run: local processes (default) or Ray (docs/cluster.md)")
    p.add_argument("--ray-address", default=None, metavar="ADDRESS",
                   help="the Ray head's host:port (default auto: $RAY_ADDRESS, else a local Ray for the run)")
    p.add_argument("--gif", action="store_true", default=None, help="also write an animation of each position run")
    p.add_argument("--only", nargs="+", metavar="STAGE", default=None,
                   help="run only these stages (and what they need)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-robustness", action="store_true", help="leave out the robustness stage (closed loop over measurement noise x actuation "
                        "latency x water current; not in the thesis)")
    p.add_argument("--peers", action=argparse.BooleanOptionalAction, default=None,
                   help="time plain acados beside our NMPC in Tables 4.6 / 4.10 (default on; off in --quick "
                        "unless --peers)")
    p.add_argument("--full-robustness", action="store_true", default=None,
                   help="the robustness stage on the full noise x latency x current grid (36 points)")
    add_plant(p, "the boat of the study (default builtin)", default=None)  # None: the study file's stands
    add_allow_large(p)
    p.set_defaults(func=_reproduce)

    _register_study(sub)

    p = sub.add_parser("report", help="rebuild report.html / report.md / results.json from a finished study",
                       description="Rebuild report.html, report.md and results.json from the finished stages of a "
                                   "study folder; runs nothing.")
    p.add_argument("dir", type=existing_dir, help="the folder given to `reproduce --out`")
    p.set_defaults(func=_report)
