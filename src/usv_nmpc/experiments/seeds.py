"""`reproduce --seeds N` as one grid: every seed's training jobs go to the engine at once, and the
report shows each table as mean ± std over the seeds, in the single-seed table's own format.

The seeds' stage results are merged leaf by leaf (`merge_results`): a number that differs between
seeds becomes a `MeanStd`, a float holding the mean whose format() appends " ± std" in the same
format spec, so every stage's report function prints "0.001234 ± 0.000056" where it printed
"0.001234". The figures that carry a metric (sweep heatmaps, latency curve, RMSE growth) are drawn
again from the merged results with the spread (`spread_figures`, DIR/seeds/).
"""
from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .jobs import plan
from .pipeline import RunContext, Stage, pending_jobs

_SPEC = re.compile(r"^(?P<head>(?:.?[<>=^])?[-+ ]?z?#?0?\d*[,_]?)(?P<prec>\.\d+)?(?P<type>[a-zA-Z%]?)$")


class MeanStd(float):
    """A number over seeds: the mean as a float, with .std (sample, ddof = 1), .values and .n;
    formats as "mean ± std", both in the format spec given (an integer spec becomes fixed point, a
    general one gives the std two significant digits; whole numbers without a spec, e.g. the seeds
    themselves, are listed)."""

    std: float
    values: list

    def __new__(cls, values: Sequence[float]):
        arr = np.asarray(values, float)
        obj = super().__new__(cls, float(np.mean(arr)))
        obj.std = float(np.std(arr, ddof=1)) if arr.size > 1 else 0.0
        obj.values = arr.tolist()
        return obj

    @property
    def n(self) -> int:
        return len(self.values)

    def __format__(self, spec: str) -> str:
        if not spec and all(float(v).is_integer() for v in self.values):  # e.g. a seed or a row count
            shown = ", ".join(f"{v:g}" for v in self.values[:6])
            return shown + (", ..." if self.n > 6 else "")
        m = _SPEC.match(spec)
        if m is None:
            return f"{float(self):{spec}} ± {self.std:{spec}}"
        kind = "f" if m["type"] in ("d", "n") else m["type"]
        prec = m["prec"] or (".0" if m["type"] in ("d", "n") else "")
        mean_spec = m["head"] + prec + kind
        std_spec = ".2g" if kind in ("g", "G", "") else prec + kind  # significant digits: two for the spread
        return f"{float(self):{mean_spec}} ± {self.std:{std_spec}}"

    def __str__(self) -> str:
        return format(self, ".4g")


def _number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def merge_results(values: Sequence[Any]) -> Any:
    """One structure from the seeds' equally shaped results: numbers that differ -> MeanStd (NaN
    in any seed: NaN), equal numbers stay; dicts by key (keys every seed has), equal-length lists
    element by element; anything else (text, figure names) is the first seed's."""
    first = values[0]
    if len(values) == 1:
        return first
    if all(_number(v) for v in values):
        if all(v == first for v in values[1:]):
            return first
        return MeanStd([float(v) for v in values])
    if all(isinstance(v, dict) for v in values):
        return {k: (merge_results([v[k] for v in values]) if all(k in v for v in values) else first[k])
                for k in first}
    if all(isinstance(v, list) for v in values) and len({len(v) for v in values}) == 1:
        return [merge_results(col) for col in zip(*values)]
    return first


def submit_seed_jobs(runs: Sequence[tuple[RunContext, list[Stage]]], seeded: Sequence[str], engine, *,
                     progress: bool = True) -> int:
    """Run the training jobs of every seeded stage of every seed's run on `engine` in one go, each
    result stored in its stage's job cache as it returns (the stages then find them there); jobs of
    one network, in any stage or seed, are one training (jobs.plan, with the run's network store).
    The stages those jobs need (the data) run first, seed by seed. Returns the number of jobs run."""
    entries, names = [], []
    for ctx, stages in runs:
        for stage in stages:
            if stage.name not in seeded or stage.jobs is None:
                continue
            jobs = pending_jobs(ctx, stages, stage.name)
            cache = ctx.job_cache(stage.name)
            prefix = f"seed {ctx.options.get('seed', 0)} {stage.name}: "
            entries += [(str(job.get("key", i)), job, cache, prefix) for i, job in enumerate(jobs or [])]
            if jobs and stage.name not in names:
                names.append(stage.name)
    if not entries:
        return 0
    p = plan([(prefix + key, job, _Prefixed(cache, prefix)) for key, job, cache, prefix in entries],
             networks=runs[0][0].network_cache())
    if p.tasks:
        desc = f"training ({', '.join(names)})" + (f", {len(runs)} seeds" if len(runs) > 1 else "")
        t0 = time.perf_counter()
        engine.run(p.tasks, on_result=p.store, progress=progress, desc=desc)
        first = runs[0][0]  # the other seeds' stages then run at the rate of the first's
        first.prerun_seconds, first.prerun_stages = time.perf_counter() - t0, tuple(names)
    return len(p.tasks)


class _Prefixed:
    """A stage's JobCache under keys made unique across stages and seeds (plan's task keys) by a prefix."""

    def __init__(self, cache, prefix: str):
        self.cache, self.prefix = cache, prefix

    def done(self, key: str) -> bool:
        return self.cache.done(self._key(key))

    def put(self, key: str, result) -> None:
        self.cache.put(self._key(key), result)

    def get(self, key: str) -> dict:
        return self.cache.get(self._key(key))

    def _key(self, key: str) -> str:
        return key[len(self.prefix):] if key.startswith(self.prefix) else key


def spread_figures(merged: dict, folder: Path, n: int) -> dict:
    """The merged results with their metric figures redrawn showing the spread over the seeds, in
    `folder`; figure entries become absolute paths (a report's relative links resolve to them)."""
    from .stages.identification_figures import plot_latency, plot_rmse_spread, plot_sweep_heatmap

    folder = Path(folder)
    out = dict(merged)
    if "sweep" in out and out["sweep"].get("figures"):
        sw = dict(out["sweep"])
        sw["figures"] = [str(plot_sweep_heatmap(sw, H, folder / f"sweep_H{H}_seeds.png").resolve())
                         for H in sw["horizons"]]
        out["sweep"] = sw
    if "latency" in out and out["latency"].get("figure"):
        lat = dict(out["latency"])
        lat["figure"] = str(plot_latency(lat, folder / "latency_seeds.png").resolve())
        out["latency"] = lat
    if "identification" in out:
        ident = dict(out["identification"])
        figures = []
        for f in ident.get("figures", []):
            m = re.fullmatch(r"rmse_growth_H(\d+)\.png", Path(f).name)
            if m and m[1] in ident.get("details", {}):
                path = folder / f"rmse_growth_H{m[1]}_seeds.png"
                f = str(plot_rmse_spread(ident["details"][m[1]], path, n).resolve())
            figures.append(f)
        ident["figures"] = figures
        out["identification"] = ident
    return out


def seed_note(n: int, first: int) -> str:
    return (f"> **{n} seeds** (`--seeds {n}`: seeds {first} to {first + n - 1}; data, initialization and "
            "noise drawn again for each). Every table shows mean ± std over the seeds (sample standard "
            "deviation) in the single-seed format; a number without ± is the same for every seed, and text "
            f"(e.g. a mission's status) is seed {first}'s. The sweep heatmaps, the latency curve and the "
            f"RMSE-growth figures show the spread; the other figures are seed {first}'s.\n")


__all__ = ["MeanStd", "merge_results", "seed_note", "spread_figures", "submit_seed_jobs"]
