"""Per-seed statistics and paired seed comparisons, shared by the robustness grid and the study's
closed-loop comparisons (robustness/stats.py re-exports them).

Two models (or one model at two points) that share each seed's data, network initialization and plant
noise are compared on their per-seed differences: a difference is clear when the mean paired difference
lies outside its 95 % t confidence interval (with one seed there is no spread: a relative difference
above ONE_SEED_REL counts).
"""
from __future__ import annotations

import math

import numpy as np

CONFIDENCE = 0.95  # two-sided, on the mean paired seed difference
ONE_SEED_REL = 0.05  # with one seed (no spread), a relative difference above this counts (our choice)


def stats(by_seed: dict) -> dict:
    """{mean, std, n, values, by_seed} of the finite values of {seed: value}."""
    keep = {str(s): float(v) for s, v in by_seed.items() if v is not None and math.isfinite(v)}
    v = np.array(list(keep.values()), float)
    if v.size == 0:
        return {"mean": None, "std": None, "n": 0, "values": [], "by_seed": {}}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size),
            "values": v.tolist(), "by_seed": keep}


def t_quantile(n: int) -> float:
    """Two-sided CONFIDENCE quantile of Student's t with n - 1 degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(0.5 + CONFIDENCE / 2, n - 1))


def paired(a: dict | None, b: dict | None, higher: bool) -> dict | None:
    """How much better a is than b over their common seeds (positive: a better).

    {"diff": mean paired difference, "half": CI half-width (0 with one seed), "n", "clear"}.
    """
    if not a or not b:
        return None
    common = sorted(set(a.get("by_seed", {})) & set(b.get("by_seed", {})))
    if not common:
        return None
    sign = 1.0 if higher else -1.0
    d = np.array([sign * (a["by_seed"][s] - b["by_seed"][s]) for s in common], float)
    mean = float(d.mean())
    if d.size == 1:
        ref = max(abs(b["by_seed"][common[0]]), 1e-12)
        return {"diff": mean, "half": 0.0, "n": 1, "clear": abs(mean) > ONE_SEED_REL * ref}
    half = t_quantile(d.size) * float(d.std(ddof=1)) / math.sqrt(d.size)
    return {"diff": mean, "half": half, "n": int(d.size), "clear": abs(mean) > half}


def state(cmp: dict | None) -> str | None:
    """'ahead', 'behind' or 'tie' of a paired comparison."""
    if cmp is None:
        return None
    return ("ahead" if cmp["diff"] > 0 else "behind") if cmp["clear"] else "tie"


__all__ = ["CONFIDENCE", "ONE_SEED_REL", "paired", "state", "stats", "t_quantile"]
