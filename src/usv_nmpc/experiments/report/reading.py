"""The study's reading, computed from its numbers: where the learned models beat the baseline (paired
seed comparisons, stages/comparison.py) and where the boat, not the model, sets the result (the truth
NMPC saturates most of the time, or the baseline already reaches the truth NMPC's value).

`study_reading(velocity, position)` takes results.json's "velocity" and "position" blocks (or the
stages' results, which hold the same keys), so the report and a README generator write the same lines.
"""
from __future__ import annotations

from ...control.saturation import MEASURES_THE_THRUSTERS
from ...models.registry import label
from ..stages.position_variants import map_comparison
from ..study_models import baseline

AT_THE_CEILING = 0.02  # the baseline within 2 % of the truth NMPC's value: a better predictor has no room (our choice)


def _entries(velocity: dict | None, position: dict | None):
    """(where, rows, truth saturation) of every closed-loop comparison of the study."""
    v = velocity or {}
    for task, entries in (v.get("comparison") or {}).items():
        for e in entries:
            yield f"{task} (H = {e['horizon']}, sigma = {e['noise_std']:g})", e["rows"]
    for task, entries in ((v.get("variants") or {}).get("comparison") or {}).items():
        for e in entries:
            yield f"{task} (H = {e['horizon']}, sigma = {e['noise_std']:g})", e["rows"]
    for tag, c in map_comparison({k: b for k, b in (position or {}).items() if isinstance(b, dict)}).items():
        yield f"{tag} map ({'mean distance' if c['metric'] == 'mean_dist' else 'completion time'})", c["rows"]


def _truth_saturation(rows: dict):
    vals = [r["saturation"] for r in rows.values() if r["reference"] and r["saturation"] is not None]
    return max(vals) if vals else None


def study_reading(velocity: dict | None, position: dict | None) -> list[str]:
    """Sentences (markdown list items without the dash) read off the comparisons; [] without any."""
    base = baseline()
    if base is None:
        return []
    ahead, behind, ties, thrusters, ceiling, above = [], [], 0, [], [], []
    for where, rows in _entries(velocity, position):
        n_ahead = len(ahead)
        for m, r in rows.items():
            c = r.get("vs_baseline")
            if not c:
                continue
            spread = f" ± {float(c['half']):.2g}" if c["n"] > 1 else ""
            over_seeds = getattr(c["diff"], "std", None)  # a study over several seeds: the mean, and its spread
            seeds = f" (std {over_seeds:.2g} over the study's seeds)" if over_seeds else ""
            item = f"{label(m)} on {where}: {float(c['diff']):+.3g}{spread}, n = {int(c['n'])}{seeds}"
            state = c["state"]
            if over_seeds is not None and int(c["n"]) > 1:  # merged over study seeds: judge the mean, not seed 0's call
                d, h = float(c["diff"]), float(c["half"])
                state = "ahead" if d > h else "behind" if d < -h else "tie"
            if state == "ahead":
                ahead.append(item)
            elif state == "behind":
                behind.append(item)
            else:
                ties += 1
        sat = _truth_saturation(rows)
        if sat is not None and sat > MEASURES_THE_THRUSTERS:
            thrusters.append(f"{where} ({100 * sat:.0f} %)")
        b = rows.get(base) or {}
        truth = [x["value"] for x in rows.values() if x["reference"] and x["value"] is not None]
        over = [f"{label(m)} {-float(r['gap_to_truth_nmpc']):+.3g}" for m, r in rows.items() if not r["reference"]
                and truth and r.get("gap_to_truth_nmpc") is not None
                and -r["gap_to_truth_nmpc"] > AT_THE_CEILING * abs(truth[0])]
        if over:
            above.append(f"{where} ({', '.join(over)})")
        if (len(ahead) == n_ahead and b.get("gap_to_truth_nmpc") is not None and truth
                and b["gap_to_truth_nmpc"] <= AT_THE_CEILING * abs(truth[0])):  # and no learned model ahead here
            gap = float(b["gap_to_truth_nmpc"])
            ceiling.append(f"{where} ({label(base)} {gap:.3g} short of it)" if gap > 0
                           else f"{where} ({label(base)} {-gap:.3g} better than it)")
    out = []
    if ahead:
        out.append(f"Learned models clearly ahead of {label(base)} (paired seed differences, 95 %; with one seed "
                   "a relative difference above 5 %): " + "; ".join(ahead) + ".")
    else:
        out.append(f"No learned model is clearly ahead of {label(base)} on any closed-loop task or map.")
    if behind:
        out.append(f"Clearly behind {label(base)}: " + "; ".join(behind) + ".")
    if ties:
        out.append(f"{ties} other comparisons against {label(base)} show no clear difference.")
    if thrusters:
        out.append("The boat sets the result (the truth NMPC has a thruster at a bound in over half of the updates): "
                   + "; ".join(thrusters) + ".")
    if ceiling:
        out.append(f"The ceiling sets the result ({label(base)} within {AT_THE_CEILING:.0%} of the truth NMPC, or "
                   "better, and no learned model clearly ahead: a better predictor has no room): "
                   + "; ".join(ceiling) + ".")
    if above:
        out.append(f"Above the truth NMPC by more than {AT_THE_CEILING:.0%} (there the NMPC around the plant's own "
                   "equations is no ceiling: its cost is not the fit, and under noise the equations take the measured state "
                   "as it is): " + "; ".join(above) + ".")
    return out


def reading_md(velocity: dict | None, position: dict | None) -> str:
    lines = study_reading(velocity, position)
    if not lines:
        return ""
    return "## Reading: where the models differ and where the boat decides\n\n" + "\n".join(f"- {x}" for x in lines) + "\n"


__all__ = ["AT_THE_CEILING", "reading_md", "study_reading"]
