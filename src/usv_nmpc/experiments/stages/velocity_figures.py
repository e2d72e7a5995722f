"""Figures of the velocity experiments (thesis 4.5, Figs. 4.14-4.23); the runs are in velocity.py."""
from __future__ import annotations

from ...control.loop import ClosedLoopLog
from ...models.registry import color, label


def plot_velocity(logs: dict[str, ClosedLoopLog], title: str, noisy: bool = False) -> bytes:
    """Figs. 4.14-4.23 style: (u, v, r) vs the reference and the thrusts (F1, F2), models overlaid -> PNG."""
    import io

    from ..report.plotting import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), sharex=True)
    labels = ("u [m/s]", "v [m/s]", "r [rad/s]", "F1 (left) [N]", "F2 (right) [N]")
    first = next(iter(logs.values()))
    for j in range(3):
        axes[j].plot(first.t, first.ref[:, j], "k--", lw=1.5, label="reference")
    for k, (name, log) in enumerate(logs.items()):
        col = color(name, k)
        for j in range(3):
            if noisy:
                axes[j].plot(log.t, log.nu[:, j], color=col, lw=0.5, alpha=0.3)
            axes[j].plot(log.t, log.true_nu[:, j], color=col, lw=1.2,
                         label=label(name) + (" (true)" if noisy else ""))
        for j in range(2):
            axes[3 + j].step(log.t, log.tau[:, j], where="post", color=col, lw=1.0, label=label(name))
    for ax, lab in zip(axes, labels):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=4, fontsize=8)
    axes[3].legend(loc="upper right", ncol=3, fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title + ("  (faint: measured with noise)" if noisy else ""))
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()
