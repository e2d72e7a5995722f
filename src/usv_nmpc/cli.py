"""The `usv-nmpc` command line: a thin layer over the package.

Each area contributes its sub-commands from its own module (`register(subparsers)`), so a new
stage or model does not touch this file.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# Modules that define `register(subparsers)`.
COMMAND_MODULES = (
    "usv_nmpc.data.commands",  # collect
    "usv_nmpc.models.commands",  # identify, train, evaluate
    "usv_nmpc.control.commands",  # control velocity / position
    "usv_nmpc.experiments.commands",  # reproduce, report
    "usv_nmpc.plant.commands",  # serve-sim
)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="usv-nmpc", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"usv-nmpc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted; finished stages are kept and a rerun resumes from them", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"usv-nmpc {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
