"""Stages of the study, cached by their settings so a rerun skips finished work.

A `Stage` names what it needs (earlier stages), what determines its outputs (`settings`), how it
runs (inside its own folder), how it adds to results.json (`publish`) and to the report
(`report`). Its folder is DIR/stages/<name>-<key>, where key hashes its settings and the keys of
the stages it needs; a finished stage leaves result.json there and is never run twice. Adding a
stage is one entry in `experiments.reproduce.stages()`.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..utils.io import atomic_directory, atomic_write_json, clean_stale_partials, sha256_json

RESULT_FILE = "result.json"


@dataclass
class RunContext:
    out: Path
    quick: bool = False
    options: dict = field(default_factory=dict)  # reproduce flags: full_sweep, seeds, progress, ...
    engine: Any = None  # engine.Engine of the run (one for every stage); None: each job list makes its own
    # Training run ahead of the stages (seeds.submit_seed_jobs): its seconds and the stages it was for,
    # so the time-left estimate counts that work once, at its own rate.
    prerun_seconds: float = 0.0
    prerun_stages: tuple = ()
    _dirs: dict = field(default_factory=dict)
    _results: dict = field(default_factory=dict)
    _keys: dict = field(default_factory=dict)

    @property
    def progress(self) -> bool:
        return bool(self.options.get("progress", True))

    def result(self, name: str) -> dict:
        """The result of a finished stage this one requires."""
        if name not in self._results:
            raise KeyError(f"stage '{name}' has not run; declare it in `requires`")
        return self._results[name]

    def stage_dir(self, name: str) -> Path:
        return self._dirs[name]

    def job_cache(self, name: str):
        """The JobCache of stage `name`'s training jobs, DIR/jobs/<name>-<key>: outside the stage's
        folder, so a killed run's finished jobs survive it (removed when the stage finishes)."""
        from ..engine.cache import JobCache

        return JobCache(self.out / "jobs" / f"{name}-{self._keys[name]}")

    def network_cache(self):
        """The run's trained networks, DIR/cache/networks, by train key (jobs.train_key): a network two
        stages (or two runs) ask for is trained once."""
        from ..engine.cache import JobCache

        return JobCache(self.out / "cache" / "networks")

    def path(self, name: str, key: str) -> Path:
        """A file a finished stage wrote: its result[key] is relative to its folder."""
        return self.stage_dir(name) / self.result(name)[key]


@dataclass
class Stage:
    name: str
    title: str
    # Does the work in the given folder and returns a JSON-able result; file paths in it are
    # relative to that folder (it is renamed on success): ctx.stage_dir(name) / path finds them.
    run: Callable[[RunContext, Path], dict]
    settings: Callable[[RunContext], dict] = lambda ctx: {}
    requires: tuple[str, ...] = ()
    publish: Callable[[dict, dict], None] | None = None  # (results_json, result) -> None, in place
    report: Callable[[RunContext, dict], str] | None = None  # markdown section for report.md
    summary: Callable[[dict], str] | None = None  # one line for the terminal at the end
    weight: float = 1.0  # rough cost: seconds of a full run on 2 cores, for the overall time-left estimate
    enabled: Callable[[RunContext], bool] | None = None  # False: left out of a run unless --only names it
    # The stage's training jobs (jobs.py dicts) without running them, so `reproduce --seeds N` can
    # submit every seed's at once; run() then finds them in ctx.job_cache(name).
    jobs: Callable[[RunContext], list] | None = None


class StageError(RuntimeError):
    """A stage that failed; the message says which stage and what to do."""


def stage_key(ctx: RunContext, stage: Stage) -> str:
    deps = {name: ctx._keys[name] for name in stage.requires}
    return sha256_json({"stage": stage.name, "settings": stage.settings(ctx), "deps": deps})[:12]


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_stages(ctx: RunContext, stages: list[Stage], quiet_cached: bool = False) -> dict:
    """Run (or load) every stage in order; returns {name: result}. quiet_cached: no line for a stage
    loaded from its folder (the stages a job list needs, loaded again before the run's own pass)."""
    root = ctx.out / "stages"
    root.mkdir(parents=True, exist_ok=True)
    for gone in clean_stale_partials(root):  # left by a killed run (its PID is in the name)
        _log(f"removed {gone.name}: the unfinished folder of a run that was killed")
    total_w = sum(s.weight for s in stages)
    done_w = ran_w = ran_s = 0.0  # the rate comes from the stages that ran, not the cached ones
    pre = {s.name for s in stages if s.name in ctx.prerun_stages} if ctx.prerun_seconds > 0 else set()
    if pre:  # their training is done: counted as done, at the rate it ran
        ran_s = ctx.prerun_seconds
        ran_w = done_w = sum(s.weight for s in stages if s.name in pre)
    for i, stage in enumerate(stages, 1):
        missing = [r for r in stage.requires if r not in ctx._results]
        if missing:
            raise StageError(f"stage '{stage.name}' needs {missing}, which come later or are missing")
        key = stage_key(ctx, stage)
        folder = root / f"{stage.name}-{key}"
        ctx._keys[stage.name] = key
        ctx._dirs[stage.name] = folder
        result_file = folder / RESULT_FILE
        head = f"[{i}/{len(stages)}] {stage.title}"
        if result_file.is_file():
            ctx._results[stage.name] = json.loads(result_file.read_text())
            if not quiet_cached:
                _log(f"{head}: cached ({folder.name})")
        else:
            _log(f"{head}: running -> {folder}")
            t0 = time.perf_counter()
            try:
                with atomic_directory(folder) as staging:
                    ctx._dirs[stage.name] = staging  # the stage writes here; renamed on success
                    result = stage.run(ctx, staging)
                    atomic_write_json(staging / RESULT_FILE, result)
            except KeyboardInterrupt:
                raise
            except Exception as exc:
                raise StageError(f"stage '{stage.name}' failed: {exc}") from exc
            finally:
                ctx._dirs[stage.name] = folder
            ctx._results[stage.name] = result
            shutil.rmtree(ctx.job_cache(stage.name).folder, ignore_errors=True)  # now in the stage's result
            ran_s += time.perf_counter() - t0
            ran_w += 0.0 if stage.name in pre else stage.weight
            _log(f"{head}: done in {time.perf_counter() - t0:.1f} s")
        done_w += 0.0 if stage.name in pre else stage.weight
        if done_w < total_w and ran_w > 0:
            left = ran_s / ran_w * (total_w - done_w)
            _log(f"    overall {100 * done_w / total_w:.0f} % of the study, about {left / 60:.1f} min left")
    return dict(ctx._results)


def pending_jobs(ctx: RunContext, stages: list[Stage], name: str) -> list | None:
    """Stage `name`'s training jobs without running the stage (the stages it needs run or load
    first); None when it has finished already or has no `jobs`."""
    by_name = {s.name: s for s in stages}
    need, todo = set(), list(by_name[name].requires)
    while todo:
        n = todo.pop()
        if n not in need:
            need.add(n)
            todo.extend(by_name[n].requires)
    run_stages(ctx, [s for s in stages if s.name in need], quiet_cached=True)
    stage = by_name[name]
    key = stage_key(ctx, stage)
    ctx._keys[name], ctx._dirs[name] = key, ctx.out / "stages" / f"{name}-{key}"
    if stage.jobs is None or (ctx._dirs[name] / RESULT_FILE).is_file():
        return None
    return stage.jobs(ctx)


def load_stages(ctx: RunContext, stages: list[Stage]) -> dict:
    """Load the results of finished stages without running anything (for `usv-nmpc report`)."""
    root = ctx.out / "stages"
    for stage in stages:
        if any(r not in ctx._results for r in stage.requires):
            continue
        key = stage_key(ctx, stage)
        folder = root / f"{stage.name}-{key}"
        ctx._keys[stage.name] = key
        ctx._dirs[stage.name] = folder
        if (folder / RESULT_FILE).is_file():
            ctx._results[stage.name] = json.loads((folder / RESULT_FILE).read_text())
    return dict(ctx._results)
