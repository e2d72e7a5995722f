"""Tables and the reading of the robustness study: per-point mean +- std over seeds, who wins, and
sentences computed from the numbers (which axis the learned models overtake the identified ones
on, the thesis's noisy fits against the seed spread, closed-loop trends the open loop lacks)."""
from __future__ import annotations

import math

import numpy as np

from ..config import THESIS_NOISY_FIT
from ..models.registry import label, model_info
from .robustness_grid import AXES, AXIS_TITLES, AXIS_UNITS, job_key
from .study_models import in_study_order

# metric -> (what, unit, True if higher is better)
METRICS = {"noisy-surge": ("noisy-surge fit", "%", True), "noisy-yaw": ("noisy-yaw fit", "%", True),
           "s_mean_dist": ("S-map mean distance", "m", False)}
OPEN_LOOP = "open_loop_mse"  # on the point's clean validation data
OPEN_LOOP_NOISY = "open_loop_mse_noisy"  # the same windows, the point's noise on the input velocities
SPREAD = 2.0  # a difference counts when larger than this many pooled seed standard deviations
ONE_SEED_REL = 0.05  # with one seed (no spread), a relative change above this counts (our choice)


def _stats(values) -> dict:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return {"mean": None, "std": None, "n": 0, "values": []}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size),
            "values": v.tolist()}


def aggregate(res: dict) -> dict:
    """{"points", "default_point", "models", "rows": [{point, model, variant, metric: stats}]} over seeds."""
    s = res["settings"]
    rows, models = [], set()
    for point in s["points"]:
        runs = [res["jobs"][job_key(point, seed)] for seed in s["seeds"]]
        names = in_study_order({m for r in runs for m in r["open_loop_mse"]})
        models |= set(names)
        for m in names:
            row = {"point": point, "model": m, "variant": runs[0]["training"][m]["variant"],
                   "seeds": list(s["seeds"])}
            for task in ("noisy-surge", "noisy-yaw"):
                if all(task in r["fit"] for r in runs):
                    row[task] = _stats([r["fit"][task].get(m) for r in runs])
            if all(m in r["s_map"] for r in runs):
                row["s_mean_dist"] = _stats([r["s_map"][m]["mean_dist"] for r in runs])
                row["s_completed"] = sum(r["s_map"][m]["status"] == "completed" for r in runs)
            row[OPEN_LOOP] = _stats([r[OPEN_LOOP][m] for r in runs])
            if all(OPEN_LOOP_NOISY in r for r in runs):  # not in results cached before it was recorded
                row[OPEN_LOOP_NOISY] = _stats([r[OPEN_LOOP_NOISY][m] for r in runs])
            rows.append(row)
    return {"points": s["points"], "default_point": s["default_point"], "models": in_study_order(models),
            "seeds": list(s["seeds"]), "horizon": s["job"]["horizon"], "rows": rows,
            "metrics": [k for k in METRICS if any(k in r for r in rows)]}


def cell(table: dict, point: dict, model: str, metric: str) -> dict | None:
    for r in table["rows"]:
        if r["point"] == point and r["model"] == model:
            return r.get(metric)
    return None


def axis_points(table: dict, axis: str) -> list[dict]:
    """The points along `axis` with the other axes at their defaults, by the axis value."""
    d = table["default_point"]
    pts = [p for p in table["points"] if all(p[a] == d[a] for a in AXES if a != axis)]
    return sorted(pts, key=lambda p: p[axis])


def winner(table: dict, point: dict, metric: str) -> str | None:
    """The model with the best mean of `metric` at `point` (the lowest MSE for the open-loop MSE)."""
    if metric in (OPEN_LOOP, OPEN_LOOP_NOISY):
        cs = [(m, cell(table, point, m, metric)) for m in table["models"]]
        cs = [(m, c["mean"]) for m, c in cs if c and c["mean"] is not None]
        return min(cs, key=lambda mc: mc[1])[0] if cs else None
    best = _best_of(table, point, metric, table["models"])
    return best[0] if best else None


def lead(table: dict, point: dict, metric: str) -> tuple[str, str | None, bool] | None:
    """(best, runner-up, clear): `clear` when the best mean beats the runner-up's by more than
    SPREAD x their pooled seed std (with one seed: by ONE_SEED_REL relative)."""
    if metric in (OPEN_LOOP, OPEN_LOOP_NOISY):
        higher = False
    else:
        higher = METRICS[metric][2]
    cs = [(m, cell(table, point, m, metric)) for m in table["models"]]
    cs = sorted([(m, c) for m, c in cs if c and c["mean"] is not None],
                key=lambda mc: -mc[1]["mean"] if higher else mc[1]["mean"])
    if not cs:
        return None
    if len(cs) == 1:
        return cs[0][0], None, True
    (a, ca), (b, cb) = cs[0], cs[1]
    margin = abs(ca["mean"] - cb["mean"])
    if ca["n"] > 1 and cb["n"] > 1:
        clear = margin > SPREAD * math.hypot(ca["std"], cb["std"])
    else:
        clear = margin > ONE_SEED_REL * max(abs(ca["mean"]), 1e-12)
    return a, b, bool(clear)


def _is_network(name: str) -> bool:
    try:
        return model_info(name).is_network
    except KeyError:
        return False


def _fmt(c: dict | None, spec: str) -> str:
    if not c or c["mean"] is None:
        return "–"
    return f"{c['mean']:{spec}} ± {c['std']:{spec}}" if c["n"] > 1 else f"{c['mean']:{spec}}"


def _value(axis: str, v: float) -> str:
    return f"{v:g} {AXIS_UNITS[axis]}".strip() if axis != "noise_std" else f"sigma = {v:g}"


def _fmt_mse(c: dict | None) -> str:
    if not c or c["mean"] is None:
        return "–"
    return f"{c['mean']:.2e} ± {c['std']:.1e}" if c["n"] > 1 else f"{c['mean']:.2e}"


def format_table(table: dict) -> str:
    d = table["default_point"]
    cols = [m for m in ("noisy-surge", "noisy-yaw", "s_mean_dist") if m in table["metrics"]]
    noisy = any(OPEN_LOOP_NOISY in r for r in table["rows"])
    H = table["horizon"]
    head = ("| sigma | latency [ms] | current [m/s] | model | training | "
            + " | ".join(f"{METRICS[c][0]} [{METRICS[c][1]}]" for c in cols)
            + (" | S map completed |" if "s_mean_dist" in cols else " |") + f" open-loop MSE(H={H}) |"
            + (f" open-loop MSE(H={H}), noisy inputs |" if noisy else ""))
    lines = [head, "|---:|---:|---:|---|---|" + "---:|" * len(cols) + ("---:|" if "s_mean_dist" in cols else "")
             + "---:|" + ("---:|" if noisy else "")]
    n = len(table["seeds"])
    for p in sorted(table["points"], key=lambda p: tuple(p[a] for a in AXES)):
        mark = " (thesis)" if p == d else ""
        for r in [r for r in table["rows"] if r["point"] == p]:
            cells = [_fmt(r.get(c), ".2f" if METRICS[c][1] == "%" else ".3f") for c in cols]
            done = [f"{r.get('s_completed', 0)}/{n}"] if "s_mean_dist" in cols else []
            ol = [_fmt_mse(r[OPEN_LOOP])] + ([_fmt_mse(r.get(OPEN_LOOP_NOISY))] if noisy else [])
            lines.append(f"| {p['noise_std']:g}{mark} | {p['latency_ms']:g} | {p['current']:g} | {label(r['model'])} "
                         f"| {r['variant']} | " + " | ".join(cells + done + ol) + " |")
    return "\n".join(lines) + "\n"


def _better(a: float, b: float, higher: bool) -> bool:
    return a > b if higher else a < b


def _best_of(table, point, metric, names):
    cs = [(m, cell(table, point, m, metric)) for m in names]
    cs = [(m, c) for m, c in cs if c and c["mean"] is not None]
    if not cs:
        return None
    higher = METRICS[metric][2]
    return max(cs, key=lambda mc: mc[1]["mean"] if higher else -mc[1]["mean"])


def overtaking(table: dict) -> list[str]:
    """Per axis and metric: where the best learned model gets ahead of the best identified one."""
    learned = [m for m in table["models"] if _is_network(m)]
    physics = [m for m in table["models"] if not _is_network(m)]
    out = []
    if not learned or not physics:
        return out
    for axis in AXES:
        pts = axis_points(table, axis)
        if len(pts) < 2:
            continue
        for metric in table["metrics"]:
            what, unit, higher = METRICS[metric]
            ahead = []
            for p in pts:
                bl, bp = _best_of(table, p, metric, learned), _best_of(table, p, metric, physics)
                if bl is None or bp is None:
                    ahead.append(None)
                    continue
                spread = math.hypot(bl[1]["std"], bp[1]["std"])
                margin = abs(bl[1]["mean"] - bp[1]["mean"])
                ahead.append((_better(bl[1]["mean"], bp[1]["mean"], higher), bl[0], bp[0], margin, spread, p[axis]))
            known = [a for a in ahead if a is not None]
            if not known:
                continue
            vals = ", ".join(_value(axis, a[5]) for a in known)
            if all(a[0] for a in known):
                s = f"learned ({label(known[0][1])} best at the first value) ahead at every value ({vals})"
            elif not any(a[0] for a in known):
                s = f"the identified {label(known[0][2])} stays ahead at every value ({vals})"
            else:
                flips = [(b, a) for a, b in zip(known, known[1:]) if a[0] != b[0]]
                parts = []
                for b, _ in flips:
                    who = (f"{label(b[1])} overtakes {label(b[2])}" if b[0]
                           else f"{label(b[2])} pulls ahead of {label(b[1])}")
                    if b[4] == 0:
                        sig = "one seed: no spread"
                    else:
                        sig = (f"{'beyond' if b[3] > SPREAD * b[4] else 'within'} {SPREAD:g} x the pooled seed std "
                               f"= {SPREAD * b[4]:.2g}")
                    parts.append(f"{who} at {_value(axis, b[5])} (margin {b[3]:.3g} {unit}, {sig})")
                s = "; ".join(parts)
            out.append(f"{AXIS_TITLES[axis]}, {what}: {s}.")
    return out


def thesis_gaps(table: dict) -> list[str]:
    """Our noisy fits at the thesis's point against Tables 4.7 / 4.8, inside or outside the seed spread."""
    d, out = table["default_point"], []
    for task, key in (("noisy-surge", "surge"), ("noisy-yaw", "yaw")):
        if task not in table["metrics"]:
            continue
        for m in in_study_order(THESIS_NOISY_FIT[key]):
            c = cell(table, d, m, task)
            if not c or c["mean"] is None:
                continue
            th = THESIS_NOISY_FIT[key][m]
            gap = c["mean"] - th
            if c["n"] < 2:
                verdict = "one seed: no spread to compare with"
            else:
                inside = abs(gap) <= SPREAD * c["std"]
                verdict = (f"{'inside' if inside else 'outside'} {SPREAD:g} x the seed std "
                           f"(= {SPREAD * c['std']:.2f} points; seeds range {min(c['values']):.2f}-{max(c['values']):.2f} %)")
            out.append(f"{label(m)} {task} at the thesis's point: {c['mean']:.2f} % vs thesis {th:.2f} % "
                       f"(gap {gap:+.2f} points), {verdict}.")
    return out


def _trend(a: dict, b: dict, worse_if_up: bool) -> int:
    """+1 worse, -1 better, 0 no change beyond the spread, from stats a (low axis value) to b (high)."""
    if a["mean"] is None or b["mean"] is None:
        return 0
    delta = b["mean"] - a["mean"]
    spread = math.hypot(a["std"], b["std"])
    counts = abs(delta) > SPREAD * spread if (a["n"] > 1 and b["n"] > 1) else \
        abs(delta) > ONE_SEED_REL * max(abs(a["mean"]), 1e-12)
    if not counts:
        return 0
    return (1 if delta > 0 else -1) * (1 if worse_if_up else -1)


def _axis_word(axis: str) -> str:
    return AXIS_TITLES[axis].split(" [")[0]


def open_loop_trends(table: dict, axis: str) -> list[str]:
    """Closed-loop trends along `axis` that the open-loop MSE(H) of the same models does not show.

    Latency: the clean-validation MSE (the latency figure's measure). Noise: the MSE with the point's
    noise on the inputs, when recorded (the clean one hardly moves with sigma).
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
    words = {1: "worsens", -1: "improves", 0: "does not change beyond the seed spread"}
    out = []
    for m in table["models"]:
        ol = _trend(cell(table, lo, m, ol_metric), cell(table, hi, m, ol_metric), True)
        for metric in table["metrics"]:
            a, b = cell(table, lo, m, metric), cell(table, hi, m, metric)
            if not a or not b:
                continue
            cl = _trend(a, b, not METRICS[metric][2])
            if cl != 0 and cl != ol:
                out.append(f"{label(m)}: the closed-loop {METRICS[metric][0]} {words[cl]} {span} "
                           f"({a['mean']:.3g} -> {b['mean']:.3g} {METRICS[metric][1]}) while its {what} {words[ol]}.")
    for metric in table["metrics"]:
        wc = [winner(table, p, metric) for p in pts]
        wo = [winner(table, p, ol_metric) for p in pts]
        if len(set(wc)) > 1 and len(set(wo)) == 1:
            out.append(f"The best model by {METRICS[metric][0]} changes along {_axis_word(axis)} ("
                       + ", ".join(f"{_value(axis, p[axis])}: {label(w)}" for p, w in zip(pts, wc) if w)
                       + f") while the {what} ranks {label(wo[0])} first at every value.")
    if not out:
        out.append(f"No closed-loop trend along {_axis_word(axis)} ({span}) that the {what} "
                   "does not show too.")
    return out


def latency_trends(table: dict) -> list[str]:
    """Closed-loop trends over latency that the open-loop MSE(H) (the latency figure's) does not show."""
    return open_loop_trends(table, "latency_ms")


def reading(table: dict) -> list[str]:
    over = overtaking(table)
    if not over and not any(len(axis_points(table, a)) > 1 for a in AXES):
        over = ["No axis has two points in this run: nothing to say on where learned models overtake."]
    return over + thesis_gaps(table) + latency_trends(table) + open_loop_trends(table, "noise_std")


def format_report(res: dict, rel: str, quick: bool = False) -> str:
    from .captions import figure_md

    t, js = res["table"], res["settings"]["job"]
    d = t["default_point"]
    lines = ["## Closed-loop robustness: noise x latency x current (issue #15; not in the thesis)", ""]
    if quick:
        lines += ["Quick run: two points, one seed, tiny epochs and short tasks: the pipeline end to end, "
                  "not a result.", ""]
    lines += [f"{len(t['points'])} grid points x {len(t['seeds'])} seeds (mean ± std over seeds; "
              f"{res['jobs_run']} jobs run now, {res['jobs_cached']} from the cache). At every point each model is "
              f"trained or identified on {js['train_duration']:g} s / {js['val_duration']:g} s of data collected on "
              f"the Heron at that point's latency (networks: epochs {js['epochs']}, H = {js['horizon']}), then flies "
              + ", ".join(js["tasks"]) + " on a Heron with the point's measurement noise, latency and a constant "
              f"current toward {js['current_direction_deg']:g} deg (world ENU) "
              + ("that the data collection had too." if js["current_in_data"] else
                 "that no model saw in its data (closed loop only).")
              + f" The thesis's point is sigma = {d['noise_std']:g}, {d['latency_ms']:g} ms, "
              f"{d['current']:g} m/s (marked). Open-loop MSE(H): the same models on the point's clean validation data"
              + ("; noisy inputs: the same windows with the point's sigma on the input velocities, clean targets."
                 if any(OPEN_LOOP_NOISY in r for r in t["rows"]) else "."),
              "", format_table(t), "**Reading** (computed from the table):", ""]
    lines += [f"- {s}" for s in reading(t)]
    lines.append("")
    lines += [figure_md(f"{rel}/{f}") for f in res.get("figures", [])]
    return "\n".join(lines) + "\n"


__all__ = ["METRICS", "aggregate", "axis_points", "cell", "lead", "format_report", "format_table", "latency_trends",
           "open_loop_trends", "overtaking", "reading", "thesis_gaps", "winner"]
