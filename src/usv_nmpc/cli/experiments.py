"""`usv-nmpc reproduce` (the whole study, cached and resumable) and `usv-nmpc report`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..utils.errors import OutputError, UsageError
from ..utils.io import check_output_dir
from .args import add_force, existing_dir, nonneg_int, output_dir, positive_float, positive_int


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


def _reproduce(args: argparse.Namespace) -> int:
    from ..experiments.pipeline import StageError
    from ..experiments.reproduce import reproduce

    out = Path(args.out)
    _check_study_dir(out, args.force)
    if args.only:
        from ..experiments.reproduce import stages

        names = [s.name for s in stages()]
        unknown = sorted(set(args.only) - set(names))
        if unknown:
            raise UsageError(f"argument --only: unknown stage(s) {', '.join(unknown)}; stages are {', '.join(names)}")
    opts = {"progress": not args.no_progress and sys.stderr.isatty(), "full_sweep": args.full_sweep,
            "thesis_epochs": args.thesis_epochs, "epochs_scale": args.epochs_scale, "seed": args.seed,
            "workers": args.workers, "gif": args.gif}
    try:
        doc = reproduce(out, quick=args.quick, options=opts, only=args.only, seeds=args.seeds)
    except StageError as exc:
        print(f"usv-nmpc: failed: {str(exc).splitlines()[0]}; finished stages are kept under {out}/stages: "
              f"fix the cause and rerun the same command to resume (--debug shows the traceback)", file=sys.stderr)
        if getattr(args, "debug", False):
            raise
        return 1
    _print_summary(doc, out)
    return 0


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
    p = sub.add_parser("reproduce", help="run the whole study on the built-in plant (cached, resumable)")
    p.add_argument("--out", required=True, type=output_dir, help="output folder (results.json, report.md, stages/)")
    add_force(p)
    p.add_argument("--quick", action="store_true", help="short data, few epochs, H = 5 only: a first look")
    p.add_argument("--full-sweep", action="store_true", help="the thesis's full architecture grid (slow)")
    p.add_argument("--seeds", type=positive_int, default=1, metavar="N",
                   help="repeat data, training and noise over N seeds and report mean ± std (default 1)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="the first study seed (default 0)")
    p.add_argument("--thesis-epochs", action="store_true",
                   help="train the clean models for the thesis's epochs (about 20 min more)")
    p.add_argument("--epochs-scale", type=positive_float, default=1.0, metavar="F", help="scale every epoch count by F")
    p.add_argument("--workers", type=positive_int, default=None, help="parallel training processes (default: cores)")
    p.add_argument("--gif", action="store_true", help="also write an animation of each position run")
    p.add_argument("--only", nargs="+", metavar="STAGE", help="run only these stages (and what they need)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_reproduce)

    p = sub.add_parser("report", help="rebuild report.html / report.md / results.json from a finished study")
    p.add_argument("dir", type=existing_dir, help="the folder given to `reproduce --out`")
    p.set_defaults(func=_report)
