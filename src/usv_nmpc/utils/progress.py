"""One progress bar for all long work: rate and time left, on stderr.

On a terminal: a tqdm bar. Elsewhere (a log file, nohup, a cluster job, CI) no carriage-return
noise: one plain line every LOG_EVERY_S seconds of a bar's life (none for work shorter than
that), and a closing line for a bar that printed any. The line comes on time even while nothing
advances (a solver build, one long epoch): a background ticker looks at every open bar once a
second. `USV_NMPC_LOG_EVERY` (seconds, 0 = never) changes the interval. A hidden bar still
accepts update / set_postfix_str / close, so callers never branch on it.
"""
from __future__ import annotations

import os
import sys
import threading
import time
import weakref
from typing import Callable, Iterable

LOG_EVERY_S = 60.0  # a line a minute: readable in a log, enough to see a rate
TICK_S = 1.0  # how often the ticker looks at the open bars [s]: a line is at most this late
TICKER_NAME = "usv-nmpc progress ticker"


def show_progress(enabled: bool = True) -> bool:
    """True when a bar would be drawn: asked for, and stderr is a terminal."""
    try:
        return bool(enabled) and sys.stderr.isatty()
    except (AttributeError, ValueError):  # stderr replaced or closed
        return False


def _log_every() -> float:
    try:
        return max(0.0, float(os.environ.get("USV_NMPC_LOG_EVERY", LOG_EVERY_S)))
    except ValueError:
        return LOG_EVERY_S


def _now() -> float:
    """The bars' clock (tests put a fake one here)."""
    return time.monotonic()


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class LogLines:
    """tqdm's small interface, printing a plain line now and then (see the module docstring)."""

    def __init__(self, iterable: Iterable | None = None, *, total: float | None = None, desc: str | None = None,
                 unit: str = "it", every: float = LOG_EVERY_S, stream=None,
                 clock: Callable[[], float] | None = None):
        if total is None and iterable is not None:
            try:
                total = len(iterable)  # type: ignore[arg-type]
            except TypeError:
                total = None
        self.iterable, self.total, self.desc, self.unit = iterable, total, desc or "progress", unit
        self.every, self.stream, self.n, self.postfix = float(every), stream, 0.0, ""
        self.clock = clock or _now
        self.t0 = self.last = self.clock()
        self.lines, self.closed = 0, False
        self._lock = threading.Lock()  # the ticker thread prints too
        if self.every > 0:
            _Ticker.watch(self)

    def __iter__(self):
        for item in self.iterable or ():
            yield item
            self.update(1)
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, n: float = 1) -> None:
        self.n += n
        self._maybe_print()

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = str(s)
        self._maybe_print()

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = {**dict(ordered_dict or {}), **kwargs}
        self.set_postfix_str(", ".join(f"{k}={v}" for k, v in items.items()))

    def tick(self) -> None:
        """Print the line if it is due, whether or not the work advanced (the ticker calls this)."""
        self._maybe_print()

    def line(self, final: bool = False) -> str:
        elapsed = self.clock() - self.t0
        if self.total:
            frac = min(1.0, self.n / self.total)
            done = f"{100 * frac:.0f}%" if self.unit == "%" else f"{self.n:g}/{self.total:g} {self.unit} ({100 * frac:.0f}%)"
        else:
            frac, done = None, f"{self.n:g} {self.unit}"
        parts = [f"{self.desc}: {done}"] + ([self.postfix] if self.postfix else [])
        if final:
            parts.append(f"done in {_clock(elapsed)}")
        else:
            if self.n > 0 and elapsed > 0 and self.unit != "%":
                rate = self.n / elapsed
                parts.append(f"{rate:.3g} {self.unit}/s" if rate >= 1 else f"{60 * rate:.3g} {self.unit}/min")
            parts.append(f"{_clock(elapsed)} elapsed")
            if frac and 0 < frac < 1:
                parts.append(f"~{_clock(elapsed * (1 - frac) / frac)} left")
        return ", ".join(parts)

    def _maybe_print(self) -> None:
        with self._lock:
            now = self.clock()
            if self.every > 0 and not self.closed and now - self.last >= self.every:
                self.last = now
                self._print(self.line())

    def _print(self, text: str) -> None:
        stream = self.stream or sys.stderr
        try:
            print(text, file=stream, flush=True)
            self.lines += 1
        except (OSError, ValueError):  # a closed or broken log: progress is not worth failing for
            self.every = 0.0

    def close(self) -> None:
        with self._lock:
            if not self.closed and self.lines:
                self._print(self.line(final=True))
            self.closed = True


class _Ticker:
    """One daemon thread that calls tick() on every open LogLines about once a second, so a bar
    whose work does not advance for minutes still prints its line on time."""

    _bars: "weakref.WeakSet[LogLines]" = weakref.WeakSet()
    _thread: threading.Thread | None = None
    _guard = threading.Lock()

    @classmethod
    def watch(cls, bar: LogLines) -> None:
        with cls._guard:
            cls._bars.add(bar)
            if cls._thread is None or not cls._thread.is_alive():
                cls._thread = threading.Thread(target=cls._loop, name=TICKER_NAME, daemon=True)
                cls._thread.start()

    @classmethod
    def _loop(cls) -> None:
        while True:
            time.sleep(TICK_S)
            with cls._guard:
                bars = [b for b in cls._bars if not b.closed]
                for b in list(cls._bars):
                    if b.closed:
                        cls._bars.discard(b)
            for b in bars:
                try:
                    b.tick()
                except Exception:  # progress is informative only
                    pass


def progress_bar(iterable: Iterable | None = None, *, total: float | None = None, desc: str | None = None,
                 unit: str = "it", enabled: bool = True, leave: bool = False, **kwargs):
    """A progress bar (over `iterable`, or counting to `total`; None: unknown length) on stderr.

    kwargs go to tqdm on a terminal (e.g. mininterval, bar_format, smoothing); elsewhere a LogLines.
    """
    if enabled and not show_progress(enabled):
        return LogLines(iterable, total=total, desc=desc, unit=unit, every=_log_every())
    from tqdm import tqdm

    kwargs.setdefault("dynamic_ncols", True)
    return tqdm(iterable, total=total, desc=desc, unit=unit, leave=leave, file=sys.stderr,
                disable=not enabled, **kwargs)


__all__ = ["LOG_EVERY_S", "LogLines", "progress_bar", "show_progress"]
