"""Tables 4.9-4.11 of the position stage (markdown), ours beside the thesis's; the runs are in position.py."""
from __future__ import annotations

import math

from ...config import THESIS_S_MAP, THESIS_STAR_COMPLETION_S, THESIS_STAR_TIMING_MS
from ...models.metrics import format_fit
from ...models.registry import label
from ..study_models import in_study_order



def _f(x, spec=".1f") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def _drop_columns(rows: list[str], cols: set[int]) -> list[str]:
    """Markdown table rows without the columns at these indices (0 = the first)."""
    out = []
    for row in rows:
        cells = row.strip().strip("|").split("|")
        out.append("| " + " | ".join(c.strip() for k, c in enumerate(cells) if k not in cols) + " |")
    return out


def _sat(block: dict, m: str) -> str:
    v = (block.get("saturation") or {}).get(m)
    return "-" if v is None else f"{100.0 * v:.0f}"


def _ceiling_rows(block: dict, tag: str, n_cols: int) -> list[str]:
    """The map's open-loop ceiling as rows of its table (value in the first number column)."""
    rows = []
    for c in (block.get("ceilings") or {}).get("open_loop", []):
        value = "not available" if not c.get("available", True) else _f(c.get("value"), c.get("format", ".2f"))
        rows.append(f"| {c.get('label', 'open-loop ceiling')} | {value} |" + " |" * (n_cols - 2))
    return rows


def format_tables(pos: dict, thesis: bool = True) -> str:
    """Markdown Tables 4.9-4.11, ours beside the thesis's ("-" where the thesis has no such model);
    thesis=False (another boat, or another setting): our columns only."""
    lines = []
    keep = (lambda rows, cols: rows) if thesis else _drop_columns
    star = pos.get("star")
    if star:
        rows = ["| Model | ours | status | saturated [%] | thesis |", "|---|---:|---|---:|---:|"]
        for m in in_study_order(star["status"]):
            rows.append(f"| {label(m)} | {_f(star['completion_s'].get(m))} | {star['status'][m]} | "
                        f"{_sat(star, m)} | {THESIS_STAR_COMPLETION_S.get(m, '-')} |")
        rows += _ceiling_rows(star, "star", 5)
        lines += ["Table 4.9 (star map): mission completion time [s]; saturated: the share of updates with a "
                  "thruster within 1 % of its range from a bound.", ""] + keep(rows, {4})
        from ..peers.timing import ratio_cell, ratio_note

        rows = ["| Model | mean | median | max | CPU mean | CPU max | × plain acados | saturated [%] | thesis mean | "
                "thesis max |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        peers = []
        for m in in_study_order(star["timing_ms"]):
            t = star["timing_ms"][m]
            if t:
                th = THESIS_STAR_TIMING_MS.get(m, ("-", "-"))
                peers.append(t.get("peer"))
                rows.append(f"| {label(m)} | {_f(t['mean'], '.3f')} | {_f(t.get('median'), '.3f')} | "
                            f"{_f(t['max'], '.3f')} | "
                            f"{_f(t.get('cpu_mean'), '.3f')} | {_f(t.get('cpu_max'), '.3f')} | "
                            f"{ratio_cell(t.get('peer'))} | {_sat(star, m)} | {th[0]} | {th[1]} |")
        note = ratio_note(peers).replace("noiseless, built-in Heron", "star map, noiseless, built-in Heron")
        lines += ["", "Table 4.10 (star map): time per NMPC update [ms] (x0 incl. encoder pass + preparation + "
                  "SQP_RTI solve; wall clock, and CPU time of the update).", ""] + keep(rows, {8, 9}) + [
                  "", "Statistics: mean / median / max are wall clock (time.perf_counter) over the stage's noisy "
                  "flights, CPU mean / max the calling thread's CPU time (time.thread_time), first update of each "
                  "flight left out" + ("; the thesis's columns are wall-clock mean / max on its machine. " if thesis
                                       else ". ")
                  + (note + " \"-\": no plain-acados peer for this model (the position peer takes recursive "
                     "models only) or not timed." if note else ""), ""]
    s = pos.get("s")
    if s:
        rows = ["| Model | mean dist [m] | max dist [m] | fit [%] | status | saturated [%] | thesis mean | "
                "thesis max | thesis fit | time/update mean [ms] |", "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|"]
        for m in in_study_order(s["status"]):
            th = THESIS_S_MAP.get(m, {"mean_dist": "-", "max_dist": "-", "fit": "-"})
            rows.append(f"| {label(m)} | {_f(s['mean_dist'][m], '.4f')} | {_f(s['max_dist'][m], '.4f')} | "
                        f"{format_fit(s['fit'].get(m), '.2f', '')} | {s['status'][m]} | {_sat(s, m)} | "
                        f"{th['mean_dist']} | {th['max_dist']} | "
                        f"{th['fit']} | {_f(s['timing_ms'][m]['mean'], '.3f')} |")
        rows += _ceiling_rows(s, "s", 10)
        lines += ["Table 4.11 (S map): distance of the true position to the closest track point and fit (eq. 4.8).",
                  ""] + keep(rows, {6, 7, 8}) + [""]
    for tag, block in pos.items():
        if isinstance(block, dict) and (block.get("ceilings") or {}).get("measures_the_thrusters"):
            lines += [f"**{tag} map: the truth NMPC saturates in more than half of the updates: this map measures "
                      "the thrusters, not the model.**", ""]
    return "\n".join(lines)


__all__ = ["format_tables"]
