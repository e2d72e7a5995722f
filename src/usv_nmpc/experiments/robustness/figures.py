"""Figures of the robustness study: each metric against each axis (others at the default) with seed
bands, and a "who wins" map over noise x latency; the thesis's point is marked in both."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...models.registry import color, label
from ..report.plotting import pyplot, save_figure
from .grid import AXES, AXIS_TITLES
from .stats import CONFIDENCE, METRICS, axis_points, cell, lead


def plot_axes(table: dict, path: Path) -> Path:
    """Rows: metrics; columns: axes. Each model's mean over seeds with a +-1 std band."""
    plt = pyplot()
    metrics, d = table["metrics"], table["default_point"]
    is_thesis = d == table.get("thesis_point")
    fig, axes = plt.subplots(len(metrics), len(AXES), figsize=(4.2 * len(AXES), 3.0 * len(metrics)), squeeze=False)
    for i, metric in enumerate(metrics):
        what, unit, _ = METRICS[metric]
        for j, axis in enumerate(AXES):
            ax = axes[i][j]
            pts = axis_points(table, axis)
            x = np.array([p[axis] for p in pts], float)
            for k, m in enumerate(table["models"]):
                cs = [cell(table, p, m, metric) for p in pts]
                mean = np.array([np.nan if not c or c["mean"] is None else c["mean"] for c in cs])
                std = np.array([0.0 if not c or c["std"] is None else c["std"] for c in cs])
                col = color(m, k)
                ax.plot(x, mean, "o-", color=col, label=label(m), lw=1.5, ms=4)
                ax.fill_between(x, mean - std, mean + std, color=col, alpha=0.18, lw=0)
            ax.axvline(d[axis], color="0.4", ls=":", lw=1)
            if i == 0:
                ax.set_title(AXIS_TITLES[axis], fontsize=10)
            if i == len(metrics) - 1:
                where = "default point" + (" = thesis" if is_thesis else "")
                ax.set_xlabel(AXIS_TITLES[axis] + f"  (dotted: {where})", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"{what} [{unit}]", fontsize=9)
            if len(x) < 2:
                ax.text(0.5, 0.5, "one value only", transform=ax.transAxes, ha="center", color="0.5")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="best")
    n = len(table["seeds"])
    fig.suptitle(f"Closed loop against each axis, others at the {'thesis' if is_thesis else 'default'} point "
                 f"(mean ± std over {n} seed"
                 f"{'s' if n > 1 else ''}, H = {table['horizon']})", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_who_wins(table: dict, path: Path) -> Path:
    """One panel per metric: the best model at each (noise, latency) cell with the current at its default."""
    plt = pyplot()
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Rectangle

    d, metrics = table["default_point"], table["metrics"]
    sig = sorted({p["noise_std"] for p in table["points"]})
    lat = sorted({p["latency_ms"] for p in table["points"]})
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.8 * len(metrics) + 0.5, 3.4), squeeze=False)
    for a, metric in zip(axes[0], metrics):
        img = np.ones((len(lat), len(sig), 3)) * 0.92
        for i, L in enumerate(lat):
            for j, s in enumerate(sig):
                p = {"noise_std": s, "latency_ms": L, "current": d["current"]}
                ld = lead(table, p, metric) if p in table["points"] else None
                if ld is None:
                    a.text(j, i, "not run", ha="center", va="center", fontsize=7, color="0.55")
                    continue
                w, second, clear = ld
                rgb = np.array(to_rgb(color(w, table["models"].index(w))))
                # a lead inside the seed spread is a tie: paler, both names
                img[i, j] = rgb if clear else 0.45 * rgb + 0.55
                text = label(w) if clear else f"{label(w)}\n~ {label(second)}"
                a.text(j, i, text, ha="center", va="center", fontsize=7, color="white" if clear else "0.15",
                       weight="bold" if clear else "normal")
        a.imshow(img, origin="lower", aspect="auto")
        t = table.get("thesis_point")
        if t and t["current"] == d["current"] and t["noise_std"] in sig and t["latency_ms"] in lat:
            j, i = sig.index(t["noise_std"]), lat.index(t["latency_ms"])
            a.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="black", lw=2.5))
        a.set_xticks(range(len(sig)), [f"{s:g}" for s in sig])
        a.set_yticks(range(len(lat)), [f"{L:g}" for L in lat])
        a.set_xlabel("measurement noise sigma")
        a.set_ylabel("latency [ms]")
        a.set_title(f"best {METRICS[metric][0]}", fontsize=9)
    coarse = "" if table.get("full_grid") else \
        "\ncoarse grid: the default point's cross only (--full-grid fills the map)"
    fig.suptitle(f"Who wins (current {d['current']:g} m/s; black box: the thesis's point; pale, two names: no clear "
                 f"lead, paired seeds at {CONFIDENCE:.0%})" + coarse, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def draw_figures(table: dict, folder: Path) -> list[str]:
    if not table["metrics"]:
        return []
    folder = Path(folder)
    return [plot_axes(table, folder / "robustness_axes.png").name,
            plot_who_wins(table, folder / "robustness_who_wins.png").name]
