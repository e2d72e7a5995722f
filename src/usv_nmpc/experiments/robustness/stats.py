"""Statistics of the robustness study: per-point mean +- std over seeds and paired seed comparisons.

Every model at a seed shares that seed's data, network initialization and plant noise, so two
models (or one model at two points) are compared on their per-seed differences: a difference
is clear when the mean paired difference lies outside its 95 % t confidence interval
(with one seed there is no spread: a relative difference above ONE_SEED_REL counts).
The S-map distance of a seed counts only if that run completed the map.
"""
from __future__ import annotations

import math

import numpy as np

from ...config import NOISE_STD
from ..paired_stats import CONFIDENCE, ONE_SEED_REL, paired, state, stats, t_quantile  # noqa: F401
from .grid import AXES, job_key
from ..study_models import competitors, in_study_order

# metric -> (what, unit, True if higher is better)
METRICS = {"noisy-surge": ("noisy-surge fit", "%", True), "noisy-yaw": ("noisy-yaw fit", "%", True),
           "s_mean_dist": ("S-map mean distance", "m", False)}
SATURATION = "saturation_"  # + task ("noisy-surge", "noisy-yaw", "s"): share of updates with a thruster at a bound
OPEN_LOOP = "open_loop_mse"  # on the point's clean validation data
OPEN_LOOP_NOISY = "open_loop_mse_noisy"  # the same windows, the point's noise on the input velocities
LOWER_IS_BETTER = (OPEN_LOOP, OPEN_LOOP_NOISY)
THESIS_POINT = {"noise_std": NOISE_STD, "latency_ms": 50.0, "current": 0.0}  # Tables 4.7 / 4.8 (heron.md latency)


def higher_is_better(metric: str) -> bool:
    return False if metric in LOWER_IS_BETTER else METRICS[metric][2]


def aggregate(res: dict) -> dict:
    """{"points", "default_point", "thesis_point", "models", "rows": [{point, model, variant, metric: stats}]}."""
    s = res["settings"]
    rows, models = [], set()
    for point in s["points"]:
        runs = {seed: res["jobs"][job_key(point, seed)] for seed in s["seeds"]}
        names = in_study_order({m for r in runs.values() for m in r[OPEN_LOOP]})
        models |= set(names)
        for m in names:
            first = next(iter(runs.values()))
            row = {"point": point, "model": m, "variant": first["training"][m]["variant"], "seeds": list(s["seeds"])}
            for task in ("noisy-surge", "noisy-yaw"):
                if all(task in r["fit"] for r in runs.values()):
                    row[task] = stats({k: r["fit"][task].get(m) for k, r in runs.items()})
                if all(task in r.get("saturation", {}) for r in runs.values()):
                    row[SATURATION + task] = stats({k: r["saturation"][task].get(m) for k, r in runs.items()})
            if all(m in r["s_map"] for r in runs.values()):
                done = {k: r["s_map"][m]["status"] == "completed" for k, r in runs.items()}
                row["s_mean_dist"] = stats({k: r["s_map"][m]["mean_dist"] for k, r in runs.items() if done[k]})
                row["s_completed"] = sum(done.values())
                if all(r["s_map"][m].get("saturation") is not None for r in runs.values()):
                    row[SATURATION + "s"] = stats({k: r["s_map"][m]["saturation"] for k, r in runs.items()})
            row[OPEN_LOOP] = stats({k: r[OPEN_LOOP][m] for k, r in runs.items()})
            if all(OPEN_LOOP_NOISY in r for r in runs.values()):  # not in results cached before it was recorded
                row[OPEN_LOOP_NOISY] = stats({k: r[OPEN_LOOP_NOISY][m] for k, r in runs.items()})
            rows.append(row)
    thesis = {a: float(THESIS_POINT[a]) for a in AXES}
    return {"points": s["points"], "default_point": s["default_point"],
            "thesis_point": thesis if thesis in s["points"] else None, "models": in_study_order(models),
            "seeds": list(s["seeds"]), "horizon": s["job"]["horizon"], "epochs": dict(s["job"].get("epochs", {})),
            "full_grid": bool(s.get("full_grid", False)), "rows": rows,
            "task_variant": s["job"].get("task_variant"), "feasible": s["job"].get("feasible"),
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


def ranked(table: dict, point: dict, metric: str, names=None) -> list[tuple[str, dict]]:
    """(model, stats) at `point`, best mean first; the competing models only (no reference)."""
    higher = higher_is_better(metric)
    cs = [(m, cell(table, point, m, metric)) for m in competitors(names or table["models"])]
    cs = [(m, c) for m, c in cs if c and c["mean"] is not None]
    return sorted(cs, key=lambda mc: -mc[1]["mean"] if higher else mc[1]["mean"])


def winner(table: dict, point: dict, metric: str) -> str | None:
    """The model with the best mean of `metric` at `point`."""
    r = ranked(table, point, metric)
    return r[0][0] if r else None


def lead(table: dict, point: dict, metric: str) -> tuple[str, str | None, bool] | None:
    """(best, runner-up, clear): clear when the best beats the runner-up by a clear paired difference."""
    r = ranked(table, point, metric)
    if not r:
        return None
    if len(r) == 1:
        return r[0][0], None, True
    cmp = paired(r[0][1], r[1][1], higher_is_better(metric))
    return r[0][0], r[1][0], bool(cmp and cmp["clear"])


__all__ = ["CONFIDENCE", "METRICS", "ONE_SEED_REL", "OPEN_LOOP", "OPEN_LOOP_NOISY", "SATURATION", "THESIS_POINT",
           "aggregate",
           "axis_points", "cell", "higher_is_better", "lead", "paired", "ranked", "state", "stats", "t_quantile",
           "winner"]
