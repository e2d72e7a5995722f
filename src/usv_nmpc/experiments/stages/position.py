"""Position-control experiments of thesis 4.6: the star and S maps, metrics, figures, the pipeline stage.

Scenario: each registered model flies the mission on the built-in Heron with velocity measurement
noise sigma = config.NOISE_STD (4.6), the networks noise-trained (4.5.3), H = 20. Figures are in
position_figures.py.

Metrics:
- star map (Tables 4.9, 4.10): completion time = time at which the last waypoint's acceptance
  circle is entered (None if the mission ended otherwise, with its status); time per update
  (x0 incl. the Seq2Seq encoder pass + preparation + SQP_RTI solve), mean and max, wall clock
  (as the thesis) and CPU time (the machine may be shared; wall time then includes waiting); and
  against plain acados timed in the same process, noiseless (experiments/peers/timing.py).
- S map (Table 4.11): distance from the TRUE position at every update of the run to the closest
  point of the continuous track (exact for lines and arcs), mean and max; fit (eq. 4.8) of the
  stacked true (x, y) trajectory against those closest points:
      fit = 100 (1 - ||P - C||_F / ||C - mean_rows(C)||_F),
  P, C (N, 2) the positions and their closest track points, the mean taken per coordinate.
"""
from __future__ import annotations

import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ...config import NOISE_STD
from ...control.missions import Mission, PathMission, WaypointMission, get_mission
from ...models.registry import label
from ...utils.io import atomic_write_json, atomic_write_text
from ...utils.progress import progress_bar
from .position_figures import animate, plot_snapshots, plot_time_series, plot_trajectories
from .position_fit import fit_lines, fit_to_boat, study_capability
from .position_variants import comparison_md
from ...control.feasible import RULE
from ..peers.timing import peer_setting, timed_on_plant
from ..study_models import identified_models, identified_paths, in_study_order, is_reference, network_dirs

STAR_SNAPSHOTS = (0.0, 20.0, 35.0, 45.0)  # Figs. 4.24-4.25
MAP_CEILINGS_VERSION = 2  # bump when the maps' open-loop ceilings change (it keys the stage's cache)
S_SNAPSHOTS = (0.0, 5.0, 7.5, 12.5, 15.0, 20.0)  # Figs. 4.28-4.30


@dataclass
class PositionSettings:
    """What determines the position experiments; defaults are the thesis's (4.6)."""

    horizon: int = 20  # H = 20 in all position experiments (4.6)
    noise_std: float = NOISE_STD  # sigma of the velocity measurement noise (4.6)
    seed: int = 0  # plant noise seed
    maps: tuple[str, ...] = ("star", "s")
    gif: bool = False  # write an animation of each map (slow-ish: a few seconds per map)
    # Flights per map and model whose updates the timing pools (the trajectory is the first's; the
    # plant is seeded, so the others repeat it). An S-map flight has ~215 updates: one 20 ms
    # preemption of a shared machine moves its mean by 0.1 ms. Not a thesis value.
    timing_flights: int = 3


# ------------------------------------------------------------------------------- metrics

def path_metrics(mission: PathMission, positions) -> dict:
    """Mean / max exact distance of positions (N, 2) to the track and the eq. (4.8) fit (see module doc)."""
    P = np.asarray(positions, dtype=float).reshape(-1, 2)
    d = mission.track.distances(P)
    C = mission.track.closest_points(P)
    den = np.linalg.norm(C - C.mean(axis=0))
    out = {"mean_dist": float(d.mean()), "max_dist": float(d.max())}
    if den > 0:
        out["fit"] = float(100.0 * (1.0 - np.linalg.norm(P - C) / den))
    else:  # every closest point is the same: eq. (4.8) divides by zero
        out.update(fit=None, fit_note="undefined: the track points closest to the path do not spread")
    return out


def run_metrics(mission: Mission, run) -> dict:
    out = {"status": run.status, "completion_s": run.completion_s, "message": run.message,
           "timing_ms": {k: [float(x) for x in v] if isinstance(v, list) else float(v)
                         for k, v in run.timing_ms.items()}, "failures": run.failures,
           "duration_s": float(run.t[-1] - run.t[0]) if len(run.t) else 0.0, "weights": run.weights,
           "saturation": run.saturation}
    if isinstance(mission, PathMission):
        out.update(path_metrics(mission, run.true_eta[:, :2]))
    else:
        out["waypoints_reached"] = int(np.max(run.target)) + (1 if run.status == "completed" else 0) \
            if len(run.target) else 0
    return out


# ------------------------------------------------------------------------------- models

def load_models(paths: dict[str, str | Path]) -> dict:
    """{name: model folder} -> {name: Predictor}."""
    import usv_nmpc.models  # noqa: F401  (registers every model)
    from ...models.base import load_predictor

    return {name: load_predictor(p) for name, p in paths.items()}


def controller_for(model, horizon: int, options=None):
    """The position NMPC the stage flies (experiments/prebuild.py compiles it ahead)."""
    from ..prebuild import position_controller

    return position_controller(model, horizon, options)


def pooled_timing(runs) -> dict:
    """Time per update over several flights [ms]: each flight without its cold first update (and
    the final row run_mission appends), as `UpdateTiming.summary_ms` does for one."""
    per = [(r.prep_s + r.solve_s)[1:-1] * 1e3 for r in runs]
    t = np.concatenate(per)
    if t.size == 0:
        return dict(runs[0].timing_ms)
    p = np.concatenate([r.prep_s[1:-1] for r in runs]) * 1e3
    out = {"mean": float(t.mean()), "median": float(np.median(t)), "max": float(t.max()), "n": int(t.size),
           "prep_mean": float(p.mean()), "solve_mean": float(t.mean() - p.mean()),
           "flights": len(runs), "flight_means": [float(x.mean()) if x.size else float("nan") for x in per]}
    cpu = [(r.timing_ms.get("cpu_mean"), r.timing_ms.get("cpu_max"), x.size) for r, x in zip(runs, per)]
    if all(c[0] is not None for c in cpu):
        out["cpu_mean"] = float(sum(m * n for m, _, n in cpu) / max(1, sum(n for *_, n in cpu)))
        out["cpu_max"] = float(max(mx for _, mx, _ in cpu))
    return out


def fly(mission: Mission, models: dict, *, horizon: int = 20, noise_std: float = NOISE_STD, seed: int = 0,
        progress: bool = False, controllers: dict | None = None, plant: str = "builtin",
        timing_flights: int = 1, plant_args=None, on_flight=None) -> dict:
    """Run the mission with each model on a fresh built-in Heron (or the boat behind a ws:// plant
    address, which must be placed at the mission's start by the user); returns {name: MissionRun}.
    timing_flights > 1 (built-in plant only) flies it again that many times in all and pools the
    time per update of every flight into the first run's timing_ms. on_flight(name) after each model."""
    from ...control.mission_run import run_mission
    from ...models.boat import check_same_boat, model_boat
    from ...plant.base import plant_limits
    from ...plant.factory import make_plant
    from ...plant.frames import MissionFramePlant
    from ...plant.wrappers import disturbed_plant

    def builtin():
        return make_plant("builtin", plant_args, seed=seed, noise_std=noise_std, initial_eta=mission.start)

    def other():  # a plugin boat starts where its simulator puts it: fly the mission in its frame
        if plant.startswith("ws://"):
            return make_plant(plant, plant_args)
        return MissionFramePlant(disturbed_plant(plant, plant_args, seed=seed, noise_std=noise_std), mission.start)

    runs = {}
    for name, model in models.items():
        boat = builtin() if plant == "builtin" else other()
        try:
            check_same_boat(model_boat(model), plant_limits(boat), "the plant", name)  # before any solver build
        except ValueError:
            getattr(boat, "close", lambda: None)()
            raise
        ctrl = (controllers or {}).get(name) or controller_for(model, horizon)
        if controllers is not None:
            controllers[name] = ctrl
        try:
            runs[name] = run_mission(boat, ctrl, mission, progress=progress)
        finally:
            getattr(boat, "close", lambda: None)()
        if plant == "builtin" and timing_flights > 1:
            again = [run_mission(builtin(), ctrl, mission, record_predictions=False) for _ in range(timing_flights - 1)]
            runs[name].timing_ms = pooled_timing([runs[name], *again])
        if progress:
            r = runs[name]
            print(f"  {mission.name} / {name}: {r.status} at t = {r.t[-1]:.1f} s, "
                  f"{r.timing_ms.get('mean', float('nan')):.3f} ms per update", file=sys.stderr)
        if on_flight is not None:
            on_flight(name)
    return runs


# ------------------------------------------------------------------------------- one scenario

def run_scenario(mission: Mission, models: dict, out: Path, *, horizon: int = 20, noise_std: float = NOISE_STD,
                 seed: int = 0, gif: bool = False, progress: bool = False, controllers: dict | None = None,
                 plant: str = "builtin", timing_flights: int = 1, plant_args=None, hull=None,
                 on_flight=None) -> dict:
    """Fly, write per-model CSV logs, figures (and a GIF), return {"metrics": {...}, "figures": [...]}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = fly(mission, models, horizon=horizon, noise_std=noise_std, seed=seed, progress=progress,
               controllers=controllers, plant=plant, timing_flights=timing_flights, plant_args=plant_args,
               on_flight=on_flight)
    tag = mission.name
    metrics = {name: run_metrics(mission, run) for name, run in runs.items()}
    files = {}
    for name, run in runs.items():
        files[f"log_{name}"] = f"{tag}_{name}.csv"
        atomic_write_text(out / files[f"log_{name}"], run.to_csv())
    times = STAR_SNAPSHOTS if tag == "star" else S_SNAPSHOTS if tag == "s" else \
        tuple(np.round(np.linspace(0.0, max(r.t[-1] for r in runs.values()), 4), 1))
    figures = [plot_trajectories(mission, runs, out / f"{tag}_trajectories.png", hull=hull).name,
               plot_snapshots(mission, runs, times, out / f"{tag}_snapshots.png", hull=hull).name,
               plot_time_series(mission, runs, out / f"{tag}_velocities_thrusts.png").name]
    if gif:
        figures.append(animate(mission, runs, out / f"{tag}_animation.gif", hull=hull).name)
    atomic_write_json(out / f"{tag}_mission.json", mission.to_json())
    doc = {"mission": tag, "horizon": horizon, "noise_std": noise_std, "seed": seed,
           "timing_flights": timing_flights if plant == "builtin" else 1, "metrics": metrics,
           "figures": figures, "files": files}
    atomic_write_json(out / f"{tag}_metrics.json", doc)
    return doc


def summarize(docs: dict) -> dict:
    """The results.json "position" block from {map: run_scenario doc}."""
    out: dict = {}
    for tag, doc in docs.items():
        m = doc["metrics"]
        block = {"status": {k: v["status"] for k, v in m.items()},
                 "timing_ms": {k: {x: v["timing_ms"][x] for x in ("mean", "median", "max", "cpu_mean", "cpu_max",
                                                                  "flights", "flight_means") if x in v["timing_ms"]}
                               for k, v in m.items()},
                 "horizon": doc["horizon"]}
        block["completion_s"] = {k: v["completion_s"] for k, v in m.items()}
        block["saturation"] = {k: (v.get("saturation") or {}).get("share") for k, v in m.items()}
        if any("mean_dist" in v for v in m.values()):  # a path mission
            for key in ("mean_dist", "max_dist", "fit"):
                block[key] = {k: v.get(key) for k, v in m.items()}
        out[tag] = block
    return out


from .position_tables import format_tables  # noqa: E402,F401  (Tables 4.9-4.11; tests import it from here)


# ------------------------------------------------------------------------------- pipeline stage

def position_settings(ctx) -> dict:
    s = PositionSettings(gif=bool(ctx.options.get("gif", False)), seed=int(ctx.options.get("seed", 0)),
                         noise_std=float(ctx.options.get("noise_std", NOISE_STD)),
                         maps=tuple(ctx.options.get("missions") or PositionSettings.maps))
    from ... import __version__
    from ...control.options import PositionOcpOptions

    d = asdict(s)
    d["quick"] = bool(ctx.quick)
    if ctx.quick:
        d["timing_flights"] = 1  # the quick run checks the pipeline, its timing is not a result
    d["ocp"] = {k: v for k, v in asdict(PositionOcpOptions()).items() if k != "use_cython"}
    d["version"] = __version__
    d["plant"] = str(ctx.options.get("plant", "builtin"))
    d["plant_args"] = dict(ctx.options.get("plant_args") or {})
    d["speeds"] = dict(ctx.options.get("mission_speeds") or {})  # the study file's [missions.*]
    d["peers"] = peer_setting(ctx)  # plain acados timed beside ours on the star map (Table 4.10)
    d["ceilings"] = MAP_CEILINGS_VERSION
    d["feasible_maps"] = RULE if ctx.options.get("variants", True) else None  # position_variants.py
    return d


def _model_paths(ctx) -> tuple[dict, int, str]:
    """Model folders for the position runs, the horizon, and a note on what was used."""
    noisy = network_dirs(ctx, noisy=True)
    paths = identified_paths(ctx)
    hs = sorted({int(h) for hm in noisy.values() for h in hm})
    H = 20 if 20 in hs else (max(hs) if hs else None)
    note = f"noise-trained networks (sigma = {NOISE_STD}), H = 20 (thesis 4.6)"
    if H is None:
        return paths, 20, f"no noise-trained networks in the neural stage: {', '.join(map(label, paths))} only, H = 20"
    for m in in_study_order(noisy):
        if str(H) in noisy[m]:
            paths[m] = ctx.stage_dir("neural") / noisy[m][str(H)]
    if H != 20:
        note = (f"only H = {H} noise-trained networks exist (quick run): all models at H = {H}, "
                "not comparable with the thesis's H = 20")
    return paths, H, note


def mission_speed(mission: Mission, spec: dict | None, top_speed: float | None, heron: bool) -> tuple[float, str]:
    """(u_ref [m/s], how it was chosen): the study file's u_ref, or its u_ref_fraction of the boat's measured
    top speed; neither: the thesis's m/s on the Heron, the thesis's fraction of 2.74 m/s on another boat."""
    from ...config import HERON_TOP_SPEED

    spec = spec or {}
    if spec.get("u_ref"):
        return float(spec["u_ref"]), "study file"
    frac = spec.get("u_ref_fraction")
    how = "study file"
    if not frac:
        if heron:
            return float(mission.u_ref), "thesis 4.6"
        frac, how = mission.u_ref / HERON_TOP_SPEED, f"the thesis's {mission.u_ref:g} / {HERON_TOP_SPEED} m/s"
    if not top_speed:
        raise ValueError(f"mission '{mission.name}': its speed is a fraction of the boat's top speed, which was not "
                         "measured (a real boat, or no declared thrust limits); give [missions."
                         f"{mission.name}] u_ref in m/s in the study file")
    return float(frac * top_speed), f"{frac:.1%} of the measured top speed {top_speed:.2f} m/s ({how})"


def _run(ctx, folder: Path) -> dict:
    from dataclasses import replace

    from ...models.boat import model_boat

    s = position_settings(ctx)
    paths, H, note = _model_paths(ctx)
    _prebuild(ctx, s, paths, H)
    models = load_models(paths)
    boat = model_boat(next(iter(models.values()))) if models else None
    heron = boat is None or boat.is_heron
    top = (ctx.result("data").get("top_speed") or {}).get("top_speed")
    if top is None and boat is not None and boat.velocity_source == "data" and not s["plant"].startswith("ws://"):
        top = float(boat.nu_max[0])  # no thrust limits to go full ahead with: the fastest surge in the training data
    cap = study_capability(ctx, boat)
    docs, controllers, speeds, checks, skipped, flown = {}, {}, {}, {}, {}, {}
    # One bar over the stage's flights: in a log it prints its line a minute through solver builds too.
    bar = progress_bar(total=len(s["maps"]) * len(models), desc="position NMPC flights", unit="flight",
                       enabled=ctx.progress, leave=True)
    try:
        for tag in s["maps"]:
            mission = get_mission(tag)
            u_ref, how = mission_speed(mission, s["speeds"].get(tag), top, heron)
            if u_ref != mission.u_ref:
                mission = replace(mission, u_ref=u_ref)
            speeds[tag] = {"u_ref": u_ref, "chosen": how}
            mission, check = fit_to_boat(tag, mission, cap)
            if check is not None:
                checks[tag] = check.to_dict() | {"message": check.message(boat.name if boat else "the boat")}
                if not check.ok:  # one line saying why, instead of a "stuck" run
                    skipped[tag] = checks[tag]["message"]
                    bar.update(len(models))
                    continue
            flown[tag] = mission
            bar.set_postfix_str(tag)
            docs[tag] = run_scenario(mission, models, folder, horizon=H, noise_std=s["noise_std"],
                                     seed=s["seed"], gif=s["gif"], progress=ctx.progress, controllers=controllers,
                                     timing_flights=s["timing_flights"], plant=s["plant"], plant_args=s["plant_args"],
                                     hull=None if boat is None else boat.hull, on_flight=lambda name: bar.update(1))
        pos = summarize(docs)
        for tag, doc in docs.items():
            first = next(iter(doc["metrics"].values()), {})
            if first.get("weights"):
                pos[tag]["weights"] = first["weights"]  # the boat's, the same for every model
            if tag in checks:
                pos[tag]["turn_check"] = checks[tag]
        for tag, why in skipped.items():
            pos[tag] = {"skipped": why, "turn_check": checks[tag]}
        from .position_ceilings import map_ceilings, run_searches

        searches: list = []  # the path maps' open-loop searches, run side by side once every map has flown
        for tag in docs:
            bar.set_postfix_str(f"{tag}: open-loop ceiling")
            pos[tag]["ceilings"] = map_ceilings(flown[tag], docs[tag], folder, models, ctx, s, searches)
        from .position_variants import add_feasible_maps, fly_feasible_maps

        bar.set_postfix_str("feasible maps")
        feasible = (fly_feasible_maps(ctx, s, models, cap, boat, folder, H, controllers, run_scenario)
                    if s["feasible_maps"] else {})
        feasible_figures = add_feasible_maps(pos, feasible, folder, models, ctx, s, summarize, searches)
        bar.set_postfix_str("open-loop searches")
        run_searches(searches, workers=ctx.options.get("workers"), progress=ctx.progress, engine=ctx.engine)
        if s["peers"]["enabled"] and "star" in docs:
            bar.set_postfix_str("star: plain acados timed beside ours")
            _time_peers(pos["star"], models, H, get_star(s, top, heron), s, ctx.progress)
    finally:
        bar.close()
    return {"position": pos, "horizon": H, "note": note,
            "figures": {tag: d["figures"] for tag, d in docs.items()} | feasible_figures,
            "missions": {tag: f"{tag}_mission.json" for tag in docs}, "speeds": speeds,
            "boat": None if boat is None else boat.name, "boat_is_heron": heron,
            "boat_limits": None if boat is None else boat.describe(),
            "capability": None if cap is None else cap.to_dict()}


def _prebuild(ctx, s: dict, paths: dict, H: int) -> None:
    """The stage's solvers compiled ahead, two at a time (experiments/prebuild.py): ours, and the plain
    acados peers timed on the star (its weights compiled into them)."""
    from ..peers.timing import mission_weights
    from ..prebuild import POSITION, POSITION_PEER, prebuild

    entries = [{"model_dir": str(p), "horizon": H, "solver": POSITION} for p in paths.values()]
    if s["peers"]["enabled"] and "star" in s["maps"] and timed_on_plant(s["plant"], s["plant_args"]):
        w = [list(map(float, x)) for x in mission_weights(get_mission("star"))]
        entries += [{"model_dir": str(p), "horizon": H, "solver": POSITION_PEER, "weights": w}
                    for name, p in paths.items() if not is_reference(name)]
    prebuild(entries, workers=ctx.options.get("workers"), progress=ctx.progress, desc="position solver builds",
             engine=ctx.engine)


def get_star(s: dict, top, heron: bool) -> Mission:
    """The star map at the stage's speed."""
    from dataclasses import replace

    mission = get_mission("star")
    u_ref, _ = mission_speed(mission, s["speeds"].get("star"), top, heron)
    return mission if u_ref == mission.u_ref else replace(mission, u_ref=u_ref)


def _time_peers(star: dict, models: dict, H: int, mission: Mission, s: dict, progress: bool) -> None:
    """Ours and plain acados on the star map, noiseless, interleaved: star["timing_ms"][model]["peer"]."""
    from ...models.boat import model_boat
    from ..peers.timing import position_peer_skip, position_vs_plain

    for name in in_study_order(models):
        model = models[name]
        if name not in star["timing_ms"]:
            continue
        if is_reference(name):
            star["timing_ms"][name]["peer"] = {"skipped": "a reference model: not timed against plain acados"}
            continue
        if not timed_on_plant(s["plant"], s["plant_args"]) or not model_boat(model).is_heron:
            star["timing_ms"][name]["peer"] = {"skipped": "plain acados is timed on the built-in Heron only"}
            continue
        why = position_peer_skip(model, H)
        if why:  # before building our controller for it
            star["timing_ms"][name]["peer"] = {"skipped": why}
            continue
        if progress:
            print(f"position star H={H} {label(name)}: timing plain acados beside ours "
                  f"({s['peers']['updates']} updates each)", file=sys.stderr, flush=True)
        star["timing_ms"][name]["peer"] = position_vs_plain(model, controller_for(model, H), mission,
                                                            s["peers"]["updates"], s["seed"])


def _timing_flights(res: dict) -> int:
    """How many flights the stage's timing pooled (1 for results written before the option existed)."""
    t = [v for block in res["position"].values() if isinstance(block, dict)
         for v in block.get("timing_ms", {}).values()]
    return max([int(v.get("flights", 1)) for v in t] or [1])


def _publish(results: dict, res: dict) -> None:
    results["position"] = {**res["position"], "horizon": res["horizon"], "note": res["note"]}
    maps = {tag: b["ceilings"] for tag, b in res["position"].items() if isinstance(b, dict) and "ceilings" in b}
    if maps:
        results.setdefault("ceilings", {})["maps"] = maps


def _report(ctx, res: dict) -> str:
    from ..report.captions import figure_md

    folder = ctx.stage_dir("position").name
    speeds = res.get("speeds", {})
    speed = lambda tag, thesis_u: (f"{speeds[tag]['u_ref']:.2f} m/s ({speeds[tag]['chosen']})"  # noqa: E731
                                   if tag in speeds else f"{thesis_u} m/s")
    noise = position_settings(ctx)["noise_std"]
    thesis = (res.get("boat_is_heron", True) and noise == NOISE_STD
              and all(v["u_ref"] == get_mission(t).u_ref for t, v in speeds.items()))
    boat_line = [] if res.get("boat_is_heron", True) else [
        f"Boat: {res.get('boat_limits')}. Not the thesis's Heron: our numbers only.", ""]
    parts = ["## Position control (thesis 4.6, Tables 4.9-4.11, Figs. 4.24-4.32)", "",
             *boat_line,
             f"Models: {res['note']}. Velocity measurement noise sigma = {noise}. Star map: 10 waypoints of a "
             "regular pentagram, outer radius 15 m, centred at the start (our choice: the thesis gives no "
             f"coordinates), acceptance radius 4 m, u_ref = {speed('star', 1.5)}. S map: 10 m lead-in, two half "
             f"circles of radius 4 m, 10 m lead-out, u_ref = {speed('s', 2.5)}, 1 m look-ahead. Stage costs weigh "
             "Ts against the terminal cost (acados's time scaling with tf = H Ts). Time per update: the updates of "
             f"{_timing_flights(res)} flight(s) of each map and model pooled (the trajectories are the first's).", "",
             *fit_lines(res["position"]),
             format_tables({t: b for t, b in res["position"].items() if not (isinstance(b, dict) and "skipped" in b)},
                           thesis=thesis), *comparison_md(res["position"])]
    for tag, figs in res.get("figures", {}).items():
        for f in figs:
            if f.endswith(".png"):
                parts.append(figure_md(f"stages/{folder}/{f}"))
            else:
                parts.append(f"Animation: `stages/{folder}/{f}`\n")
    return "\n".join(parts)


def stages() -> list:
    from ..pipeline import Stage

    return [Stage("position", "Position NMPC on the star and S maps (Tables 4.9-4.11)", _run,
                  settings=position_settings, requires=(*identified_models(), "neural"), publish=_publish,
                  report=_report,
                  weight=100.0)]
