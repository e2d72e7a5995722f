"""Table 4.5: validation MSE(H) of every model beside the thesis's, one row per horizon."""
from __future__ import annotations

from typing import Mapping, Sequence

from ..config import THESIS_ID_MSE
from ..models.registry import label
from .study_models import study_models


def format_mse_table(mse: Mapping[str, Mapping[str, float]], thesis: Mapping = THESIS_ID_MSE,
                     names: Sequence[str] | None = None, markdown: bool = True) -> str:
    """Table 4.5: MSE(H) ours beside the thesis, one row per horizon."""
    horizons = sorted(mse, key=int)
    if names is None:
        seen = {n for h in horizons for n in mse[h]}
        order = study_models()
        names = [n for n in order if n in seen] + sorted(seen - set(order))
    head = ["Horizon"]
    for n in names:
        head += [f"{label(n)} ours"] + ([f"{label(n)} thesis"] if _thesis_has(thesis, n) else [])
    rows = []
    for h in horizons:
        row = [f"H = {h}"]
        for n in names:
            v = mse[h].get(n)
            row.append("-" if v is None else f"{v:.6f}")
            if _thesis_has(thesis, n):
                t = thesis.get(h, {}).get(n.split(" ")[0])
                row.append("-" if t is None else f"{t:.6f}")
        rows.append(row)
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" + "---:|" * (len(head) - 1)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    fmt = lambda r: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([fmt(head), "  ".join("-" * w for w in widths), *map(fmt, rows)]) + "\n"


def _thesis_has(thesis, name: str) -> bool:
    base = name.split(" ")[0]
    return name == base and any(base in v for v in thesis.values())
