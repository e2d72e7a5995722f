"""Table 4.5: validation MSE(H) of every model beside the thesis's, one row per horizon."""
from __future__ import annotations

from typing import Mapping, Sequence

from ...config import THESIS_ID_MSE
from ...models.registry import label
from ..study_models import study_models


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


def without_thesis_columns(md: str) -> str:
    """The markdown with every table's thesis columns (header naming 'thesis' or 'difference') removed:
    the report of a study on another boat, whose numbers the thesis's do not describe."""
    out, drop = [], None
    for line in md.splitlines():
        if not line.startswith("|"):
            out.append(line)
            drop = None
            continue
        cells = line.strip().strip("|").split("|")
        if drop is None:  # a table's header row
            drop = {i for i, c in enumerate(cells) if "thesis" in c.lower() or "difference" in c.lower()}
        out.append("| " + " | ".join(c.strip() for i, c in enumerate(cells) if i not in drop) + " |")
    return "\n".join(out) + ("\n" if md.endswith("\n") else "")


def study_is_on_the_heron(ctx) -> bool:
    """The study's boat is the thesis's Heron with its limits (from the data stage's plant limits)."""
    from ..reproduce import study_boat

    try:
        data = ctx.result("data")
    except KeyError:
        return True
    return study_boat(data).is_heron
