"""The robustness study's table and its reading: sentences computed from the numbers (where each
learned model overtakes each identified one, the thesis's noisy fits against the seed spread,
closed-loop trends its open loop lacks). The statistics are in stats.py."""
from __future__ import annotations

from ...config import THESIS_NOISY_FIT
from ...models.registry import label, model_info
from .grid import AXES, AXIS_TITLES, AXIS_UNITS
from .stats import (CONFIDENCE, METRICS, OPEN_LOOP, OPEN_LOOP_NOISY, SATURATION, axis_points, cell,
                    higher_is_better, paired, state, t_quantile, winner)
from ..study_models import competitors, in_study_order, is_reference

WIDE_SPREAD = 5.0  # [fit points] a seed std above this is a finding of its own (our choice)


def _is_network(name: str) -> bool:
    try:
        return model_info(name).is_network
    except KeyError:
        return False


def _axis_word(axis: str) -> str:
    return AXIS_TITLES[axis].split(" [")[0]


def _value(axis: str, v: float) -> str:
    return f"{v:g} {AXIS_UNITS[axis]}".strip() if axis != "noise_std" else f"sigma = {v:g}"


def _fmt(c: dict | None, spec: str, seeds: int) -> str:
    if not c or c["mean"] is None:
        return "–"
    s = f"{c['mean']:{spec}} ± {c['std']:{spec}}" if c["n"] > 1 else f"{c['mean']:{spec}}"
    return s + (f" (n = {c['n']}/{seeds})" if c["n"] < seeds else "")


def _pct(c: dict | None) -> str:
    return "–" if not c or c["mean"] is None else f"{100 * c['mean']:.0f}"


def format_table(table: dict) -> str:
    t = table.get("thesis_point")
    cols = [m for m in ("noisy-surge", "noisy-yaw", "s_mean_dist") if m in table["metrics"]]
    noisy = any(OPEN_LOOP_NOISY in r for r in table["rows"])
    H, n = table["horizon"], len(table["seeds"])
    sat_cols = [t for t in ("noisy-surge", "noisy-yaw", "s") if any(SATURATION + t in r for r in table["rows"])]
    head = ("| sigma | latency [ms] | current [m/s] | model | training | "
            + " | ".join(f"{METRICS[c][0]} [{METRICS[c][1]}]" for c in cols)
            + (" | S map completed |" if "s_mean_dist" in cols else " |")
            + (f" saturated [%] ({' / '.join(sat_cols)}) |" if sat_cols else "") + f" open-loop MSE(H={H}) |"
            + (f" open-loop MSE(H={H}), noisy inputs |" if noisy else ""))
    lines = [head, "|---:|---:|---:|---|---|" + "---:|" * len(cols) + ("---:|" if "s_mean_dist" in cols else "")
             + ("---:|" if sat_cols else "") + "---:|" + ("---:|" if noisy else "")]
    for p in sorted(table["points"], key=lambda p: tuple(p[a] for a in AXES)):
        mark = " (thesis)" if p == t else ""
        for r in [r for r in table["rows"] if r["point"] == p]:
            cells = [_fmt(r.get(c), ".2f" if METRICS[c][1] == "%" else ".3f", n) for c in cols]
            done = [f"{r.get('s_completed', 0)}/{n}"] if "s_mean_dist" in cols else []
            if sat_cols:
                done.append(" / ".join(_pct(r.get(SATURATION + t)) for t in sat_cols))
            ol = [_fmt(r[OPEN_LOOP], ".2e", n)] + ([_fmt(r.get(OPEN_LOOP_NOISY), ".2e", n)] if noisy else [])
            lines.append(f"| {p['noise_std']:g}{mark} | {p['latency_ms']:g} | {p['current']:g} | {label(r['model'])} "
                         f"| {r['variant']} | " + " | ".join(cells + done + ol) + " |")
    return "\n".join(lines) + "\n"


def _along(states: list[tuple[float, str | None]], axis: str) -> str:
    """One model's verdict against another along an axis, from its state at each value."""
    known = [(v, s) for v, s in states if s is not None]
    if not known:
        return "not compared"
    if all(s == "ahead" for _, s in known):
        return "ahead at every value"
    if all(s == "behind" for _, s in known):
        return "behind at every value"
    if not any(s == "ahead" for _, s in known):
        behind = [_value(axis, v) for v, s in known if s == "behind"]
        return "never clearly ahead" + (f" (behind at {', '.join(behind)})" if behind else "")
    first = next(i for i, (_, s) in enumerate(known) if s == "ahead")
    after = [s for _, s in known[first:]]
    where = _value(axis, known[first][0])
    if first and all(s == "ahead" for s in after):
        return f"overtakes from {where} (between {_value(axis, known[first - 1][0])} and {where} on this grid)"
    ahead = ", ".join(_value(axis, v) for v, s in known if s == "ahead")
    return f"clearly ahead only at {ahead}"


def overtaking(table: dict) -> list[str]:
    """Per axis and metric: where each learned model gets clearly ahead of each identified one."""
    learned = [m for m in competitors(table["models"]) if _is_network(m)]
    physics = [m for m in competitors(table["models"]) if not _is_network(m)]
    out = []
    if not learned or not physics:
        return out
    for axis in AXES:
        pts = axis_points(table, axis)
        if len(pts) < 2:
            continue
        for metric in table["metrics"]:
            higher = higher_is_better(metric)
            for ref in physics:
                parts = []
                for m in learned:
                    states = [(p[axis], state(paired(cell(table, p, m, metric), cell(table, p, ref, metric), higher)))
                              for p in pts]
                    parts.append(f"{label(m)} {_along(states, axis)}")
                out.append(f"{AXIS_TITLES[axis]}, {METRICS[metric][0]}, against {label(ref)}: " + "; ".join(parts)
                           + ".")
    return out


def thesis_gaps(table: dict) -> list[str]:
    """Our noisy fits at the thesis's point against Tables 4.7 / 4.8: is the thesis's value a
    plausible run of ours (inside a t prediction interval of one new seed)?"""
    t, out = table.get("thesis_point"), []
    if table.get("task_variant"):
        return [f"The grid flies the {table['task_variant']} variants of the noisy tasks, not the thesis's references: "
                "no comparison with Tables 4.7 / 4.8 here (the velocity stage sets them beside the tasks as written)."]
    if t is None:
        return ["The thesis's point (sigma = 0.1, 50 ms, no current) is not on this grid: no comparison "
                "with Tables 4.7 / 4.8."]
    for task, key in (("noisy-surge", "surge"), ("noisy-yaw", "yaw")):
        if task not in table["metrics"]:
            continue
        for m in in_study_order(THESIS_NOISY_FIT[key]):
            c = cell(table, t, m, task)
            if not c or c["mean"] is None:
                continue
            th = THESIS_NOISY_FIT[key][m]
            gap = c["mean"] - th
            if c["n"] < 2:
                verdict = "one seed: no spread to compare with"
            else:
                half = t_quantile(c["n"]) * c["std"] * (1 + 1 / c["n"]) ** 0.5
                lo, hi = min(c["values"]), max(c["values"])
                where = ("within the seeds' range" if lo <= th <= hi else
                         f"{'below' if th < lo else 'above'} every seed")
                verdict = (f"{'inside' if abs(gap) <= half else 'outside'} the {CONFIDENCE:.0%} prediction interval "
                           f"of one more seed ({c['mean'] - half:.1f} to {min(100.0, c['mean'] + half):.1f} %; seeds "
                           f"{lo:.1f}-{hi:.1f} %, the thesis's value {where})")
                if c["std"] > WIDE_SPREAD:
                    verdict += (f"; the seed std of {c['std']:.1f} points is itself the finding: one run "
                                "of this model says little")
            epochs = table.get("epochs", {}).get(m)
            full = _noisy_epochs().get(m)
            trained = (f" (trained {epochs} epochs here; the velocity stage's noise-trained networks {full})"
                       if epochs and full and epochs != full else "")
            out.append(f"{label(m)} {task} at the thesis's point: {c['mean']:.2f} % vs thesis {th:.2f} % "
                       f"(gap {gap:+.2f} points){trained}, {verdict}.")
    return out


def _noisy_epochs() -> dict:
    from ..study_models import budget_epochs

    return budget_epochs("neural_noisy")  # thesis 4.5.3's noise-trained networks


def _trend(a: dict | None, b: dict | None, higher: bool) -> int:
    """+1 worse, -1 better, 0 no clear change (paired over seeds) from a (low axis value) to b (high)."""
    cmp = paired(b, a, higher)  # positive: b better than a
    if cmp is None or not cmp["clear"]:
        return 0
    return -1 if cmp["diff"] > 0 else 1


def open_loop_trends(table: dict, axis: str) -> list[str]:
    """Closed-loop trends along `axis` that the same models' open-loop MSE(H) does not show.

    Latency: the MSE on the clean validation data. Noise: the MSE with the point's noise on the
    inputs, when recorded (the clean one hardly moves with sigma).
    """
    pts = axis_points(table, axis)
    if len(pts) < 2:
        return []
    ol_metric = OPEN_LOOP
    if axis == "noise_std":
        if not all(cell(table, p, m, OPEN_LOOP_NOISY) for p in pts for m in table["models"]):
            return []
        ol_metric = OPEN_LOOP_NOISY
    what = "open-loop MSE(H)" + (" on noisy inputs" if ol_metric == OPEN_LOOP_NOISY else "")
    lo, hi = pts[0], pts[-1]
    span = f"from {_value(axis, lo[axis])} to {_value(axis, hi[axis])}"
    words = {1: "worsens", -1: "improves", 0: "does not change clearly"}
    groups: dict[tuple, list[str]] = {}  # (metric, closed-loop trend, open-loop trend) -> models
    for m in competitors(table["models"]):
        ol = _trend(cell(table, lo, m, ol_metric), cell(table, hi, m, ol_metric), False)
        for metric in table["metrics"]:
            a, b = cell(table, lo, m, metric), cell(table, hi, m, metric)
            if not a or not b or a["mean"] is None or b["mean"] is None:
                continue
            cl = _trend(a, b, higher_is_better(metric))
            if cl != ol:
                groups.setdefault((metric, cl, ol), []).append(
                    f"{label(m)} {a['mean']:.3g} -> {b['mean']:.3g} {METRICS[metric][1]}")
    out = []
    for (metric, cl, ol), who in groups.items():
        out.append(f"{span.capitalize()}, the closed-loop {METRICS[metric][0]} {words[cl]} ({'; '.join(who)}) "
                   f"while the {what} of {'that model' if len(who) == 1 else 'each'} {words[ol]}.")
    for metric in table["metrics"]:
        wc = [winner(table, p, metric) for p in pts]
        wo = [winner(table, p, ol_metric) for p in pts]
        if len(set(wc)) > 1 and len(set(wo)) == 1:
            out.append(f"The best model by {METRICS[metric][0]} changes along {_axis_word(axis)} ("
                       + ", ".join(f"{_value(axis, p[axis])}: {label(w)}" for p, w in zip(pts, wc) if w)
                       + f") while the {what} ranks {label(wo[0])} first at every value.")
    if not out:
        out.append(f"No closed-loop trend along {_axis_word(axis)} ({span}) that the same models' {what} "
                   "does not show too.")
    return out


def latency_trends(table: dict) -> list[str]:
    """Closed-loop trends over latency that the same models' open-loop MSE(H) does not show."""
    return open_loop_trends(table, "latency_ms")


def incomplete_s_maps(table: dict) -> list[str]:
    """Which models did not complete the S map at some seeds (their distance counts completed runs only)."""
    n, out = len(table["seeds"]), []
    for r in table["rows"]:
        if "s_completed" in r and r["s_completed"] < n:
            p = r["point"]
            out.append(f"{label(r['model'])} completed the S map in {r['s_completed']}/{n} seeds at sigma = "
                       f"{p['noise_std']:g}, {p['latency_ms']:g} ms, {p['current']:g} m/s: its distance there counts "
                       "the completed runs only.")
    return out


def reading(table: dict) -> list[str]:
    over = overtaking(table)
    if not over and not any(len(axis_points(table, a)) > 1 for a in AXES):
        over = ["No axis has two points in this run: nothing to say on where learned models overtake."]
    return (over + thesis_gaps(table) + latency_trends(table) + open_loop_trends(table, "noise_std")
            + incomplete_s_maps(table))


def _variant_lines(table: dict) -> list[str]:
    """What the grid's tasks are: the feasible variants (control/feasible.py), or the thesis's as written."""
    f = table.get("feasible")
    if not table.get("task_variant") or not f:
        return ["The grid's tasks are the thesis's as written (the boat's capability was not measured).", ""]
    parts = [f"{t} (frequency × {r['frequency_factor']:.3f}, bias and amplitude × {r['amplitude_factor']:.3f})"
             for t, r in f.get("tasks", {}).items()]
    if f.get("s_speed_factor") is not None:
        parts.append(f"the S map at {f['s_speed_factor']:.3f} × its speed")
    return [f"**The grid runs on the feasible variants** of its tasks, so that the truth NMPC does not sit at a "
            f"thrust bound and the grid compares predictors: {', '.join(parts)} ({f['rule']}).", ""]


def format_report(res: dict, rel: str, quick: bool = False) -> str:
    from ..report.captions import figure_md

    t, js = res["table"], res["settings"]["job"]
    d = t["default_point"]
    n = len(t["seeds"])
    lines = ["## Closed-loop robustness: noise x latency x current (not in the thesis)", ""]
    if quick:
        lines += ["Quick run: two points, one seed, tiny epochs and short tasks: the pipeline end to end, "
                  "not a result.", ""]
    lines += [f"{len(t['points'])} grid points x {n} seeds (mean ± std over seeds; "
              f"{res['jobs_run']} jobs run now, {res['jobs_cached']} from the cache). At every point each model is "
              f"trained or identified on {js['train_duration']:g} s / {js['val_duration']:g} s of data collected on "
              f"the Heron at that point's latency (networks: epochs {js['epochs']}, H = {js['horizon']}), then flies "
              + ", ".join(js["tasks"]) + " on a Heron with the point's measurement noise, latency and a constant "
              f"current toward {js['current_direction_deg']:g} deg (world ENU) "
              + ("that the data collection had too." if js["current_in_data"] else
                 "that no model saw in its data (closed loop only).")
              + f" Default point (the axes' cross-section): sigma = {d['noise_std']:g}, {d['latency_ms']:g} ms, "
              f"{d['current']:g} m/s; the thesis's point is marked. Open-loop MSE(H): the same models on the point's "
              "clean validation data"
              + ("; noisy inputs: the same windows with the point's sigma on the input velocities, clean targets."
                 if any(OPEN_LOOP_NOISY in r for r in t["rows"]) else ".")
              + (" Saturated: the share of updates with a thruster within 1 % of its range from a bound, per task."
                 if any(k.startswith(SATURATION) for r in t["rows"] for k in r) else "")
              + (" " + ", ".join(label(m) for m in t["models"] if is_reference(m))
                 + ": the plant's own equations at the point's latency (a reference: a ceiling row, never counted in "
                 "the comparisons below)." if any(is_reference(m) for m in t["models"]) else ""),
              "", *_variant_lines(t), format_table(t), "",
              f"**Reading** (computed from the table; two models, or one model at two points, are compared on "
              f"their per-seed differences: 'clearly' = the mean paired difference is outside its "
              f"{CONFIDENCE:.0%} t interval" + (", with one seed a relative difference above 5 %" if n < 2 else "")
              + "):", ""]
    lines += [f"- {s}" for s in reading(t)]
    lines.append("")
    lines += [figure_md(f"{rel}/{f}") for f in res.get("figures", [])]
    return "\n".join(lines) + "\n"


__all__ = ["format_report", "format_table", "incomplete_s_maps", "latency_trends", "open_loop_trends", "overtaking",
           "reading", "thesis_gaps"]
