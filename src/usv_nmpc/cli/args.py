"""Typed argument validators shared by every command: a bad value is refused at parse time, before
anything is built, with a message naming the argument (argparse adds "argument --x:")."""
from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path

from ..utils.errors import OutputError
from ..utils.io import check_output_dir
from ..utils.limits import ALLOW_FLAG, SEED_MAX, Limit, check_size

Invalid = argparse.ArgumentTypeError
EXIT_USAGE = 2  # a user error (see cli/__init__.py for every exit code)
EXIT_DEGRADED = 3  # a degraded run: stale data or solver fallbacks above the threshold, a mission not completed


def _number(text: str, kind=float):
    try:
        val = kind(text)
    except (TypeError, ValueError):
        word = "an integer" if kind is int else "a number"
        raise Invalid(f"expected {word}, got {text!r}") from None
    if kind is float and not math.isfinite(val):
        raise Invalid(f"expected a finite number, got {text!r}")
    return val


def finite_float(text: str) -> float:
    return _number(text)


def positive_float(text: str) -> float:
    val = _number(text)
    if val <= 0:
        raise Invalid(f"expected a number > 0, got {text}")
    return val


def nonneg_float(text: str) -> float:
    val = _number(text)
    if val < 0:
        raise Invalid(f"expected a number >= 0, got {text}")
    return val


def fraction(text: str) -> float:
    val = _number(text)
    if not 0 <= val <= 1:
        raise Invalid(f"expected a fraction in [0, 1], got {text}")
    return val


def positive_int(text: str) -> int:
    val = _number(text, int)
    if val <= 0:
        raise Invalid(f"expected an integer > 0, got {text}")
    return val


def nonneg_int(text: str) -> int:
    val = _number(text, int)
    if val < 0:
        raise Invalid(f"expected an integer >= 0, got {text}")
    return val


def seed(text: str) -> int:
    """A random seed: an integer in 0 .. 2^32 - 1 (numpy's and torch's seeds take it)."""
    val = _number(text, int)
    if not 0 <= val <= SEED_MAX:
        raise Invalid(f"expected a seed in 0..{SEED_MAX}, got {text}")
    return val


def port(text: str) -> int:
    val = _number(text, int)
    if not 0 <= val <= 65535:
        raise Invalid(f"expected a TCP port in 0..65535, got {text}")
    return val


def existing_file(text: str) -> Path:
    """A readable regular file."""
    p = Path(text)
    if p.is_dir():
        raise Invalid(f"{text} is a folder, expected a file")
    if not p.exists():
        raise Invalid(f"no such file: {text}")
    if not os.access(p, os.R_OK):
        raise Invalid(f"{text} is not readable (permission denied)")
    return p


def existing_dir(text: str) -> Path:
    p = Path(text)
    if p.is_file():
        raise Invalid(f"{text} is a file, expected a folder")
    if not p.is_dir():
        raise Invalid(f"no such folder: {text}")
    return p


def output_dir(text: str) -> Path:
    """A folder path we could create or write in (ownership, which needs --force, is checked later)."""
    try:
        return check_output_dir(text, force=True, what="", replace=False)
    except OutputError as exc:
        raise Invalid(str(exc).strip()) from None


def output_csv(text: str) -> Path:
    p = Path(text)
    if p.suffix.lower() != ".csv":
        raise Invalid(f"expected a .csv file name (the sidecar goes next to it as .json), got {text}")
    if p.is_dir():
        raise Invalid(f"{text} is a folder, expected a .csv file name")
    try:
        check_output_dir(p.parent if str(p.parent) else ".", force=True, what="folder", replace=False)
    except OutputError as exc:
        raise Invalid(str(exc)) from None
    return p


_WS = re.compile(r"^wss?://[^:/\s]+(:\d{1,5})?/?$")


def plant_address(text: str) -> str:
    """'builtin' or ws://HOST:PORT."""
    if text == "builtin":
        return text
    if not _WS.match(text):
        raise Invalid(f"expected 'builtin' or ws://HOST:PORT, got {text!r}")
    m = re.search(r":(\d+)/?$", text)
    if m and not 0 < int(m[1]) <= 65535:
        raise Invalid(f"port out of range in {text!r}")
    return text


def plant_spec(text: str) -> str:
    """Any of the four plant forms (plant/factory.py); a name must be registered, ws:// well formed."""
    from ..plant.factory import available_plants

    text = text.strip()
    if text == "builtin" or "://" in text:
        return plant_address(text)
    if ":" in text:
        mod, _, attr = text.partition(":")
        if not (all(p.isidentifier() for p in mod.split(".")) and all(p.isidentifier() for p in attr.split("."))):
            raise Invalid(f"expected package.module:factory, got {text!r}")
        return text
    names = available_plants()
    if text not in names:
        raise Invalid(f"no plant {text!r} is registered (registered: {', '.join(sorted(names))}); expected 'builtin', "
                      "ws://HOST:PORT, package.module:factory or a registered name")
    return text


def add_plant(p: argparse.ArgumentParser, what: str = "the boat to drive", default: str | None = "builtin") -> None:
    """--plant SPEC and --plant-arg KEY=VALUE (repeatable), resolved by plant.factory.make_plant."""
    from ..plant.factory import PLANT_ARG_HELP, PLANT_HELP

    p.add_argument("--plant", default=default, metavar="PLANT", type=plant_spec, help=f"{what}: {PLANT_HELP}")
    p.add_argument("--plant-arg", action="append", default=[], metavar="KEY=VALUE", help=PLANT_ARG_HELP)


def add_force(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true",
                   help="replace the output even if it is not usv-nmpc's own earlier output (default: refuse)")


def add_allow_large(p: argparse.ArgumentParser) -> None:
    p.add_argument(ALLOW_FLAG, action="store_true",
                   help="run sizes above their limits anyway (horizon, durations, epochs, widths, layers, seeds, "
                        "workers ...: the message refusing one says its limit and why)")


def check_sizes(args: argparse.Namespace, sizes: dict[str, Limit]) -> None:
    """Before anything is built: every given size (option -> Limit; a list: each entry) within its
    limit, unless --allow-large. One line naming the option, the limit and why (exit 2)."""
    allow = bool(getattr(args, "allow_large", False))
    for option, limit in sizes.items():
        value = getattr(args, option.lstrip("-").replace("-", "_"), None)
        for v in (value if isinstance(value, (list, tuple)) else [value]):
            if v is not None:
                check_size(v, limit, option, allow)


def require_output(path: Path, force: bool, what: str = "--out") -> Path:
    """Before any work: `path` may be written as a whole (ours, empty, new, or --force)."""
    return check_output_dir(path, force, what=what)


__all__ = ["finite_float", "positive_float", "nonneg_float", "fraction", "positive_int", "nonneg_int", "seed", "port",
           "existing_file", "existing_dir", "output_dir", "output_csv", "plant_address", "plant_spec",
           "add_plant", "add_force", "add_allow_large", "check_sizes",
           "require_output"]
