"""One progress bar for all long work: tqdm on stderr with rate and time left.

Shown only when asked for and when stderr is a terminal (a log file or a CI run gets no
carriage-return noise). A hidden bar still accepts update / set_postfix_str / close, so callers
never branch on it.
"""
from __future__ import annotations

import sys
from typing import Iterable


def show_progress(enabled: bool = True) -> bool:
    """True when a bar would be drawn: asked for, and stderr is a terminal."""
    try:
        return bool(enabled) and sys.stderr.isatty()
    except (AttributeError, ValueError):  # stderr replaced or closed
        return False


def progress_bar(iterable: Iterable | None = None, *, total: float | None = None, desc: str | None = None,
                 unit: str = "it", enabled: bool = True, leave: bool = False, **kwargs):
    """A tqdm bar (over `iterable`, or counting to `total`; None: unknown length) on stderr.

    kwargs go to tqdm (e.g. mininterval, bar_format, smoothing).
    """
    from tqdm import tqdm

    kwargs.setdefault("dynamic_ncols", True)
    return tqdm(iterable, total=total, desc=desc, unit=unit, leave=leave, file=sys.stderr,
                disable=not show_progress(enabled), **kwargs)


__all__ = ["progress_bar", "show_progress"]
