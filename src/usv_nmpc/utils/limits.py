"""Sizes past which a run would exhaust memory or take days, each limit with its reason.

Every command and the study file check their sizes against these before anything is built; a
size above its limit is refused with one line naming the argument, the limit and why, and
`--allow-large` runs it anyway. The estimates were measured on a 2-core x86_64 machine with
23 GB of memory under a load of about 12 (so an unloaded core is faster; the ratios hold):
- NMPC update (Fossen velocity OCP, FULL_CONDENSING_HPIPM): 0.5 ms at H = 20, 28 ms at H = 250,
  1.5 s at H = 1000 (CPU); resident memory of the solver 18, 33 and 216 MB (its condensed QP
  is dense in the 2H thrusts: time about H^3, memory about H^2). acados 0.2 does not check its
  allocations: at H = 100 000 (about 1 TB) malloc fails and acados writes through NULL.
- training: 0.45 s per Seq2Seq epoch at H = 20 (1 x 32), 0.03 s per MS-MLP epoch (2 x 64), one
  torch thread on the thesis's 7641-row record (docs/noise-training.md);
- collect: 764 s of the built-in Heron in 4.7 s of CPU, 97 bytes of CSV per row;
- a local engine worker (a process with torch and usv_nmpc loaded): 270 MB resident.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from .errors import UsageError

ALLOW_FLAG = "--allow-large"


@dataclass(frozen=True)
class Limit:
    limit: float
    why: str  # the estimate behind it, in a few words


HORIZON = Limit(1000, "one NMPC update at H = 1000 takes about 1.5 s of CPU, 15x the 0.1 s sample time, and "
                      "grows as H^3, its solver's memory as H^2; the thesis's longest horizon is 20")
RECORD_S = Limit(86_400.0, "a day of data: 864 000 rows, about 84 MB of CSV, and every fit and epoch reads "
                           "all of it; the thesis's training record is 764.1 s")
RUN_S = Limit(3_600.0, "36 000 NMPC updates whose every step the log, CSV and figure hold; the thesis's runs "
                       "last 30-150 s")
EPOCHS = Limit(20_000, "10x the thesis's longest training (2000 epochs); a Seq2Seq at H = 20 then trains "
                       "for about 2.5 h (0.45 s per epoch on one core)")
WIDTH = Limit(512, "a layer's cost grows as its width squared: a 512-wide Seq2Seq epoch takes about "
                   "256 x 0.45 s, 2 min, on one core; the thesis's widest is 128")
LAYERS = Limit(16, "time per epoch grows with the layers: 16 is 5x the thesis's deepest grid (3)")
THREADS = Limit(256, "threads beyond the cores only add switching, and each reserves its own stack")
SEEDS = Limit(20, "each seed repeats the study's training and closed-loop runs: about 0.9 core-hours of "
                  "training per seed at the default epochs (docs/cluster.md)")
EPOCHS_SCALE = Limit(100.0, "every epoch count times F: the default study's 0.9 core-hours of training "
                            "becomes 90")
WORKERS = Limit(64, "each local worker is a process of about 270 MB with torch loaded; more workers than "
                    "cores only wait")
PEER_UPDATES = Limit(10_000, "each timing flies our NMPC and plain acados that many updates per model and "
                             "horizon, up to 4 ms each (docs/speed.md)")
GRID_JOBS = Limit(500, "each robustness job (one point, one seed) trains every model and flies three tasks: "
                       "about 7 min of one core (docs/robustness-notes.md), so 500 jobs are about 60 "
                       "core-hours")
SEED_MAX = 2**32 - 1  # numpy's and torch's seeds take it; derived seeds (2s + 1, s + k) stay in 64 bits


class SizeError(UsageError):
    """A size above its limit (or one that cannot work at all): one line naming the argument."""


def check_size(value: float, limit: Limit, what: str, allow: bool = False) -> None:
    """SizeError unless value <= limit.limit or allow (--allow-large)."""
    if value > limit.limit and not allow:
        raise SizeError(f"{what} {value:g} is above its limit of {limit.limit:g} ({limit.why}); "
                        f"pass {ALLOW_FLAG} to run it anyway")


def physical_memory() -> int | None:
    """Bytes of memory of this machine (None if unknown)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


def format_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} TB"


__all__ = ["ALLOW_FLAG", "EPOCHS", "EPOCHS_SCALE", "GRID_JOBS", "HORIZON", "LAYERS", "Limit", "PEER_UPDATES",
           "RECORD_S", "RUN_S", "SEEDS", "SEED_MAX", "SizeError", "THREADS", "WIDTH", "WORKERS", "check_size",
           "format_bytes", "physical_memory"]
