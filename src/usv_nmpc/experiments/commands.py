"""CLI: `usv-nmpc reproduce` (the whole study) and `usv-nmpc report` (rebuild the report)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _reproduce(args: argparse.Namespace) -> int:
    from .pipeline import StageError
    from .reproduce import reproduce

    opts = {"progress": not args.no_progress and sys.stderr.isatty(), "full_sweep": args.full_sweep,
            "thesis_epochs": args.thesis_epochs, "epochs_scale": args.epochs_scale, "seed": args.seed,
            "workers": args.workers, "gif": args.gif}
    try:
        doc = reproduce(args.out, quick=args.quick, options=opts, only=args.only, seeds=args.seeds)
    except StageError as exc:
        print(f"usv-nmpc reproduce: {exc}\n  finished stages are kept under {args.out}/stages; "
              f"fix the cause and rerun the same command to resume.", file=sys.stderr)
        return 1
    _print_summary(doc, Path(args.out))
    return 0


def _print_summary(doc: dict, out: Path) -> None:
    for line in doc.get("summary", []):
        print(f"  {line}")
    print(f"results: {out / 'results.json'}\nreport:  {out / 'report.html'} (and report.md)")
    if doc.get("wall_time_s") is not None:
        print(f"wall time: {doc['wall_time_s']} s")


def _report(args: argparse.Namespace) -> int:
    from .reproduce import rebuild_report

    doc = rebuild_report(args.dir)
    _print_summary(doc, Path(args.dir))
    return 0


def register(sub) -> None:
    p = sub.add_parser("reproduce", help="run the whole study on the built-in plant (cached, resumable)")
    p.add_argument("--out", required=True, help="output folder (results.json, report.md, stages/)")
    p.add_argument("--quick", action="store_true", help="short data, few epochs, H = 5 only: a first look")
    p.add_argument("--full-sweep", action="store_true", help="the thesis's full architecture grid (slow)")
    p.add_argument("--seeds", type=int, default=1, metavar="N",
                   help="repeat data, training and noise over N seeds and report mean ± std (default 1)")
    p.add_argument("--seed", type=int, default=0, help="the first study seed (default 0)")
    p.add_argument("--thesis-epochs", action="store_true",
                   help="train the clean models for the thesis's 1000 / 2000 epochs (about 20 min more)")
    p.add_argument("--epochs-scale", type=float, default=1.0, metavar="F", help="scale every epoch count by F")
    p.add_argument("--workers", type=int, default=None, help="parallel training processes (default: cores)")
    p.add_argument("--gif", action="store_true", help="also write an animation of each position run")
    p.add_argument("--only", nargs="+", metavar="STAGE", help="run only these stages (and what they need)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_reproduce)

    p = sub.add_parser("report", help="rebuild report.html / report.md / results.json from a finished study")
    p.add_argument("dir", help="the folder given to `reproduce --out`")
    p.set_defaults(func=_report)
