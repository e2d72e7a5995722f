"""The comparison of the models on one closed-loop task or map, stated per model: its fit (or distance,
or time), its gap to the truth NMPC and to the open-loop ceiling, its saturation share, and the paired
seed comparison against the baseline model (experiments/paired_stats.py, shared with the robustness
grid's robustness/stats.py; the baseline is the registry's,
ModelInfo.baseline). On seeded noisy tasks also the loss from sigma = 0 to the study's sigma, per seed.

Gaps are "how much worse" in the task's own unit: for a fit (higher is better) truth - model and
ceiling - model; for a distance or a time (lower is better) model - truth and model - ceiling.
"""
from __future__ import annotations

import math

from ..paired_stats import paired, state, stats
from ..study_models import baseline, in_study_order, is_reference


def _num(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)


def model_rows(values: dict, *, higher: bool = True, saturation: dict | None = None, seeded: dict | None = None,
               truth: dict | None = None, ceiling: float | None = None, clean: dict | None = None) -> dict:
    """{model: row} for one task or map.

    values: {model: number} (the table's value); seeded: {model: stats} of the same quantity over seeds
    (None: the single value counts as one seed); truth: {reference model: number}; ceiling: the
    open-loop ceiling; clean: {model: number} at sigma = 0 (the noise loss per seed against it).
    """
    sat = saturation or {}
    by_seed = {m: (seeded or {}).get(m) or stats({"0": v}) for m, v in values.items() if _num(v) is not None}
    base = baseline()
    sign = 1.0 if higher else -1.0
    truth_val = next((_num(v) for v in (truth or {}).values() if _num(v) is not None), None)
    out = {}
    for m in in_study_order(values):
        v = _num(values[m])
        row = {"value": v, "saturation": _num(sat.get(m)), "reference": is_reference(m)}
        if v is not None and truth_val is not None and not is_reference(m):
            row["gap_to_truth_nmpc"] = sign * (truth_val - v)
        if v is not None and _num(ceiling) is not None:
            row["gap_to_open_loop"] = sign * (float(ceiling) - v)
        if base and m != base and not is_reference(m) and m in by_seed and base in by_seed:
            cmp = paired(by_seed[m], by_seed[base], higher)
            if cmp is not None:
                row["vs_baseline"] = {**cmp, "state": state(cmp), "baseline": base}
        if clean and seeded and m in seeded and _num(clean.get(m)) is not None:
            loss = {s: float(clean[m]) - x for s, x in seeded[m]["by_seed"].items()}
            row["noise_loss"] = stats(loss)
        out[m] = row
    if clean and seeded and base in out and "noise_loss" in out[base]:
        bl = out[base]["noise_loss"]
        for m, row in out.items():  # losing less than the baseline is better: lower is better
            if m != base and not row["reference"] and "noise_loss" in row:
                cmp = paired(row["noise_loss"], bl, False)
                if cmp is not None:
                    row["noise_loss_vs_baseline"] = {**cmp, "state": state(cmp), "baseline": base}
    return out


def _f(x, spec: str) -> str:
    return "–" if x is None else format(x, spec)


def _cmp(c: dict | None, spec: str) -> str:
    if not c:
        return "–"
    half = f" ± {c['half']:{spec}}" if c["n"] > 1 else ""
    return f"{c['diff']:+{spec}}{half} ({c['state']}, n = {c['n']})"


def comparison_table(rows: dict, unit: str = "%", spec: str = ".2f", what: str = "fit") -> list[str]:
    """Markdown lines of one comparison (model_rows); reference rows show their value and saturation only."""
    from ...models.registry import label

    loss = any("noise_loss" in r for r in rows.values())
    base = next((r["vs_baseline"]["baseline"] for r in rows.values() if r.get("vs_baseline")), baseline())
    head = (f"| Model | {what} [{unit}] | saturated [%] | short of truth NMPC [{unit}] | short of open-loop ceiling [{unit}] | "
            f"vs {label(base) if base else 'baseline'} (paired, 95 %) |" + (" loss sigma 0 → noisy (vs baseline) |" if loss else ""))
    out = [head, "|---|---:|---:|---:|---:|---|" + ("---|" if loss else "")]
    for m, r in rows.items():
        sat = "–" if r["saturation"] is None else f"{100.0 * r['saturation']:.0f}"
        cells = [label(m) + (" (ceiling row)" if r["reference"] and "ceiling" not in label(m).lower() else ""), _f(r["value"], spec), sat,
                 _f(r.get("gap_to_truth_nmpc"), spec), _f(r.get("gap_to_open_loop"), spec),
                 _cmp(r.get("vs_baseline"), spec)]
        if loss:
            nl = r.get("noise_loss")
            cells.append("–" if not nl or nl["mean"] is None else
                         f"{nl['mean']:{spec}} ± {nl['std']:{spec}}" + (f" ({_cmp(r.get('noise_loss_vs_baseline'), spec)})"
                                                                         if r.get("noise_loss_vs_baseline") else ""))
        out.append("| " + " | ".join(cells) + " |")
    return out


__all__ = ["comparison_table", "model_rows"]
