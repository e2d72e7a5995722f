"""The `usv-nmpc` command line: argument parsing and one-line errors; the work is done by the package
(one module here per command group).

Exit codes: 0 success; 1 an internal failure (a bug, a failed build or stage: the message says which);
2 a user error (bad argument, unusable file or folder, busy port: one line `usv-nmpc: error: ...`);
3 a degraded run (stale observations or solver fallbacks above the threshold, a mission not
completed: the run's files are written and marked); 130 / 143 interrupted by SIGINT / SIGTERM.
`--debug` (or USV_NMPC_DEBUG=1) shows the traceback of an error.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import traceback
import warnings

from ..utils.errors import Interrupted, UserError
from .args import EXIT_DEGRADED, EXIT_USAGE

DESCRIPTION = ("Learn the dynamics of a twin-thruster boat (the built-in Heron simulation, a boat behind rosbridge, "
               "or your own plant) from data and steer it with nonlinear MPC (acados SQP-RTI): collect data, "
               "identify and train models, track velocities, fly missions, and reproduce the thesis's study.")
EPILOG = ("exit codes: 0 success; 1 an internal failure (the message says which); 2 a bad argument or file; "
          "3 a degraded run (stale data, solver fallbacks, a mission not completed); 130 / 143 interrupted "
          "(rerun to resume). --debug shows the traceback of an error.")

# Errors a user can fix; anything else is a bug and keeps its traceback under --debug only too.
USER_ERRORS = (UserError, ValueError, FileNotFoundError, FileExistsError, PermissionError, IsADirectoryError,
               NotADirectoryError, OSError, UnicodeError)


class Parser(argparse.ArgumentParser):
    """argparse with our one-line error format (sub-parsers inherit it)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        where = self.prog.removeprefix("usv-nmpc").strip()
        hint = f" (see `{self.prog} --help`)"
        print(f"usv-nmpc: error: {where + ': ' if where else ''}{message}{hint}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__
    from . import control, data, experiments, models, plant

    parser = Parser(prog="usv-nmpc", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"usv-nmpc {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for group in (data, models, control, experiments, plant):
        group.register(sub)
    return parser


def _on_signal(signum, frame):
    raise Interrupted(signum)


def _error_line(exc: BaseException) -> str:
    """The first line of the message; an OSError without "[Errno N]" and with the file it names."""
    text = str(exc)
    if isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror
        if exc.filename is not None and str(exc.filename) not in text:
            text = f"{exc.filename}: {text}"
    return " ".join(text.split("\n")[0].split()) or type(exc).__name__


def _print_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"usv-nmpc: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("USV_NMPC_DEBUG") == "1"  # anywhere on the line
    parser = build_parser()
    try:
        args = parser.parse_args([a for a in argv if a != "--debug"])
    except SystemExit as exc:  # a refused argument (2), --help or --version (0): a return code, like the rest
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
    args.debug = debug
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    old = signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, _on_signal)
    except ValueError:  # not the main thread (a test runner's worker): keep the default
        old = None
    try:
        with warnings.catch_warnings():  # a warning is one line for the user, not a source listing
            warnings.simplefilter("default")
            warnings.showwarning = _print_warning
            return int(args.func(args) or 0)
    except KeyboardInterrupt as exc:
        if debug:
            traceback.print_exc()
        print("usv-nmpc: interrupted; rerun to resume (finished work is kept)", file=sys.stderr)
        return getattr(exc, "exit_code", 130)
    except USER_ERRORS as exc:
        if debug:
            traceback.print_exc()
        print(f"usv-nmpc: error: {_error_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # a failure that is not the user's: say so in one line
        if debug:
            traceback.print_exc()
        print(f"usv-nmpc: failed: {type(exc).__name__}: {_error_line(exc)}"
              + ("" if debug else " (rerun with --debug for the traceback)"), file=sys.stderr)
        return 1
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


__all__ = ["main", "build_parser", "EXIT_USAGE", "EXIT_DEGRADED"]
