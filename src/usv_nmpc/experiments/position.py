"""Position-control experiments of thesis 4.6: the star and S maps, metrics, figures, the pipeline stage.

Scenario: each model (Fossen, MS-MLP, Seq2Seq) flies the mission on the built-in Heron with
velocity measurement noise sigma = 0.1 (4.6) and the noise-trained networks (4.5.3), H = 20.

Metrics:
- star map (Tables 4.9, 4.10): completion time = time at which the last waypoint's acceptance
  circle is entered (None if the mission ended otherwise, with its status); time per update
  (x0 incl. the Seq2Seq encoder pass + preparation + SQP_RTI solve), mean and max, wall clock
  (as the thesis) and CPU time (the machine may be shared; wall time then includes waiting).
- S map (Table 4.11): distance from the TRUE position at every update of the run to the closest
  point of the continuous track (exact for lines and arcs), mean and max; fit (eq. 4.8) of the
  stacked true (x, y) trajectory against those closest points:
      fit = 100 (1 - ||P - C||_F / ||C - mean_rows(C)||_F),
  P, C (N, 2) the positions and their closest track points, the mean taken per coordinate.
"""
from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..config import THESIS_S_MAP, THESIS_STAR_COMPLETION_S, THESIS_STAR_TIMING_MS, TS
from ..control.missions import Mission, PathMission, WaypointMission, get_mission
from ..utils.io import atomic_write_json, atomic_write_text

MODELS = ("fossen", "msmlp", "seq2seq")
LABELS = {"fossen": "Fossen", "msmlp": "MS-MLP", "seq2seq": "Seq2Seq"}
COLORS = {"fossen": "tab:blue", "msmlp": "tab:orange", "seq2seq": "tab:green"}
STAR_SNAPSHOTS = (0.0, 20.0, 35.0, 45.0)  # Figs. 4.24-4.25
S_SNAPSHOTS = (0.0, 5.0, 7.5, 12.5, 15.0, 20.0)  # Figs. 4.28-4.30
HULL_LENGTH = 1.3  # [m] Heron overall length (drawn outline)
HULL_BEAM = 0.98  # [m] Heron overall beam


@dataclass
class PositionSettings:
    """What determines the position experiments; defaults are the thesis's (4.6)."""

    horizon: int = 20  # H = 20 in all position experiments (4.6)
    noise_std: float = 0.1  # sigma of the velocity measurement noise (4.6)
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
    fit = 100.0 * (1.0 - np.linalg.norm(P - C) / den) if den > 0 else float("nan")
    return {"mean_dist": float(d.mean()), "max_dist": float(d.max()), "fit": float(fit)}


def run_metrics(mission: Mission, run) -> dict:
    out = {"status": run.status, "completion_s": run.completion_s, "message": run.message,
           "timing_ms": {k: [float(x) for x in v] if isinstance(v, list) else float(v)
                         for k, v in run.timing_ms.items()}, "failures": run.failures,
           "duration_s": float(run.t[-1] - run.t[0]) if len(run.t) else 0.0}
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
    from ..models.base import load_predictor

    return {name: load_predictor(p) for name, p in paths.items()}


def controller_for(model, horizon: int, options=None):
    from ..control.position_ocp import PositionController, PositionOcpOptions

    opts = options or PositionOcpOptions(horizon=horizon)
    if getattr(model, "trained_horizon", None) not in (None, horizon):
        raise ValueError(f"{model.name} was trained for H = {model.trained_horizon}; the position NMPC asks "
                         f"for H = {horizon}")
    return PositionController(model, opts)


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


def fly(mission: Mission, models: dict, *, horizon: int = 20, noise_std: float = 0.1, seed: int = 0,
        progress: bool = False, controllers: dict | None = None, plant: str = "builtin",
        timing_flights: int = 1) -> dict:
    """Run the mission with each model on a fresh built-in Heron (or the boat behind a ws:// plant
    address, which must be placed at the mission's start by the user); returns {name: MissionRun}.
    timing_flights > 1 (built-in plant only) flies it again that many times in all and pools the
    time per update of every flight into the first run's timing_ms."""
    from ..control.position_ocp import run_mission
    from ..plant.factory import make_plant

    def builtin():
        return make_plant("builtin", seed=seed, noise_std=noise_std, initial_eta=mission.start)

    runs = {}
    for name, model in models.items():
        ctrl = (controllers or {}).get(name) or controller_for(model, horizon)
        if controllers is not None:
            controllers[name] = ctrl
        boat = builtin() if plant == "builtin" else make_plant(plant)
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
    return runs


# ------------------------------------------------------------------------------- figures

def hull_outline(x: float, y: float, psi: float, length: float = HULL_LENGTH, beam: float = HULL_BEAM):
    """Polygons (world frame) of a catamaran: two pontoons with pointed bows and a deck between them."""
    hl, pw = length / 2, 0.24 * beam  # pontoon half length, pontoon width
    yc = beam / 2 - pw / 2  # pontoon centre lines
    pontoon = np.array([[-hl, -pw / 2], [0.62 * hl, -pw / 2], [hl, 0.0], [0.62 * hl, pw / 2], [-hl, pw / 2]])
    deck = np.array([[-0.45 * hl, -yc], [0.35 * hl, -yc], [0.35 * hl, yc], [-0.45 * hl, yc]])
    c, s = math.cos(psi), math.sin(psi)
    Rm = np.array([[c, -s], [s, c]])
    polys = [pontoon + [0, yc], pontoon - [0, yc], deck]
    return [p @ Rm.T + [x, y] for p in polys]


def _draw_vessel(ax, eta, color, zorder=5):
    from matplotlib.patches import Polygon

    for i, poly in enumerate(hull_outline(*eta)):
        ax.add_patch(Polygon(poly, closed=True, facecolor=color if i < 2 else "none", edgecolor="k",
                             alpha=0.85 if i < 2 else 1.0, lw=0.6, zorder=zorder))
    c, s = math.cos(eta[2]), math.sin(eta[2])
    ax.annotate("", xy=(eta[0] + 1.6 * c, eta[1] + 1.6 * s), xytext=(eta[0], eta[1]),
                arrowprops=dict(arrowstyle="->", color=color, lw=1.2), zorder=zorder + 1)


def _draw_map(ax, mission: Mission, active: int | None = None):
    from matplotlib.patches import Circle

    if isinstance(mission, WaypointMission):
        wp = np.asarray(mission.waypoints)
        loop = np.vstack([mission.start[:2], wp])
        ax.plot(loop[:, 0], loop[:, 1], ls=":", color="0.6", lw=0.8, zorder=1)
        ax.plot(wp[:, 0], wp[:, 1], "o", color="k", ms=4, zorder=2)
        for i, (x, y) in enumerate(wp):
            ax.annotate(str(i + 1), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
        if active is not None:
            ax.add_patch(Circle(wp[active], mission.acceptance_radius, fill=False, color="tab:green", lw=1.2,
                                zorder=2))
    else:
        pl = mission.track.polyline(0.05)
        ax.plot(pl[:, 0], pl[:, 1], "--", color="k", lw=1.0, zorder=1, label="track")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)


def _index_at(run, t: float) -> int:
    return int(min(np.searchsorted(run.t, t - 1e-9), len(run.t) - 1))


def plot_trajectories(mission: Mission, runs: dict, path: Path, title: str = "") -> Path:
    """Figs. 4.26 / 4.31: the closed-loop paths of every model on the map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    _draw_map(ax, mission)
    for name, run in runs.items():
        lab = f"{LABELS.get(name, name)} ({run.status}" + (f", {run.completion_s:.1f} s)" if run.completion_s else ")")
        ax.plot(run.true_eta[:, 0], run.true_eta[:, 1], color=COLORS.get(name), lw=1.4, label=lab, zorder=3)
    if isinstance(mission, WaypointMission):
        from matplotlib.patches import Circle

        for w in mission.waypoints:
            ax.add_patch(Circle(w, mission.acceptance_radius, fill=False, color="tab:green", lw=0.6, alpha=0.5))
    _draw_vessel(ax, mission.start, "0.7")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or f"{mission.name} map: closed-loop trajectories (true position)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_snapshots(mission: Mission, runs: dict, times, path: Path) -> Path:
    """Figs. 4.24-4.25 / 4.28-4.30: map, path so far, vessel outline and predicted horizon at given times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(times)
    cols = 2 if n <= 4 else 3
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.4 * rows), squeeze=False)
    for ax, t in zip(axes.ravel(), times):
        first = next(iter(runs.values()))
        k0 = _index_at(first, t)
        active = int(first.target[k0]) if isinstance(mission, WaypointMission) else None
        _draw_map(ax, mission, active)
        for name, run in runs.items():
            k = _index_at(run, t)
            col = COLORS.get(name)
            ax.plot(run.true_eta[:k + 1, 0], run.true_eta[:k + 1, 1], color=col, lw=1.2,
                    label=LABELS.get(name, name))
            if run.predictions is not None and k < len(run.predictions):
                pr = run.predictions[k]
                ax.plot(pr[:, 0], pr[:, 1], ":", color=col, lw=1.0)
            if isinstance(mission, PathMission) and k < len(run.ref):
                ax.plot(run.ref[k, 0], run.ref[k, 1], "x", color=col, ms=5)
            _draw_vessel(ax, run.true_eta[k], col)
        ax.set_title(f"t = {t:g} s")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes.ravel()[0].legend(loc="best", fontsize=7)
    fig.suptitle(f"{mission.name} map: snapshots (dotted: predicted horizon"
                 + (", green: acceptance circle)" if isinstance(mission, WaypointMission) else ", x: look-ahead)"))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_time_series(mission: Mission, runs: dict, path: Path) -> Path:
    """Figs. 4.27 / 4.32: true body velocities (with u_ref) and thrusts over time for every model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(5, 1, figsize=(8.5, 10), sharex=True)
    names = ("u [m/s]", "v [m/s]", "r [rad/s]", "F_left [N]", "F_right [N]")
    for name, run in runs.items():
        col = COLORS.get(name)
        for i in range(3):
            axes[i].plot(run.t, run.true_nu[:, i], color=col, lw=1.0, label=LABELS.get(name, name))
        for i in range(2):
            axes[3 + i].step(run.t, run.tau[:, i], where="post", color=col, lw=0.9)
    axes[0].axhline(mission.u_ref, color="k", ls="--", lw=0.8, label="u_ref")
    for ax, n in zip(axes, names):
        ax.set_ylabel(n)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{mission.name} map: velocities (true) and thruster inputs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def animate(mission: Mission, runs: dict, path: Path, every: int = 5, fps: int = 10) -> Path:
    """GIF of the runs (one frame every `every` updates) via matplotlib's PillowWriter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    t_end = max(r.t[-1] for r in runs.values())
    frames = np.arange(0.0, t_end + TS / 2, every * TS)
    lo, hi = mission.bounds()
    pad = 5.0

    def draw(t):
        ax.clear()
        first = next(iter(runs.values()))
        k0 = _index_at(first, t)
        _draw_map(ax, mission, int(first.target[k0]) if isinstance(mission, WaypointMission) else None)
        for name, run in runs.items():
            k = _index_at(run, t)
            ax.plot(run.true_eta[:k + 1, 0], run.true_eta[:k + 1, 1], color=COLORS.get(name), lw=1.2,
                    label=LABELS.get(name, name))
            if run.predictions is not None and k < len(run.predictions):
                ax.plot(run.predictions[k][:, 0], run.predictions[k][:, 1], ":", color=COLORS.get(name))
            _draw_vessel(ax, run.true_eta[k], COLORS.get(name))
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.legend(loc="upper right", fontsize=7)
        ax.set_title(f"{mission.name} map, t = {t:5.1f} s")

    anim = FuncAnimation(fig, draw, frames=frames)
    anim.save(str(path), writer=PillowWriter(fps=fps), dpi=70)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------- one scenario

def run_scenario(mission: Mission, models: dict, out: Path, *, horizon: int = 20, noise_std: float = 0.1,
                 seed: int = 0, gif: bool = False, progress: bool = False, controllers: dict | None = None,
                 plant: str = "builtin", timing_flights: int = 1) -> dict:
    """Fly, write per-model CSV logs, figures (and a GIF), return {"metrics": {...}, "figures": [...]}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = fly(mission, models, horizon=horizon, noise_std=noise_std, seed=seed, progress=progress,
               controllers=controllers, plant=plant, timing_flights=timing_flights)
    tag = mission.name
    metrics = {name: run_metrics(mission, run) for name, run in runs.items()}
    files = {}
    for name, run in runs.items():
        files[f"log_{name}"] = f"{tag}_{name}.csv"
        atomic_write_text(out / files[f"log_{name}"], run.to_csv())
    times = STAR_SNAPSHOTS if tag == "star" else S_SNAPSHOTS if tag == "s" else \
        tuple(np.round(np.linspace(0.0, max(r.t[-1] for r in runs.values()), 4), 1))
    figures = [plot_trajectories(mission, runs, out / f"{tag}_trajectories.png").name,
               plot_snapshots(mission, runs, times, out / f"{tag}_snapshots.png").name,
               plot_time_series(mission, runs, out / f"{tag}_velocities_thrusts.png").name]
    if gif:
        figures.append(animate(mission, runs, out / f"{tag}_animation.gif").name)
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
        if any("mean_dist" in v for v in m.values()):  # a path mission
            for key in ("mean_dist", "max_dist", "fit"):
                block[key] = {k: v.get(key) for k, v in m.items()}
        out[tag] = block
    return out


# ------------------------------------------------------------------------------- report

def _f(x, spec=".1f") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def format_tables(pos: dict) -> str:
    lines = []
    star = pos.get("star")
    if star:
        lines += ["Table 4.9 (star map): mission completion time [s].", "",
                  "| Model | ours | status | thesis |", "|---|---:|---|---:|"]
        for m in MODELS:
            if m in star["status"]:
                lines.append(f"| {LABELS[m]} | {_f(star['completion_s'].get(m))} | {star['status'][m]} | "
                             f"{THESIS_STAR_COMPLETION_S[m]} |")
        lines += ["", "Table 4.10 (star map): time per NMPC update [ms] (x0 incl. encoder pass + preparation + "
                  "SQP_RTI solve; wall clock, and CPU time of the update).", "",
                  "| Model | mean | median | max | CPU mean | CPU max | thesis mean | thesis max |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for m in MODELS:
            t = star["timing_ms"].get(m)
            if t:
                lines.append(f"| {LABELS[m]} | {_f(t['mean'], '.3f')} | {_f(t.get('median'), '.3f')} | "
                             f"{_f(t['max'], '.3f')} | "
                             f"{_f(t.get('cpu_mean'), '.3f')} | {_f(t.get('cpu_max'), '.3f')} | "
                             f"{THESIS_STAR_TIMING_MS[m][0]} | {THESIS_STAR_TIMING_MS[m][1]} |")
        lines.append("")
    s = pos.get("s")
    if s:
        lines += ["Table 4.11 (S map): distance of the true position to the closest track point and fit (eq. 4.8).",
                  "", "| Model | mean dist [m] | max dist [m] | fit [%] | status | thesis mean | thesis max | "
                  "thesis fit | time/update mean [ms] |", "|---|---:|---:|---:|---|---:|---:|---:|---:|"]
        for m in MODELS:
            if m in s["status"]:
                th = THESIS_S_MAP[m]
                lines.append(f"| {LABELS[m]} | {_f(s['mean_dist'][m], '.4f')} | {_f(s['max_dist'][m], '.4f')} | "
                             f"{_f(s['fit'][m], '.2f')} | {s['status'][m]} | {th['mean_dist']} | {th['max_dist']} | "
                             f"{th['fit']} | {_f(s['timing_ms'][m]['mean'], '.3f')} |")
        lines.append("")
    return "\n".join(lines)


# ------------------------------------------------------------------------------- pipeline stage

def position_settings(ctx) -> dict:
    s = PositionSettings(gif=bool(ctx.options.get("gif", False)), seed=int(ctx.options.get("seed", 0)))
    from .. import __version__
    from ..control.position_ocp import PositionOcpOptions

    d = asdict(s)
    d["quick"] = bool(ctx.quick)
    if ctx.quick:
        d["timing_flights"] = 1  # the quick run checks the pipeline, its timing is not a result
    d["ocp"] = {k: v for k, v in asdict(PositionOcpOptions()).items() if k != "use_cython"}
    d["version"] = __version__
    return d


def _model_paths(ctx) -> tuple[dict, int, str]:
    """Model folders for the position runs, the horizon, and a note on what was used."""
    neural = ctx.result("neural")
    noisy = neural.get("noisy_models", {})
    fossen = ctx.path("fossen", "model_dir")
    hs = sorted({int(h) for hm in noisy.values() for h in hm})
    H = 20 if 20 in hs else (max(hs) if hs else None)
    paths = {"fossen": fossen}
    note = "noise-trained networks (sigma = 0.1), H = 20 (thesis 4.6)"
    if H is None:
        return paths, 20, "no noise-trained networks in the neural stage: Fossen only, H = 20"
    for m in ("msmlp", "seq2seq"):
        if str(H) in noisy.get(m, {}):
            paths[m] = ctx.stage_dir("neural") / noisy[m][str(H)]
    if H != 20:
        note = (f"only H = {H} noise-trained networks exist (quick run): all three models at H = {H}, "
                "not comparable with the thesis's H = 20")
    return paths, H, note


def _run(ctx, folder: Path) -> dict:
    s = position_settings(ctx)
    paths, H, note = _model_paths(ctx)
    models = load_models(paths)
    docs, controllers = {}, {}
    for tag in s["maps"]:
        docs[tag] = run_scenario(get_mission(tag), models, folder, horizon=H, noise_std=s["noise_std"],
                                 seed=s["seed"], gif=s["gif"], progress=ctx.progress, controllers=controllers,
                                 timing_flights=s["timing_flights"])
    return {"position": summarize(docs), "horizon": H, "note": note,
            "figures": {tag: d["figures"] for tag, d in docs.items()},
            "missions": {tag: f"{tag}_mission.json" for tag in docs}}


def _timing_flights(res: dict) -> int:
    """How many flights the stage's timing pooled (1 for results written before the option existed)."""
    t = [v for block in res["position"].values() if isinstance(block, dict)
         for v in block.get("timing_ms", {}).values()]
    return max([int(v.get("flights", 1)) for v in t] or [1])


def _publish(results: dict, res: dict) -> None:
    results["position"] = {**res["position"], "horizon": res["horizon"], "note": res["note"]}


def _report(ctx, res: dict) -> str:
    from .captions import figure_md

    folder = ctx.stage_dir("position").name
    parts = ["## Position control (thesis 4.6, Tables 4.9-4.11, Figs. 4.24-4.32)", "",
             f"Models: {res['note']}. Velocity measurement noise sigma = 0.1. Star map: 10 waypoints of a "
             "regular pentagram, outer radius 15 m, centred at the start (our choice: the thesis gives no "
             "coordinates), acceptance radius 4 m, u_ref = 1.5 m/s. S map: 10 m lead-in, two half circles of "
             "radius 4 m, 10 m lead-out, u_ref = 2.5 m/s, 1 m look-ahead. Stage costs weigh Ts against the "
             "terminal cost (acados's time scaling with tf = H Ts). Time per update: the updates of "
             f"{_timing_flights(res)} flight(s) of each map and model pooled (the trajectories are the first's).", "",
             format_tables(res["position"])]
    for tag, figs in res.get("figures", {}).items():
        for f in figs:
            if f.endswith(".png"):
                parts.append(figure_md(f"stages/{folder}/{f}"))
            else:
                parts.append(f"Animation: `stages/{folder}/{f}`\n")
    return "\n".join(parts)


def stages() -> list:
    from .pipeline import Stage

    return [Stage("position", "Position NMPC on the star and S maps (Tables 4.9-4.11)", _run,
                  settings=position_settings, requires=("fossen", "neural"), publish=_publish, report=_report,
                  weight=100.0)]


# ------------------------------------------------------------------------------- CLI

def add_position_parser(sub) -> None:
    """`usv-nmpc control position ...` (registered by control/commands.py)."""
    p = sub.add_parser("position", help="position NMPC on a map (thesis 4.6): star, s, or a mission JSON file")
    p.add_argument("--map", default="star", help="'star', 's' or a mission JSON file (see control/missions.py)")
    from ..models import available_models

    p.add_argument("--model", default=None, choices=available_models(), action="append", dest="models",
                   help="model to fly; repeat to compare several on the same map (default fossen)")
    p.add_argument("--model-dir", type=Path, default=None,
                   help="a saved model folder, or a folder holding <model>/ or <model>_H<H>[_noisy]/ folders; "
                        "fossen without one uses the thesis's Table 4.2 parameters")
    p.add_argument("--horizon", type=int, default=20, help="prediction horizon H (default 20, thesis 4.6)")
    p.add_argument("--noise-std", type=float, default=0.1, help="velocity measurement noise sigma (default 0.1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plant", default="builtin", metavar="PLANT",
                   help="'builtin' (default) or ws://HOST:PORT for a boat behind rosbridge (Gazebo, a real Heron, "
                        "`usv-nmpc serve-sim`); the boat must start at the mission's start pose")
    p.add_argument("--gif", action="store_true", help="also write an animation (GIF)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=position_command)


def _find_model(name: str, model_dir: Path | None, H: int, noisy: bool):
    """--model-dir: a model folder, or a folder holding model folders (`usv-nmpc train` names
    <model>-H<H>[-noisy], the pipeline's neural stage <model>_H<H>[_noisy], the fossen stage fossen/).
    Without it, `control velocity`'s default (models/<model>-H<H>[-noisy]; fossen: Table 4.2)."""
    from ..control.commands import load_model

    if model_dir is None or (Path(model_dir) / "model.json").is_file():
        return load_model(name, H, model_dir, noisy=noisy)
    d = Path(model_dir)
    tags = ([f"-H{H}-noisy", f"_H{H}_noisy"] if noisy else []) + [f"-H{H}", f"_H{H}", ""]
    cands = [d / f"{name}{t}" for t in tags]
    for c in cands:
        if (c / "model.json").is_file():
            return load_model(name, H, c)
    if name == "fossen":
        return load_model(name, H, None)
    raise FileNotFoundError(f"{d}: no {name} model folder (looked for {[c.name for c in cands]})")


def position_command(args) -> int:
    mission = get_mission(args.map)
    names = list(dict.fromkeys(args.models or ["fossen"]))
    models = {}
    for n in names:
        models[n], source = _find_model(n, args.model_dir, args.horizon, noisy=args.noise_std > 0)
        print(f"{n}: {source}")
    doc = run_scenario(mission, models, args.out, horizon=args.horizon, noise_std=args.noise_std, seed=args.seed,
                       gif=args.gif, progress=not args.no_progress, plant=args.plant)
    for name, m in doc["metrics"].items():
        extra = (f", mean dist {m['mean_dist']:.3f} m, max {m['max_dist']:.3f} m, fit {m['fit']:.2f} %"
                 if "mean_dist" in m else "")
        comp = f" in {m['completion_s']:.1f} s" if m["completion_s"] is not None else f" ({m['message']})"
        print(f"{mission.name} / {name}: {m['status']}{comp}; time per update mean "
              f"{m['timing_ms']['mean']:.3f} ms, max {m['timing_ms']['max']:.3f} ms{extra}")
    print(f"wrote {Path(args.out) / (mission.name + '_metrics.json')} and figures {doc['figures']}")
    return 0 if all(m["status"] == "completed" for m in doc["metrics"].values()) else 3
