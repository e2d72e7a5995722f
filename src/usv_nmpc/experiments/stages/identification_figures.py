"""Figures of the identification study: RMSE growth and validation segments (Figs. 4.8-4.13),
sweep heatmaps (Figs. 4.5-4.7) and the latency plot. Labels and colours come from the registry."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from ...config import TS
from ...models.registry import color, label
from ..evaluation import HorizonEvaluation
from ..report.plotting import pyplot, save_figure
from ..study_models import identified_models, in_study_order, selected_architectures


def latency_order(mse: Mapping) -> list[str]:
    """Identified (non-network) models first, then the networks, as in the latency table."""
    ident = set(identified_models())
    names = in_study_order(mse)
    return [n for n in names if n in ident] + [n for n in names if n not in ident]


STATE_LABELS = ("surge u [m/s]", "sway v [m/s]", "yaw rate r [rad/s]")


def _rmse_axes(fig, axes, H: int) -> None:
    """Titles, labels and limits of the three RMSE-growth panels, and the legend below them."""
    for i, ax in enumerate(axes):
        ax.set_title(STATE_LABELS[i].split(" [")[0])
        ax.set_xlabel("prediction time ahead [s]")
        ax.set_ylabel("RMSE " + STATE_LABELS[i].split(" ", 1)[1])
        ax.set_xlim(0, H * TS * 1.02)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 3), fontsize=9, frameon=False)


def plot_rmse_growth(ev: HorizonEvaluation, path, title: str | None = None) -> Path:
    """Figs. 4.8/4.10/4.12: RMSE of u, v, r against the step ahead j = 1..H, one line per model."""
    plt = pyplot()
    H = ev.horizon
    steps = np.arange(1, H + 1)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.0), constrained_layout=True)
    for i, ax in enumerate(axes):
        for k, (name, r) in enumerate(ev.rmse_per_step.items()):
            variant = " " in name  # e.g. "msmlp (noise-trained)": same colour, dashed
            ax.plot(steps * TS, r[:, i], marker="o", ms=3, lw=1.6, color=color(name, k + 3),
                    ls="--" if variant else "-", mfc="white" if variant else None,
                    label=f"{label(name)} (MSE {ev.mse[name]:.2e})" if i == 0 else None)
    _rmse_axes(fig, axes, H)
    fig.suptitle(title or f"Horizon-wise RMSE growth on the validation set, H = {H} ({H * TS:.1f} s), "
                 f"{ev.n_windows} windows")
    return save_figure(fig, path, dpi=120)


def plot_rmse_spread(detail: dict, path, n_seeds: int) -> Path:
    """Figs. 4.8/4.10/4.12 over seeds: mean RMSE of u, v, r against the step ahead, band mean ± std.
    detail: an evaluation's to_dict() merged over the seeds (seeds.merge_results)."""
    plt = pyplot()
    H = int(detail["horizon"])
    t = np.arange(1, H + 1) * TS
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.0), constrained_layout=True)
    for i, (ax, state) in enumerate(zip(axes, ("u", "v", "r"))):
        for k, name in enumerate(in_study_order(detail["rmse_per_step"])):
            r = detail["rmse_per_step"][name][state]
            mean = np.array([float(v) for v in r])
            std = np.array([getattr(v, "std", 0.0) for v in r])
            c = color(name, k + 3)
            mse = detail["mse"][name]
            ax.plot(t, mean, marker="o", ms=3, lw=1.6, color=c,
                    label=f"{label(name)} (MSE {mse:.2e})" if i == 0 else None)
            ax.fill_between(t, np.maximum(mean - std, 0), mean + std, color=c, alpha=0.2, lw=0)
    _rmse_axes(fig, axes, H)
    fig.suptitle(f"Horizon-wise RMSE growth on the validation set, H = {H} ({H * TS:.1f} s): mean over "
                 f"{n_seeds} seeds, band ± 1 std")
    return save_figure(fig, path, dpi=120)


def segment_anchors(ev: HorizonEvaluation, seed: int = 0, duration: float = 15.0,
                    spacing: int | None = None) -> tuple[int, int, np.ndarray]:
    """A seeded random stretch of the validation record and the anchors predicted from in it.

    Returns (first row, last row, window indices). Anchors are every `spacing` rows (default
    max(H, 10): back-to-back predictions for long horizons, one per second for short ones).
    """
    H = ev.horizon
    anchors = ev.windows.anchor
    n = max(int(round(duration / TS)), H + 1)
    spacing = int(spacing or max(H, 10))
    last_start = int(anchors[-1]) - (n - H)  # the stretch's last prediction must end inside it
    lo = int(anchors[0])
    rng = np.random.default_rng(seed)
    start = int(rng.integers(lo, max(lo, last_start) + 1))
    ks = np.arange(start, min(start + n - H, int(anchors[-1])) + 1, spacing)
    idx = np.searchsorted(anchors, ks)
    idx = idx[(idx < len(anchors)) & (anchors[np.minimum(idx, len(anchors) - 1)] == ks)]
    return start, start + n, idx


def plot_example_segment(ev: HorizonEvaluation, val, path, *, seed: int = 0, duration: float = 15.0,
                         spacing: int | None = None, title: str | None = None) -> Path:
    """Figs. 4.9/4.11/4.13: measured u, v, r over a random validation stretch and the models'
    H-step predictions from several anchors (each drawn from the measured nu_k at its anchor)."""
    plt = pyplot()
    start, stop, idx = segment_anchors(ev, seed, duration, spacing)
    stop = min(stop, len(val.nu))
    t = np.asarray(val.t, float)
    H = ev.horizon
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True, constrained_layout=True)
    for i, ax in enumerate(axes):
        ax.plot(t[start:stop], val.nu[start:stop, i], color="black", lw=2.2, alpha=0.75,
                label="measured" if i == 0 else None)
        for k, (name, p) in enumerate(ev.predictions.items()):
            c = color(name, k + 3)
            for j, w in enumerate(idx):
                a = int(ev.windows.anchor[w])
                tt = t[a:a + H + 1]
                yy = np.concatenate([[val.nu[a, i]], p[w, :, i]])
                ax.plot(tt, yy, color=c, lw=1.4, label=label(name) if (i == 0 and j == 0) else None)
        for w in idx:
            a = int(ev.windows.anchor[w])
            ax.plot(t[a], val.nu[a, i], "o", ms=3.5, color="black", zorder=5)
        ax.set_ylabel(STATE_LABELS[i])
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or f"Validation segment: measured vs {H}-step predictions (H = {H}, {H * TS:.1f} s) "
                 f"from the marked anchors")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9, frameon=False)
    return save_figure(fig, path, dpi=120)


def horizon_figures(ev: HorizonEvaluation, val, out_dir, *, seed: int = 0, prefix: str = "") -> list[Path]:
    out_dir = Path(out_dir)
    return [plot_rmse_growth(ev, out_dir / f"{prefix}rmse_growth_H{ev.horizon}.png"),
            plot_example_segment(ev, val, out_dir / f"{prefix}segment_H{ev.horizon}.png", seed=seed)]


def plot_sweep_heatmap(sweep: dict, horizon: int, path, selected: Mapping[str, dict] | None = None) -> Path:
    """One figure per horizon: a heatmap per model (rows layers, columns widths), log colour
    scale shared by the panels, value in each cell, the selected architecture outlined."""
    plt = pyplot()
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle

    selected = selected_architectures() if selected is None else selected
    H = str(int(horizon))
    widths, layers, models = sweep["widths"], sweep["layers"], sweep["models"]
    grids = {m: np.asarray(sweep["mse"][m][H], float) for m in models}
    vals = np.concatenate([g[np.isfinite(g) & (g > 0)] for g in grids.values()])
    lo, hi = (vals.min(), vals.max()) if vals.size else (1e-4, 1e-2)
    if hi <= lo:
        lo, hi = lo / 1.5, hi * 1.5
    norm = LogNorm(vmin=lo, vmax=hi)
    fig, axes = plt.subplots(1, len(models), figsize=(1.2 + 1.5 * len(widths) * len(models), 1.6 + 0.9 * len(layers)),
                             constrained_layout=True, squeeze=False)
    im = None
    for ax, m in zip(axes[0], models):
        g = np.ma.masked_invalid(grids[m])
        im = ax.imshow(g, norm=norm, cmap="viridis_r", aspect="auto", origin="lower")
        for i in range(len(layers)):
            for j in range(len(widths)):
                v, raw = grids[m][i, j], sweep["mse"][m][H][i][j]
                txt = "failed" if not np.isfinite(v) else f"{raw:.2e}".replace(" ± ", "\n± ")  # seeds.MeanStd
                dark = np.isfinite(v) and v > 0 and norm(v) > 0.55
                ax.text(j, i, txt, ha="center", va="center", fontsize=9 if "±" not in txt else 8,
                        color="white" if dark else "black")
        sel = selected.get(m)
        note = ""
        if sel and sel["layers"] in layers and sel["width"] in widths:
            i, j = layers.index(sel["layers"]), widths.index(sel["width"])
            ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=3))
        elif sel:
            note = f"\n(selected {sel['layers']}x{sel['width']} not in this grid)"
        ax.set_xticks(range(len(widths)), [str(w) for w in widths])
        ax.set_yticks(range(len(layers)), [str(n) for n in layers])
        ax.set_xlabel("hidden width")
        ax.set_ylabel("layers")
        ep = sweep.get("epochs", {}).get(m)
        ax.set_title(f"{label(m)}" + (f" ({ep} epoch{'s' if ep != 1 else ''})" if ep else "") + note)
    cb = fig.colorbar(im, ax=axes[0].tolist(), shrink=0.9)
    cb.set_label("validation MSE (physical units)")
    n = max((getattr(v, "n", 1) for m in models for row in sweep["mse"][m][H] for v in row), default=1)
    fig.suptitle(f"Validation MSE, H = {H} ({int(H) * TS:.1f} s); red box: selected architecture"
                 + (f"; cells: mean ± std over {n} seeds" if n > 1 else ""))
    return save_figure(fig, path, dpi=120)


def plot_latency(study: dict, path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
    x = study["latencies_ms"]
    for k, name in enumerate(latency_order(study["mse"])):
        y = study["mse"][name]
        spread = [getattr(v, "std", 0.0) for v in y]  # over seeds (seeds.MeanStd), else 0
        if any(spread):
            ax.errorbar(x, y, yerr=spread, marker="o", lw=1.8, capsize=3, color=color(name, k + 3),
                        label=f"{label(name)} (mean ± std, {max(getattr(v, 'n', 1) for v in y)} seeds)")
        else:
            ax.plot(x, y, marker="o", lw=1.8, color=color(name, k + 3), label=label(name))
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.axvline(50.0, color="gray", ls="--", lw=1)  # the built-in plant's default latency (heron.md)
    ax.text(50.0, 0.98, " default plant", transform=ax.get_xaxis_transform(), va="top", fontsize=8, color="gray")
    ax.set_xlabel("actuation latency of the plant [ms]")
    ax.set_ylabel(f"validation MSE, H = {study['horizon']}")
    ax.set_title("Prediction error against actuation latency")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    return save_figure(fig, path, dpi=120)
