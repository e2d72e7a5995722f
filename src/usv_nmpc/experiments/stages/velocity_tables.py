"""Tables 4.6-4.8 of the velocity experiments (markdown), ours beside the thesis's; the runs are in velocity.py."""
from __future__ import annotations

import numpy as np

from ...config import NOISE_STD, THESIS_NOISY_FIT, THESIS_VEL_TIMING_MS
from ...models.metrics import format_fit
from ...models.registry import label
from ..peers.timing import ratio_cell, ratio_note
from ..study_models import in_study_order


def _result_models(result: dict) -> list[str]:
    seen = {n for h in result.get("timing_ms", {}).values() for n in h}
    seen |= {n for t in result.get("fit", {}).values() for h in t.values() for n in h}
    seen |= {n for t in result.get("noisy_fit", {}).values() for n in t}
    return in_study_order(seen)


def _f(x, fmt="{:.3f}"):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else fmt.format(x)


def format_velocity_tables(result: dict) -> str:
    """Markdown Tables 4.6-4.8, ours beside the thesis's (thesis columns only on the thesis's Heron)."""
    names = _result_models(result)
    heron = result.get("boat_is_heron", True)
    lines = [] if heron else [
        f"Boat: {result.get('boat_limits', result.get('boat'))}. Not the thesis's Heron: our numbers only; the "
        f"task references are the thesis's scaled to this boat's velocity ranges by (u, v, r) x "
        f"{[round(k, 3) for k in result.get('reference_scale', [1, 1, 1])]}.", ""]
    lines += ["**Table 4.6** NMPC time per update [ms], noiseless yaw-rate tracking: ours (preparation + solve)"
              + (" vs thesis mean / max" if heron else "") + ", and ours against plain acados timed in the same "
              "run.", "",
              "| model | H | ours mean | ours median | ours max | ours CPU mean | ours CPU median | ours prep mean | "
              "ours solve mean | × plain acados |" + (" thesis mean | thesis max |" if heron else ""),
              "|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if heron else "")]
    peers = []
    for h in sorted(result.get("timing_ms", {}), key=int):
        for name in names:
            t = result["timing_ms"][h].get(name)
            if t is None:
                continue
            peers.append(t.get("peer"))
            th = THESIS_VEL_TIMING_MS.get(h, {}).get(name, (None, None))
            lines.append(f"| {label(name)} | {h} | {_f(t['mean'])} | {_f(t.get('median'))} | {_f(t['max'])} | "
                         f"{_f(t.get('cpu_mean'))} | {_f(t.get('cpu_median'))} | {_f(t['prep_mean'])} | "
                         f"{_f(t['solve_mean'])} | {ratio_cell(t.get('peer'))} |"
                         + (f" {_f(th[0])} | {_f(th[1])} |" if heron else ""))
    lines += ["", "Statistics: mean / median / max and prep / solve are wall clock (time.perf_counter) of each update "
              "of the study's yaw run; CPU is the calling thread's CPU time of the update (time.thread_time, without "
              "preemptions by other processes); the first update (cold start) is left out. "
              + ("The thesis's columns are wall-clock mean / max on its machine. " if heron else "")
              + ratio_note(peers)]
    lines += ["", "Noiseless tracking fit [%] (eq. 4.8, true response; the thesis reports these only as "
              "figures 4.14-4.19):", "", "| task | H | " + " | ".join(label(n) for n in names) + " |",
              "|---|---|" + "---|" * len(names)]
    for task in ("yaw", "surge"):
        for h in sorted(result.get("fit", {}).get(task, {}), key=int):
            row = result["fit"][task][h]
            lines.append(f"| {task} | {h} | " + " | ".join(format_fit(row[n], ".2f", "") if n in row else "–"
                                                           for n in names) + " |")
    for task, tab in (("surge", "4.7"), ("yaw", "4.8")):
        win = "t >= 2 s" if task == "surge" else "whole run"
        lines += ["", f"**Table {tab}** {task} tracking fit [%] under noisy measurements (sigma = {NOISE_STD}, H = 20, "
                  f"{win}):", "", "| model | ours |" + (" thesis |" if heron else ""),
                  "|---|---|" + ("---|" if heron else "")]
        for name in names:
            ours = result.get("noisy_fit", {}).get(task, {})
            ours = format_fit(ours[name], ".2f", "") if name in ours else "–"
            lines.append(f"| {label(name)} | {ours} |"
                         + (f" {_f(THESIS_NOISY_FIT[task].get(name), '{:.2f}')} |" if heron else ""))
    fails = result.get("qp_failures", {})
    total = sum(v for t in fails.values() for h in t.values() for v in h.values())
    lines += ["", f"QP failures / non-finite solutions replaced by the shifted previous plan: {total} in all runs."]
    return "\n".join(lines) + "\n"
