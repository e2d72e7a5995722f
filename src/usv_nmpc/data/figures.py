"""Dataset snapshot figures in the style of thesis Figs. 4.3 / 4.4: thrusts above, velocities below."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import NU_MAX, NU_MIN, THRUST_MAX, THRUST_MIN
from ..utils.io import atomic_write_bytes
from .dataset import Dataset


def _limits(ds: Dataset):
    """(thrust lines, (nu_min, nu_max) or None, legend text): the boat's limits from the sidecar, else the Heron's."""
    raw = ds.meta.get("plant_limits", "heron") if isinstance(ds.meta, dict) else "heron"
    if raw == "heron":
        return (THRUST_MIN, THRUST_MAX), (NU_MIN, NU_MAX), "Tab. 4.1, 4.4"
    if raw is None:
        return (), None, "none declared"
    from ..plant.base import PlantLimits

    from ..plant.heron import HERON_LIMITS

    lim = PlantLimits.from_dict(raw)
    if lim == HERON_LIMITS:
        return (THRUST_MIN, THRUST_MAX), (NU_MIN, NU_MAX), "Tab. 4.1, 4.4"
    lines = sorted({*lim.F_left, *lim.F_right})
    return tuple(lines), ((lim.nu_min, lim.nu_max) if lim.has_velocity_ranges else None), lim.name


def plot_dataset(ds: Dataset, path: str | Path, t0: float | None = None, t1: float | None = None,
                 title: str | None = None) -> Path:
    """Save a PNG of F_left/F_right, u, v, r over [t0, t1] (default: the whole record).

    Thrusts are drawn as steps (held over each sample period); dashed lines mark the Table 4.1
    thrust range and the Table 4.4 velocity limits.
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(ds.t, float)
    lo = t[0] if t0 is None else float(t0)
    hi = t[-1] if t1 is None else float(t1)
    if hi <= lo:
        raise ValueError(f"plot window must have t1 > t0, got t0={lo}, t1={hi}")
    sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    if sel.sum() < 2:
        raise ValueError(f"plot window [{lo}, {hi}] s holds fewer than 2 samples of the dataset "
                         f"(t = {t[0]:.1f} ... {t[-1]:.1f} s)")
    ts, tau, nu = t[sel], ds.tau[sel], ds.nu[sel]
    thrust_lim, nu_lim, whose = _limits(ds)

    fig, axes = plt.subplots(4, 1, figsize=(10, 8.5), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.step(ts, tau[:, 0], where="post", color="tab:blue", lw=1.2, label="$F_1$ (left)")
    ax.step(ts, tau[:, 1], where="post", color="tab:orange", lw=1.2, label="$F_2$ (right)")
    for k, lim in enumerate(thrust_lim):
        ax.axhline(lim, color="0.6", ls="--", lw=0.8, label=f"limits ({whose})" if k == 0 else None)
    ax.set_ylabel("thrust [N]")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, 1.22), ncol=3, fontsize=9, frameon=False)
    specs = [("u", "surge $u$ [m/s]", "tab:green"), ("v", "sway $v$ [m/s]", "tab:purple"),
             ("r", "yaw rate $r$ [rad/s]", "tab:red")]
    for i, (name, label, color) in enumerate(specs):
        ax = axes[i + 1]
        ax.plot(ts, nu[:, i], color=color, lw=1.2)
        for lim in (nu_lim[0][i], nu_lim[1][i]) if nu_lim is not None else ():
            ax.axhline(lim, color="0.6", ls="--", lw=0.8)
        ax.set_ylabel(label)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(ts[0], ts[-1])
    if title is None:
        seed = ds.meta.get("seed") if isinstance(ds.meta, dict) else None
        title = f"dataset snapshot, t = {ts[0]:.1f} to {ts[-1]:.1f} s" + (f" (seed {seed})" if seed is not None else "")
    fig.suptitle(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


__all__ = ["plot_dataset"]
