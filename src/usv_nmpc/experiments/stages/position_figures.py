"""Figures of the position experiments (thesis Figs. 4.24-4.32): trajectories, snapshots with the
vessel outline and predicted horizon, velocity and thrust time series, and an optional GIF."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...config import TS
from ...control.missions import Mission, PathMission, WaypointMission
from ...models.registry import color, label
from ..report.plotting import pyplot, save_figure

HULL_LENGTH = 1.3  # [m] Heron overall length (drawn outline)
HULL_BEAM = 0.98  # [m] Heron overall beam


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


def _draw_vessel(ax, eta, color, zorder=5, hull=None):
    """hull: (length, beam) [m] of the boat (its PlantLimits), None: the Heron's."""
    from matplotlib.patches import Polygon

    length, beam = hull or (HULL_LENGTH, HULL_BEAM)
    for i, poly in enumerate(hull_outline(*eta, length=length, beam=beam)):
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


def plot_trajectories(mission: Mission, runs: dict, path: Path, title: str = "", hull=None) -> Path:
    """Figs. 4.26 / 4.31: the closed-loop paths of every model on the map."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    _draw_map(ax, mission)
    for name, run in runs.items():
        lab = f"{label(name)} ({run.status}" + (f", {run.completion_s:.1f} s)" if run.completion_s else ")")
        ax.plot(run.true_eta[:, 0], run.true_eta[:, 1], color=color(name), lw=1.4, label=lab, zorder=3)
    if isinstance(mission, WaypointMission):
        from matplotlib.patches import Circle

        for w in mission.waypoints:
            ax.add_patch(Circle(w, mission.acceptance_radius, fill=False, color="tab:green", lw=0.6, alpha=0.5))
    _draw_vessel(ax, mission.start, "0.7", hull=hull)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or f"{mission.name} map: closed-loop trajectories (true position)")
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def plot_snapshots(mission: Mission, runs: dict, times, path: Path, hull=None) -> Path:
    """Figs. 4.24-4.25 / 4.28-4.30: map, path so far, vessel outline and predicted horizon at given times."""
    plt = pyplot()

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
            col = color(name)
            ax.plot(run.true_eta[:k + 1, 0], run.true_eta[:k + 1, 1], color=col, lw=1.2,
                    label=label(name))
            if run.predictions is not None and k < len(run.predictions):
                pr = run.predictions[k]
                ax.plot(pr[:, 0], pr[:, 1], ":", color=col, lw=1.0)
            if isinstance(mission, PathMission) and k < len(run.ref):
                ax.plot(run.ref[k, 0], run.ref[k, 1], "x", color=col, ms=5)
            _draw_vessel(ax, run.true_eta[k], col, hull=hull)
        ax.set_title(f"t = {t:g} s")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes.ravel()[0].legend(loc="best", fontsize=7)
    fig.suptitle(f"{mission.name} map: snapshots (dotted: predicted horizon"
                 + (", green: acceptance circle)" if isinstance(mission, WaypointMission) else ", x: look-ahead)"))
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def plot_time_series(mission: Mission, runs: dict, path: Path) -> Path:
    """Figs. 4.27 / 4.32: true body velocities (with u_ref) and thrusts over time for every model."""
    plt = pyplot()

    fig, axes = plt.subplots(5, 1, figsize=(8.5, 10), sharex=True)
    names = ("u [m/s]", "v [m/s]", "r [rad/s]", "F_left [N]", "F_right [N]")
    for name, run in runs.items():
        col = color(name)
        for i in range(3):
            axes[i].plot(run.t, run.true_nu[:, i], color=col, lw=1.0, label=label(name))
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
    return save_figure(fig, path, dpi=110)


def animate(mission: Mission, runs: dict, path: Path, every: int = 5, fps: int = 10, hull=None) -> Path:
    """GIF of the runs (one frame every `every` updates) via matplotlib's PillowWriter."""
    plt = pyplot()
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
            ax.plot(run.true_eta[:k + 1, 0], run.true_eta[:k + 1, 1], color=color(name), lw=1.2,
                    label=label(name))
            if run.predictions is not None and k < len(run.predictions):
                ax.plot(run.predictions[k][:, 0], run.predictions[k][:, 1], ":", color=color(name))
            _draw_vessel(ax, run.true_eta[k], color(name), hull=hull)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.legend(loc="upper right", fontsize=7)
        ax.set_title(f"{mission.name} map, t = {t:5.1f} s")

    anim = FuncAnimation(fig, draw, frames=frames)
    anim.save(str(path), writer=PillowWriter(fps=fps), dpi=70)
    plt.close(fig)
    return path
