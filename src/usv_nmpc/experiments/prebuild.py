"""A stage's solvers compiled before it flies, as many at a time as there are workers.

The velocity stage flies its runs one after another, so that Table 4.6's times are measured with
nothing else running, and used to compile each solver when its first run came: gcc on one core, the
other idle. Its solvers are compiled first instead, as jobs of local worker processes (the machine's
solver cache is where the flights look; a Ray engine's nodes have caches of their own, so this runs
on a local pool whatever the run's engine: the run's own when it is one), then the runs load them. A job constructs what a run
constructs (`velocity_controller`, `peers.timing.velocity_peer`): the same solver key, so a flight
that finds its solver compiled builds nothing. Which solvers are missing is found here first, by
constructing each with compiling forbidden (`acados_env.cached_only`: a cached solver loads in
~0.05 s): one job per missing solver key, and no pool at all when every solver is cached. The
plain-acados peers are jobs of their own and start first (longest first: a peer of a network that
predicts the whole horizon at once compiles its Hessian for minutes, ours in seconds).
"""
from __future__ import annotations

import sys
from typing import Iterable, Mapping

JOB_FUNCTION = "usv_nmpc.experiments.prebuild:build_job"
# an entry's "solver": our velocity NMPC, plain acados on its OCP, our position NMPC, plain acados on it
NMPC, PEER, POSITION, POSITION_PEER = "nmpc", "peer", "position", "position-peer"
PEER_COST = 10.0  # a peer's build against ours (the engine starts the costliest jobs first)


def velocity_controller(model, horizon: int):
    """The velocity NMPC a run of the velocity stage flies (its default options for the model's boat)."""
    from ..control.controller import RtiController
    from ..control.options import VelocityOcpOptions

    return RtiController(model, VelocityOcpOptions(horizon=int(horizon)))


def position_controller(model, horizon: int, options=None):
    """The position NMPC the position stage flies (PositionOcpOptions for the model's boat)."""
    from ..control.options import PositionOcpOptions
    from ..control.position_controller import PositionController

    opts = options or PositionOcpOptions(horizon=horizon)
    if getattr(model, "trained_horizon", None) not in (None, horizon):
        raise ValueError(f"{model.name} was trained for H = {model.trained_horizon}; the position NMPC asks "
                         f"for H = {horizon}")
    return PositionController(model, opts)


def _construct(model, entry: Mapping) -> None:
    from ..control.options import PositionOcpOptions, VelocityOcpOptions
    from ..models.boat import model_boat
    from .peers import timing

    kind, H = entry.get("solver", NMPC), int(entry["horizon"])
    if kind == NMPC:
        velocity_controller(model, H)
    elif kind == POSITION:
        position_controller(model, H)
    elif not model_boat(model).is_heron:  # plain acados is timed on the Heron only (the stages' peers)
        return
    elif kind == PEER:
        timing.velocity_peer(model, VelocityOcpOptions(horizon=H).bounded_for(model))
    elif kind == POSITION_PEER and timing.position_peer_skip(model, H) is None:
        timing.position_peer(model, PositionOcpOptions(horizon=H).bounded_for(model),
                             tuple(tuple(w) for w in entry["weights"]))


def build_job(payload: Mapping) -> dict:
    """Compile (or load) one solver of the model in payload["model_dir"] at payload["horizon"]: our
    velocity NMPC, or payload["solver"]'s (PEER, POSITION, POSITION_PEER with payload["weights"]);
    {"builds": this job's build log}."""
    import usv_nmpc.models  # noqa: F401  (registers every model)

    from ..models.base import load_predictor
    from . import builds

    start = builds.mark()[0]
    _construct(load_predictor(payload["model_dir"]), payload)
    return {"builds": builds.job_builds(start)}


def missing(entries: Iterable[Mapping]) -> list[dict]:
    """The entries whose solver is not cached, one per solver key (each constructed here with compiling
    forbidden)."""
    import usv_nmpc.models  # noqa: F401

    from ..control.acados_env import NotCached, cached_only
    from ..models.base import load_predictor

    out: dict[str, dict] = {}
    loaded: dict[str, object] = {}  # a model folder is loaded once for all its entries
    for e in entries:
        folder = str(e["model_dir"])
        if folder not in loaded:
            loaded[folder] = load_predictor(folder)
        model = loaded[folder]
        try:
            with cached_only():
                _construct(model, e)
        except NotCached as exc:
            out.setdefault(exc.key, dict(e))
    return list(out.values())


def prebuild(entries: Iterable[Mapping], *, workers: int | None = None, progress: bool = True,
             desc: str = "solver builds", engine=None) -> int:
    """Compile the missing solvers of `entries` ({"model_dir", "horizon", "solver": NMPC | PEER | POSITION |
    POSITION_PEER, and "weights" for the last}) on a local pool of `workers` (default: the usable cores;
    `engine`, the run's, when it is a local pool); returns how many were compiled. With one worker,
    or one solver missing, nothing runs here: the stage compiles as it goes, as before."""
    from ..engine import Job, local_pool, usable_cores
    from . import builds

    n = min(int(workers or usable_cores()), usable_cores())
    if n < 2:
        return 0
    todo = missing([dict(e, model_dir=str(e["model_dir"])) for e in entries])
    n = min(n, len(todo))
    if n < 2:
        return 0
    jobs = [Job(key=f"build-{i}", fn=JOB_FUNCTION, payload=e,
                cost=float(e["horizon"]) * (PEER_COST if e.get("solver") in (PEER, POSITION_PEER) else 1.0))
            for i, e in enumerate(todo)]
    compiled = 0

    def done(job, result):
        nonlocal compiled
        builds.note(result.get("builds"))
        compiled += len(result.get("builds") or ())

    if progress:
        print(f"{desc}: {len(jobs)} solvers to compile, {n} at a time", file=sys.stderr, flush=True)
    with local_pool(engine, n) as pool:
        pool.run(jobs, on_result=done, progress=progress, desc=desc)
    return compiled


__all__ = ["NMPC", "PEER", "POSITION", "POSITION_PEER", "build_job", "missing", "position_controller", "prebuild",
           "velocity_controller"]
