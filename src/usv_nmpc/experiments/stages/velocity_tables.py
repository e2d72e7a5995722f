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


def _sat(result: dict, task: str, h, name: str) -> str:
    v = result.get("saturation", {}).get(task, {}).get(str(h), {}).get(name)
    return "–" if v is None else f"{100.0 * v:.0f}"


def _noisy_horizon(result: dict, task: str):
    hs = list(result.get("saturation", {}).get(task, {}))
    return max(hs, key=int) if hs else None


def _ceiling(result: dict, task: str) -> dict | None:
    return (result.get("ceilings", {}).get(task) or {}).get("open_loop")


def _ceiling_label(result: dict, task: str) -> str:
    c = _ceiling(result, task)
    if not c or not c.get("available", True):
        return "open-loop ceiling (any controller)"
    return f"open-loop ceiling, any controller ({'bound' if c.get('kind') == 'bound' else 'best found, not a bound'})"


def _ceiling_fit(result: dict, task: str) -> str:
    c = _ceiling(result, task)
    if not c:
        return "–"
    if not c.get("available", True):
        return "not available"
    return format_fit(c.get("fit"), ".2f", "")


def ceiling_lines(result: dict) -> list[str]:
    """The ceilings table (open loop and truth NMPC per task) and the tasks that measure the thrusters."""
    ceil = result.get("ceilings") or {}
    if not ceil:
        return []
    lines = ["", "**Ceilings** of each task: the open-loop optimum on the plant's own equations (the best any "
             "controller can do, relaxed: " + ", ".join(next((c["open_loop"].get("relaxations") for c in ceil.values()
                                                             if c["open_loop"].get("relaxations")), []) or ["-"])
             + "), the same best sequence flown open loop on the plant itself (with lag and latency), and the "
             "NMPC around the plant's own equations (same weights and horizon: this NMPC's ceiling).", "",
             "| task | open-loop ceiling [%] | kind | played on the plant [%] | how | truth NMPC fit [%] (H) | "
             "truth NMPC saturated [%] |", "|---|---|---|---|---|---|---|"]
    flagged = []
    for task, c in ceil.items():
        ol = c["open_loop"]
        if not ol.get("available", True):
            cells = ["not available", "–", "–", ol.get("note", "")]
        else:
            kind = "bound" if ol.get("kind") == "bound" else "best found, not a bound"
            how = ol.get("method", "")
            if ol.get("equal_thrust_bound") is not None:
                how += f" (equal thrusts: {ol['equal_thrust_bound']:.2f} %)"
            if ol.get("kind") == "bound":
                how += f" (a sequence reaches {ol['best_found']:.2f} %)"
            cells = [format_fit(ol.get("fit"), ".2f", ""), kind, format_fit(ol.get("on_plant"), ".2f", ""), how]
        tn = []
        for m, r in c.get("truth_nmpc", {}).items():
            if r.get("available") is False:
                tn.append((f"{label(m)}: not available ({r.get('note', '')})", "–"))
                continue
            hs = sorted(r["fit"], key=int)
            tn.append((", ".join(f"{format_fit(r['fit'][h], '.2f', '')} ({h})" for h in hs),
                       ", ".join(f"{100 * r['saturation'][h]:.0f} ({h})" for h in hs if h in r["saturation"])))
        tn = tn or [("–", "–")]
        for i, (f, sat) in enumerate(tn):
            lines.append(f"| {task if i == 0 else ''} | " + " | ".join(cells if i == 0 else [""] * 4)
                         + f" | {f} | {sat} |")
        if c.get("measures_the_thrusters"):
            flagged.append(task)
    for task in flagged:
        lines += ["", f"**{task}: the truth NMPC saturates in more than half of the updates: this task measures the "
                  "thrusters, not the model.**"]
    return lines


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
              "ours solve mean | × plain acados | saturated [%] |" + (" thesis mean | thesis max |" if heron else ""),
              "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if heron else "")]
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
                         f"{_f(t['solve_mean'])} | {ratio_cell(t.get('peer'))} | {_sat(result, 'yaw', h, name)} |"
                         + (f" {_f(th[0])} | {_f(th[1])} |" if heron else ""))
    lines += ["", "Saturated: the share of updates with either thruster within 1 % of its range from a bound of "
              "the NMPC (control/saturation.py); there the boat, not the predictor, sets the command.", ""]
    lines += ["Statistics: mean / median / max and prep / solve are wall clock (time.perf_counter) of each update "
              "of the study's yaw run; CPU is the calling thread's CPU time of the update (time.thread_time, without "
              "preemptions by other processes); the first update (cold start) is left out. "
              + ("The thesis's columns are wall-clock mean / max on its machine. " if heron else "")
              + ratio_note(peers)]
    lines += ["", "Noiseless tracking fit [%] (eq. 4.8, true response; the thesis reports these only as "
              "figures 4.14-4.19), with each run's saturation share; the open-loop ceiling is the best any "
              "controller can reach on the plant's equations (below):", "",
              "| task | H | model | fit [%] | saturated [%] |", "|---|---|---|---|---|"]
    for task in ("yaw", "surge"):
        for h in sorted(result.get("fit", {}).get(task, {}), key=int):
            row = result["fit"][task][h]
            for n in names:
                if n in row:
                    lines.append(f"| {task} | {h} | {label(n)} | {format_fit(row[n], '.2f', '')} | "
                                 f"{_sat(result, task, h, n)} |")
        if result.get("fit", {}).get(task):
            lines.append(f"| {task} | any | {_ceiling_label(result, task)} | {_ceiling_fit(result, task)} | |")
    for task, tab in (("surge", "4.7"), ("yaw", "4.8")):
        win = "t >= 2 s" if task == "surge" else "whole run"
        lines += ["", f"**Table {tab}** {task} tracking fit [%] under noisy measurements (sigma = {NOISE_STD}, H = 20, "
                  f"{win}):", "", "| model | ours | saturated [%] |" + (" thesis |" if heron else ""),
                  "|---|---|---|" + ("---|" if heron else "")]
        noisy_h = _noisy_horizon(result, f"noisy-{task}")
        for name in names:
            ours = result.get("noisy_fit", {}).get(task, {})
            fit = format_fit(ours[name], ".2f", "") if name in ours else "–"  # the thesis's value stands alone
            lines.append(f"| {label(name)} | {fit} | {_sat(result, f'noisy-{task}', noisy_h, name)} |"
                         + (f" {_f(THESIS_NOISY_FIT[task].get(name), '{:.2f}')} |" if heron else ""))
        if result.get("noisy_fit", {}).get(task):
            lines.append(f"| {_ceiling_label(result, f'noisy-{task}')} | {_ceiling_fit(result, f'noisy-{task}')} | |"
                         + (" |" if heron else ""))
    lines += ceiling_lines(result)
    fails = result.get("qp_failures", {})
    total = sum(v for t in fails.values() for h in t.values() for v in h.values())
    lines += ["", f"QP failures / non-finite solutions replaced by the shifted previous plan: {total} in all runs."]
    return "\n".join(lines) + "\n"
