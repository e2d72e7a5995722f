"""Figure captions for the study report: what each figure shows and what to look at.

One table, keyed by the figure's file name, so every report section captions its figures the
same way (`figure_md`).
"""
from __future__ import annotations

import re

_H = r"_H(?P<H>\d+)"
CAPTIONS: list[tuple[str, str]] = [
    (r"(?P<rec>train|val)_snapshot\.png",
     "Excitation record ({rec}) like thesis Figs. 4.3/4.4: thrusts and (u, v, r) over its first two minutes. "
     "Look for the mix of sinusoids, chirps, constant-thrust steps and breaks, and velocities reaching "
     "the dashed Table 4.4 limits."),
    (rf"noisy_rmse_growth{_H}\.png",
     "Horizon-wise RMSE per state of the noise-trained networks at H = {H}, on clean validation data. "
     "Compare with the clean-trained curves: the gap is what training on noisy measurements costs."),
    (rf"rmse_growth{_H}\.png",
     "Horizon-wise RMSE per state at H = {H} (thesis Figs. 4.8/4.10/4.12). Lower and flatter is better: "
     "a steep curve is a model whose error accumulates over the horizon."),
    (rf"segment{_H}\.png",
     "Validation segment at H = {H} (thesis Figs. 4.9/4.11/4.13): each coloured stretch is one {H}-step "
     "prediction started at a black anchor. Look at where a model peels away from the measured line, "
     "mostly in the yaw rate after thrust changes."),
    (rf"sweep{_H}\.png",
     "Validation MSE over hidden width x layers at H = {H} (thesis Figs. 4.5-4.7), one panel per network; the "
     "red box is the selected architecture. Read across a row for width, down a column for depth."),
    (r"latency\.png",
     "Validation MSE against the plant's actuation latency, each point with its own data and training. "
     "Where the physics model's line rises above the networks' is where history inputs pay off."),
    (rf"fig_(?P<task>[a-z-]+){_H}\.png",
     "Velocity NMPC, {task} task, H = {H} (thesis Figs. 4.14-4.23): every model on one figure. The "
     "commanded velocity should sit on the dashed reference and the others stay near 0; the thrust panels "
     "show how hard and how smoothly each controller works."),
    (r"(?P<map>star|s)_trajectories\.png",
     "Closed-loop paths of every model on the {map} map (thesis Figs. 4.26/4.31). Look at how tightly "
     "each follows the track in the turns."),
    (r"(?P<map>star|s)_snapshots\.png",
     "Snapshots of the {map} mission at the thesis's times (Figs. 4.24/4.25, 4.28-4.30): hull outline and "
     "heading, the active target and its acceptance circle."),
    (r"(?P<map>star|s)_velocities_thrusts\.png",
     "Body velocities and thrusts over the {map} mission (thesis Figs. 4.27/4.32): oscillating thrusts "
     "mark a controller fighting its model."),
]


def caption(filename: str) -> str:
    name = filename.rsplit("/", 1)[-1]
    for pattern, text in CAPTIONS:
        m = re.fullmatch(pattern, name)
        if m:
            return text.format(**m.groupdict())
    return ""


def figure_md(path: str, filename: str | None = None) -> str:
    """Markdown for one figure with its caption below it."""
    name = (filename or path).rsplit("/", 1)[-1]
    text = caption(name)
    return f"![{name}]({path})\n\n*{text}*\n" if text else f"![{name}]({path})\n"
