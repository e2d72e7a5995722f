"""The solver builds (gcc) of a run, counted over every process that compiles one.

Each process logs the solvers it compiles (control.acados_env.BUILDS: ours, the plain-acados peers'
and a Cython wrapper added to a cached solver). The driver's own log covers the stages it runs; a
job that may compile in a worker (a robustness grid point) returns its log in its result
(`job_builds`), and the driver notes the logs of the jobs that ran now (`note`), not of cached
ones. `since(mark)` is the union (by build id: a job run in the driver's own process is in both).
"""
from __future__ import annotations

from typing import Iterable

_NOTED: list[dict] = []  # builds reported by jobs that returned in this process


def _log() -> list[dict]:
    from ..control import acados_env

    return acados_env.BUILDS


def mark() -> tuple[int, int]:
    """Where the logs stand now: `since(mark())` later gives the builds in between."""
    return len(_log()), len(_NOTED)


def job_builds(start: int) -> list[dict]:
    """For a job function: the builds of this process since `start` (= mark()[0] when the job began)."""
    return [dict(r) for r in _log()[start:]]


def note(records: Iterable[dict] | None) -> None:
    """Builds a job reported (its result's "builds"); call it for jobs that ran now only."""
    _NOTED.extend(dict(r) for r in records or () if isinstance(r, dict) and r.get("id"))


def since(start: tuple[int, int]) -> list[dict]:
    seen, out = set(), []
    for r in [*_log()[start[0]:], *_NOTED[start[1]:]]:
        if r["id"] not in seen:
            seen.add(r["id"])
            out.append(r)
    return out


def tally(records: list[dict]) -> dict:
    """{"builds": n, "distinct": solver keys, "seconds": total, "by_kind": {kind: n}} of a run's builds.
    builds > distinct: one solver was compiled twice (two caches, or a cache that missed)."""
    kinds: dict[str, int] = {}
    for r in records:
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    return {"builds": len(records), "distinct": len({r["key"] for r in records}),
            "seconds": round(sum(float(r.get("seconds", 0.0)) for r in records), 1), "by_kind": kinds}


def describe(t: dict) -> str:
    """The run summary's lines: solver builds and trainings."""
    if not t.get("builds"):
        line = "solver builds: 0 (every solver from the cache)"
    else:
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(t["by_kind"].items()))
        line = f"solver builds: {t['builds']} ({kinds}; {t['seconds']:.0f} s of compiling)"
    tr = t.get("training")
    if tr:
        line += (f"\nnetworks: {tr['trained']} trained, {tr['from_store']} from the network store, "
                 f"{tr['merged']} jobs shared another job's training")
    return line


__all__ = ["describe", "job_builds", "mark", "note", "since", "tally"]
