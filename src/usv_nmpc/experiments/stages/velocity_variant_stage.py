"""The velocity stage's variants and comparisons: flying the variants (velocity_variants.py) on the
study's boat, the per-model comparison of every closed-loop velocity table (comparison.py), thesis
tasks as written and variants alike, and the report's section on them."""
from __future__ import annotations

import sys
from pathlib import Path

from ...config import THESIS_NOISY_FIT
from ...control import feasible as fz
from ...models.registry import label
from ..study_models import in_study_order, is_reference, references, unavailable_references
from .comparison import comparison_table, model_rows


def stage_capability(ctx, boat):
    """The boat's measured capability (the data stage's, else its models' record); None: not measured."""
    from ...data.capability import BoatCapability

    try:
        raw = ctx.result("data").get("capability")
    except KeyError:  # no data stage in this run
        raw = None
    if raw:
        return BoatCapability.from_dict(raw)
    return None if boat is None else boat.capability


def run_variants(ctx, s: dict, models: dict, noisy_models: dict, fixed: dict, folder: Path, run_task=None,
                 model_dirs: tuple[dict, dict] | None = None) -> dict:
    """Fly the variants, their ceilings and the comparisons; the velocity stage's "variants" block.
    model_dirs: the folders of `models` and `noisy_models` (same shapes), to fly the runs on a pool."""
    from ...models.boat import HERON_RECORD, model_boat
    from .velocity_variants import VariantPool, run_variant_study, variant_ceilings, variant_tasks

    boat = model_boat(next(iter(fixed.values()))) if fixed else HERON_RECORD
    cap = stage_capability(ctx, boat)
    specs = variant_tasks(cap, s["tasks"], s["durations_s"])
    spec, args = ctx.options.get("plant", "builtin"), ctx.options.get("plant_args")
    pool = None if model_dirs is None else VariantPool(
        *model_dirs, capability=None if cap is None else cap.to_dict(), tasks=list(s["tasks"]),
        durations=dict(s["durations_s"]), workers=ctx.options.get("workers"), engine=ctx.engine)
    res = run_variant_study(models, noisy_models, specs, folder, horizons=s["horizons"],
                            noisy_horizon=s["noisy_horizon"], seed=s["seed"], noise_std=s["noise_std"],
                            plant_spec=spec, plant_args=args, progress=ctx.progress, run_task=run_task, pool=pool)
    if ctx.progress:
        print("velocity: open-loop ceilings of the variants", file=sys.stderr, flush=True)
    res["ceilings"] = variant_ceilings(specs, res, boat, references(), unavailable_references(ctx), plant_spec=spec,
                                       plant_args=args, seed=s["seed"], folder=folder)
    res["capability"] = None if cap is None else cap.describe()
    if cap is None:
        res["note"] = "the boat's capability was not measured: no feasible variants, the 0.2 rad/s reading only"
    res["comparison"] = variant_comparison(res)
    return res


def _ceiling_fit(ceilings: dict, task: str):
    ol = (ceilings.get(task) or {}).get("open_loop") or {}
    return ol.get("fit") if ol.get("available", True) else None


def _entry(values, sat, ceiling, h, sigma, **kw) -> dict:
    truth = {m: v for m, v in values.items() if is_reference(m)}
    rows = model_rows(values, saturation=sat, truth=truth, ceiling=ceiling, **kw)
    return {"horizon": int(h), "noise_std": sigma, "rows": rows}


def thesis_comparison(res: dict, noise_std: float) -> dict:
    """{task: [entry]} of the thesis's tasks as written (one study seed: paired with n = 1)."""
    out, ceil = {}, res.get("ceilings") or {}
    for task in ("yaw", "surge"):
        for h, values in sorted(res.get("fit", {}).get(task, {}).items(), key=lambda kv: int(kv[0])):
            sat = res.get("saturation", {}).get(task, {}).get(h, {})
            out.setdefault(task, []).append(_entry(values, sat, _ceiling_fit(ceil, task), h, 0.0))
    for task in ("noisy-surge", "noisy-yaw"):
        values = res.get("noisy_fit", {}).get(task.split("-")[1])
        sats = res.get("saturation", {}).get(task, {})
        if values and sats:
            h = max(sats, key=int)
            out[task] = [_entry(values, sats[h], _ceiling_fit(ceil, task), h, noise_std)]
    return out


def variant_comparison(v: dict) -> dict:
    """{variant: [entry]}: noiseless (every horizon flown), and at the study's sigma over seeds."""
    out = {}
    for name, by_h in v.get("fit", {}).items():
        sigmas = v["tasks"][name]["noise_std"]
        for h, values in sorted(by_h.items(), key=lambda kv: int(kv[0])):
            sat = v["saturation"][name][h]
            ceiling = _ceiling_fit(v.get("ceilings") or {}, name)
            seeded0 = v["seeded"][name][f"{min(sigmas):g}"]
            out.setdefault(name, []).append(_entry(values, sat, ceiling, h, min(sigmas),
                                                   seeded=seeded0 if min(sigmas) > 0 else None))
            if len(sigmas) > 1:  # the feasible noisy tasks: the noisy runs, with the loss from sigma = 0
                sg = f"{max(sigmas):g}"
                noisy = {m: st["mean"] for m, st in v["seeded"][name][sg].items()}
                nsat = {m: st["mean"] for m, st in v["seeded_saturation"][name][sg].items()}
                e = _entry(noisy, nsat, ceiling, h, max(sigmas), seeded=v["seeded"][name][sg], clean=values)
                out[name].append(e)
    return out


def _entry_title(task: str, e: dict) -> str:
    n = max([(r.get("vs_baseline") or {}).get("n", 0) for r in e["rows"].values()] or [0])
    return f"{task}, H = {e['horizon']}, sigma = {e['noise_std']:g}" + (f", {n} seeds" if n > 1 else "")


def comparison_lines(comparison: dict) -> list[str]:
    out = []
    for task, entries in comparison.items():
        for e in entries:
            out += [f"*{_entry_title(task, e)}*", ""] + comparison_table(e["rows"]) + [""]
    return out


def _pieces(rec: dict) -> str:
    return "; then ".join(f"{p['bias']:.3g} + {p['amplitude']:.3g} sin(2π·{p['frequency_hz']:.3g} t)"
                          for p in rec.get("pieces", []))


def side_by_side(res: dict) -> list[str]:
    """Each thesis task beside its variants: fit and saturation per model (the longest horizon flown)."""
    v = res.get("variants") or {}
    rows = ["| task | model | as written: fit [%] (saturated [%]) | feasible: fit [%] (saturated [%]) | "
            "0.2 rad/s reading: fit [%] (saturated [%]) | thesis [%] |", "|---|---|---:|---:|---:|---:|"]

    def cell(fit: dict, sat: dict, m: str) -> str:
        if not fit or fit.get(m) is None:
            return "–"
        s = sat.get(m)
        return f"{fit[m]:.2f}" + ("" if s is None else f" ({100 * s:.0f})")

    for task in ("yaw", "surge", "noisy-surge", "noisy-yaw"):
        noisy = task.startswith("noisy")
        sats = res.get("saturation", {}).get(task, {})
        if not sats:
            continue
        h = max(sats, key=int)
        fit = res["noisy_fit"].get(task.split("-")[1], {}) if noisy else res["fit"][task].get(h, {})
        fe, ra = fz.variant_name(task), fz.variant_name(task, fz.RADPS)
        fe_fit = v.get("fit", {}).get(fe, {}).get(h, {})
        fe_sat = v.get("saturation", {}).get(fe, {}).get(h, {})
        ra_fit = v.get("fit", {}).get(ra, {}).get(h, {})
        ra_sat = v.get("saturation", {}).get(ra, {}).get(h, {})
        thesis = THESIS_NOISY_FIT.get(task.split("-")[1], {}) if noisy and res.get("boat_is_heron", True) else {}
        for m in in_study_order(set(fit) | set(fe_fit) | set(ra_fit)):
            rows.append(f"| {task} (H = {h}) | {label(m)} | {cell(fit, sats[h], m)} | {cell(fe_fit, fe_sat, m)} | "
                        f"{cell(ra_fit, ra_sat, m) if noisy else '–'} | {thesis.get(m, '–')} |")
    return rows


def variants_report(res: dict) -> str:
    """The report's section: the rule, the variants' references, side by side, the per-model comparisons."""
    v = res.get("variants")
    lines = ["### The tasks as written and the tasks the boat can fly", ""]
    if v:
        lines += [f"Feasible variants (control/feasible.py): {v['rule']}. Boat capability: {v.get('capability') or '–'}."
                  + (f" {v['note']}." if v.get("note") else ""), ""]
        for name, t in v["tasks"].items():
            if t["variant"] == fz.FEASIBLE:
                rec = t["record"]
                lines.append(f"- {name}: {_pieces(rec)} (T = {rec['time_constant_s']:.2f} s, frequency × "
                             f"{rec['frequency_factor']:.3f}, bias and amplitude × {rec['amplitude_factor']:.3f}), "
                             f"noiseless" + (f", and at sigma = {max(t['noise_std']):g} over seeds {v['seeds']}"
                                             if len(t["noise_std"]) > 1 else ""))
            else:
                lines.append(f"- {name}: {t['record']['note']} ({t['record']['frequency_hz']:.4f} Hz), "
                             f"sigma = {t['noise_std'][0]:g}, seeds {v['seeds']}")
        lines += [""]
    lines += side_by_side(res) + ["", "**Per model**: the table's value, the saturated share, how far short of the "
                                  "truth NMPC (same NMPC, perfect predictor) and the open-loop ceiling, and the paired "
                                  "seed comparison against the baseline (positive: better than it; with one seed a "
                                  "relative difference above 5 % counts).", ""]
    lines += comparison_lines(res.get("comparison") or {})
    if v:
        lines += comparison_lines(v.get("comparison") or {})
        bound = [t for t, c in (v.get("ceilings") or {}).items() if c.get("measures_the_thrusters")]
        if bound:
            lines += [f"**Variants where even the truth NMPC saturates over half the time: {', '.join(bound)}.**", ""]
    return "\n".join(lines)


__all__ = ["comparison_lines", "run_variants", "side_by_side", "stage_capability", "thesis_comparison",
           "variant_comparison", "variants_report"]
