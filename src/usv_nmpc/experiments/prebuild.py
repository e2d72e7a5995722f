"""A stage's solvers compiled before it flies, as many at a time as there are workers.

The velocity stage flies its runs one after another, so that Table 4.6's times are measured with
nothing else running, and used to compile each solver when its first run came: gcc on one core, the
other idle. Its solvers are compiled first instead, as jobs of local worker processes (the machine's
solver cache is where the flights look; a Ray engine's nodes have caches of their own, so this runs
on a local pool whatever the run's engine), then the runs load them. A job constructs what a run
constructs (`velocity_controller`, `peers.timing.velocity_peer`): the same solver key, so a flight
that finds its solver compiled builds nothing. Which entries need a build is found here first, by
constructing each with compiling forbidden (`acados_env.cached_only`: a cached solver loads in
~0.05 s): one job per missing solver key, and no pool at all when every solver is cached.
"""
from __future__ import annotations

import sys
from typing import Iterable, Mapping

JOB_FUNCTION = "usv_nmpc.experiments.prebuild:build_job"


def velocity_controller(model, horizon: int):
    """The velocity NMPC a run of the velocity stage flies (its default options for the model's boat)."""
    from ..control.controller import RtiController
    from ..control.options import VelocityOcpOptions

    return RtiController(model, VelocityOcpOptions(horizon=int(horizon)))


def _construct(model, entry: Mapping) -> None:
    from ..models.boat import model_boat

    ctrl = velocity_controller(model, entry["horizon"])
    if entry.get("peer") and model_boat(model).is_heron:  # plain acados is timed on the Heron only
        from .peers.timing import velocity_peer

        velocity_peer(model, ctrl)


def build_job(payload: Mapping) -> dict:
    """Compile (or load) the velocity NMPC of the model in payload["model_dir"] at payload["horizon"],
    and with payload["peer"] its plain-acados peer; {"builds": this job's build log}."""
    import usv_nmpc.models  # noqa: F401  (registers every model)

    from ..models.base import load_predictor
    from . import builds

    start = builds.mark()[0]
    _construct(load_predictor(payload["model_dir"]), payload)
    return {"builds": builds.job_builds(start)}


def missing(entries: Iterable[Mapping], models: Mapping[str, object] | None = None) -> list[dict]:
    """The entries whose solvers are not all cached, one per missing solver key (constructed here with
    compiling forbidden). models: {model_dir: loaded model} to reuse (else each is loaded)."""
    import usv_nmpc.models  # noqa: F401

    from ..control.acados_env import NotCached, cached_only
    from ..models.base import load_predictor

    out: dict[str, dict] = {}
    for e in entries:
        model = (models or {}).get(str(e["model_dir"])) or load_predictor(e["model_dir"])
        try:
            with cached_only():
                _construct(model, e)
        except NotCached as exc:
            out.setdefault(exc.key, dict(e))
    return list(out.values())


def prebuild(entries: Iterable[Mapping], *, workers: int | None = None, progress: bool = True,
             desc: str = "solver builds") -> int:
    """Run build_job for each entry {"model_dir", "horizon", "peer"} on a local pool of `workers`
    (default: the usable cores); returns how many solvers were compiled. Nothing to gain with one
    worker or one entry: then nothing runs here and the flights build as they go."""
    from ..engine import Job, LocalEngine, usable_cores
    from . import builds

    entries = [dict(e, model_dir=str(e["model_dir"])) for e in entries]
    n = min(int(workers or usable_cores()), len(entries))
    if n < 2:
        return 0
    entries = missing(entries)
    n = min(n, len(entries))
    if n < 2:  # one solver to compile: the stage compiles it when it comes to it
        return 0
    jobs = [Job(key=f"build-{i}", fn=JOB_FUNCTION, payload=e, cost=1.0) for i, e in enumerate(entries)]
    compiled = 0

    def done(job, result):
        nonlocal compiled
        builds.note(result.get("builds"))
        compiled += len(result.get("builds") or ())

    if progress:
        print(f"{desc}: {len(jobs)} solvers, {n} at a time", file=sys.stderr, flush=True)
    with LocalEngine(n) as engine:
        engine.run(jobs, on_result=done, progress=progress, desc=desc)
    return compiled


__all__ = ["build_job", "missing", "prebuild", "velocity_controller"]
