"""Sizes past which a run would exhaust memory or take days, each limit with its reason.

Every command and the study file check their sizes against these before anything is built; a
size above its limit is refused with one line naming the argument, the limit and why, and
`--allow-large` runs it anyway. The estimates were measured on a 2-core x86_64 machine with
23 GB of memory under a load of about 12 (so an unloaded core is faster; the ratios hold):
- NMPC update (Fossen velocity OCP, FULL_CONDENSING_HPIPM): 0.5 ms at H = 20, 28 ms at H = 250,
  1.5 s at H = 1000 (CPU); creating the solver grew the process by 18, 33 and 216 MB (its
  condensed QP is dense in the 2H thrusts: time about H^3, memory about H^2). acados 0.2 does not check its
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
    why: str  # the estimate behind it, in a few words (the measurements: the module docstring)


# Against the thesis: H = 1000 is 50x its longest horizon; its training record is 764 s, its runs 30-64 s;
# its most epochs 2000, its widest network 128 and its deepest 3.
# horizon [steps]: control, train, evaluate, the study file; record_s: a collected record; run_s: a closed
# loop run (control --duration, a mission's time limit); threads: torch's; seeds: how many a study repeats;
# workers: local engine processes; peer_updates: per controller when plain acados is timed beside ours;
# grid_jobs: robustness points x seeds.
LIMITS: dict[str, Limit] = {
    "horizon": Limit(1000, "an NMPC update takes about 1.5 s there (15x Ts), growing as H^3, its memory as H^2"),
    "record_s": Limit(86_400.0, "a day of data: 864 000 rows (84 MB of CSV) that every fit and epoch reads"),
    "run_s": Limit(3_600.0, "36 000 NMPC updates, every step held in the log, the CSV and the figure"),
    "epochs": Limit(20_000, "10x the thesis's longest training: 2.5 h for a Seq2Seq at H = 20 on one core"),
    "width": Limit(512, "cost grows as the width squared: a 512-wide Seq2Seq epoch takes about 2 min on one core"),
    "layers": Limit(16, "time per epoch grows with the layers; 5x the thesis's deepest grid"),
    "threads": Limit(256, "threads beyond the cores only add switching, each with its own stack"),
    "seeds": Limit(20, "each seed repeats the study's training: about 0.9 core-hours a seed (docs/cluster.md)"),
    "epochs_scale": Limit(100.0, "the default study's 0.9 core-hours of training become 90"),
    "workers": Limit(64, "each local worker is a process of about 270 MB with torch loaded"),
    "peer_updates": Limit(10_000, "our NMPC and plain acados fly that many updates each, up to 4 ms an update"),
    "grid_jobs": Limit(500, "a robustness job takes about 7 min of one core: 500 are about 60 core-hours"),
}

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


__all__ = ["ALLOW_FLAG", "LIMITS", "Limit", "SEED_MAX", "SizeError", "check_size", "format_bytes",
           "physical_memory"]
